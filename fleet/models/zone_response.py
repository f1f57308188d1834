"""The shared zone-response model: one network for every zone of the fleet, with a per-facility embedding.

Given a zone's state, the weather, the actuator commands, the previous step's power by class and
the recipe setpoints at step ``k`` (:data:`fleet.models.data.FEATURE_NAMES`), it predicts the
next 5-minute step: the change of air temperature, RH and CO2 and the zone's power over the step
(:data:`fleet.models.data.TARGET_NAMES`). Facilities differ in envelope, equipment sizing and
climate; a learned vector per facility (``emb_dim`` numbers, :class:`torch.nn.Embedding`) lets the
shared weights serve all of them, and a new facility gets a new vector (:mod:`fleet.models.transfer`).

Direct and residual use
-----------------------
By default the model predicts the next-step change itself (its base is persistence: zero change).
Where a twin prediction of the same step is available (an operating facility whose twin runs
alongside), pass it as ``base`` (the twin's predicted targets, same columns) to
:func:`train` / :meth:`ZoneResponseModel.predict`: the network then learns the twin's error
``measured − twin`` and the prediction is ``twin + network``. In the simulated fleet the twin
*is* the ground truth, so its error is zero by construction; the figures in docs/fleet.md use the
direct form.

Determinism
-----------
Initial weights and the batch order come from ``seed`` alone (a forked torch RNG and a seeded
:class:`torch.Generator`), training runs with a fixed number of torch threads (``threads``), and
the model file (:meth:`ZoneResponseModel.to_bytes`) is written byte-for-byte from the weights and
its JSON header with sorted keys and no time stamps: the same data and seed give the same SHA-256.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import struct
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from twin.errors import SpecError

from .data import DATA_VERSION, FEATURE_NAMES, STEP_S, TARGET_NAMES, FacilitySeries, persistence

__all__ = ["KIND", "TrainConfig", "ZoneResponseNet", "ZoneResponseModel", "train", "fit", "evaluate",
           "ModelFileError"]

KIND = "zone_response"
MAGIC = b"CANOPYZR"
FORMAT_VERSION = 1


class ModelFileError(SpecError):
    """A model file that is not a zone-response model of this format."""


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters (our choices for a small MLP on ~10⁴–10⁵ samples; no source beyond common practice).

    hidden : width of the two hidden layers [-]; emb_dim : per-facility embedding size [-];
    epochs : passes over the training data; lr : Adam learning rate [-]; batch : samples per step;
    weight_decay : Adam L2 [-]; seed : weights and batch order; threads : torch threads while training.
    """

    hidden: int = 64
    emb_dim: int = 4
    epochs: int = 30
    lr: float = 3e-3
    batch: int = 256
    weight_decay: float = 0.0
    seed: int = 0
    threads: int = 1

    def __post_init__(self) -> None:
        for name, lo in (("hidden", 1), ("emb_dim", 1), ("epochs", 0), ("batch", 1), ("threads", 1)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise SpecError(f"{name}: expected an integer >= {lo}, found {v!r}")
        if not (isinstance(self.lr, (int, float)) and self.lr > 0):
            raise SpecError(f"lr: expected > 0, found {self.lr!r}")
        if not (isinstance(self.seed, int) and 0 <= self.seed < 2**63):
            raise SpecError(f"seed: expected an integer in [0, 2**63), found {self.seed!r}")


class ZoneResponseNet(nn.Module):
    """MLP on [normalised features ‖ facility embedding] → normalised targets."""

    def __init__(self, n_features: int, n_facilities: int, *, hidden: int = 64, emb_dim: int = 4) -> None:
        super().__init__()
        self.emb = nn.Embedding(n_facilities, emb_dim)
        nn.init.normal_(self.emb.weight, std=0.1)
        self.body = nn.Sequential(
            nn.Linear(n_features + emb_dim, hidden), nn.SiLU(),
            nn.Linear(hidden, hidden), nn.SiLU(),
            nn.Linear(hidden, len(TARGET_NAMES)),
        )

    def forward(self, x: torch.Tensor, fac: torch.Tensor) -> torch.Tensor:
        return self.body(torch.cat([x, self.emb(fac)], dim=-1))

    def add_facility(self) -> int:
        """A new embedding row, initialised to the mean of the existing ones; returns its index."""
        w = self.emb.weight.data
        new = nn.Embedding(w.shape[0] + 1, w.shape[1])
        new.weight.data[:-1] = w
        new.weight.data[-1] = w.mean(dim=0)
        self.emb = new
        return w.shape[0]


@contextlib.contextmanager
def _threads(n: int) -> Iterator[None]:
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


@dataclass
class ZoneResponseModel:
    """The network with its normalisation, its facilities and its configuration."""

    net: ZoneResponseNet
    facility_ids: list[str]
    x_mean: NDArray[np.float32]
    x_std: NDArray[np.float32]
    y_mean: NDArray[np.float32]
    y_std: NDArray[np.float32]
    config: TrainConfig
    residual: bool = False
    meta: dict = field(default_factory=dict)

    @classmethod
    def new(cls, series: Sequence[FacilitySeries], config: TrainConfig, *, residual: bool = False) -> "ZoneResponseModel":
        """Untrained model for ``series``' facilities, normalised by their statistics."""
        if not series:
            raise SpecError("series: expected at least one facility's series, found none")
        x = np.concatenate([s.flat()[0] for s in series])
        y = np.concatenate([_target(s, residual) for s in series])
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            net = ZoneResponseNet(x.shape[1], len(series), hidden=config.hidden, emb_dim=config.emb_dim)
        return cls(net, [s.facility_id for s in series], x.mean(0), _std(x), y.mean(0), _std(y), config, residual)

    def index(self, facility_id: str) -> int:
        try:
            return self.facility_ids.index(facility_id)
        except ValueError:
            raise SpecError(f"facility {facility_id!r}: not a facility of this model; expected one of "
                            f"{self.facility_ids}") from None

    def predict(self, x: NDArray, facility_id: str, *, base: NDArray | None = None) -> NDArray[np.float32]:
        """Next-step targets (..., 4) for features ``x`` (..., F) of ``facility_id``'s zones. A
        residual model adds its output to ``base`` (the twin's prediction; required for it)."""
        x = np.asarray(x, dtype=np.float32)
        if x.shape[-1] != len(FEATURE_NAMES):
            raise SpecError(f"x: expected {len(FEATURE_NAMES)} features in the last axis, found {x.shape[-1]}")
        if self.residual and base is None:
            raise SpecError("base: a residual model needs the twin's prediction (base=...)")
        i = self.index(facility_id)
        flat = x.reshape(-1, x.shape[-1])
        self.net.eval()
        with torch.no_grad():
            xn = torch.from_numpy((flat - self.x_mean) / self.x_std)
            out = self.net(xn, torch.full((flat.shape[0],), i, dtype=torch.long)).numpy()
        y = (out * self.y_std + self.y_mean).reshape(x.shape[:-1] + (len(TARGET_NAMES),))
        if base is not None:
            y = y + np.asarray(base, dtype=np.float32)
        return y.astype(np.float32)

    # ---------------------------------------------------------------- file format
    def to_bytes(self) -> bytes:
        """The model file: ``CANOPYZR``, uint32 LE header length, the JSON header (sorted keys),
        then each tensor of the state dict as float32 LE in header order."""
        sd = self.net.state_dict()
        tensors = [{"name": k, "shape": list(v.shape)} for k, v in sd.items()]
        header = {
            "format": FORMAT_VERSION, "kind": KIND, "data_version": DATA_VERSION, "step_s": STEP_S,
            "features": list(FEATURE_NAMES), "targets": list(TARGET_NAMES), "facility_ids": self.facility_ids,
            "config": asdict(self.config), "residual": self.residual, "tensors": tensors,
            "x_mean": self.x_mean.tolist(), "x_std": self.x_std.tolist(),
            "y_mean": self.y_mean.tolist(), "y_std": self.y_std.tolist(), "meta": self.meta,
        }
        hb = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
        body = b"".join(v.detach().to(torch.float32).contiguous().numpy().astype("<f4").tobytes() for v in sd.values())
        return MAGIC + struct.pack("<I", len(hb)) + hb + body

    def sha256(self) -> str:
        return hashlib.sha256(self.to_bytes()).hexdigest()

    def save(self, path: str | Path) -> str:
        """Write the model file; returns its SHA-256."""
        data = self.to_bytes()
        Path(path).write_bytes(data)
        return hashlib.sha256(data).hexdigest()

    @classmethod
    def from_bytes(cls, data: bytes, *, name: str = "model") -> "ZoneResponseModel":
        if data[:8] != MAGIC or len(data) < 12:
            raise ModelFileError(f"{name}: not a zone-response model file (expected the {MAGIC!r} magic)")
        (n,) = struct.unpack("<I", data[8:12])
        try:
            h = json.loads(data[12:12 + n])
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ModelFileError(f"{name}: damaged header: {exc}") from None
        if h.get("format") != FORMAT_VERSION or h.get("kind") != KIND:
            raise ModelFileError(f"{name}: expected format {FORMAT_VERSION} of kind {KIND!r}, found "
                                 f"format {h.get('format')!r} of kind {h.get('kind')!r}")
        if h.get("data_version") != DATA_VERSION:
            raise ModelFileError(f"{name}: trained on features {h.get('data_version')!r}; this code makes {DATA_VERSION!r}")
        cfg = TrainConfig(**h["config"])
        net = ZoneResponseNet(len(h["features"]), len(h["facility_ids"]), hidden=cfg.hidden, emb_dim=cfg.emb_dim)
        off = 12 + n
        sd = {}
        for t in h["tensors"]:
            cnt = int(np.prod(t["shape"])) if t["shape"] else 1
            end = off + 4 * cnt
            if end > len(data):
                raise ModelFileError(f"{name}: truncated at tensor {t['name']!r}")
            sd[t["name"]] = torch.from_numpy(np.frombuffer(data[off:end], dtype="<f4").reshape(t["shape"]).copy())
            off = end
        if off != len(data):
            raise ModelFileError(f"{name}: {len(data) - off} bytes after the last tensor")
        if h["facility_ids"] and sd["emb.weight"].shape[0] != len(h["facility_ids"]):
            raise ModelFileError(f"{name}: embedding rows do not match the facilities")
        net.load_state_dict(sd)
        f32 = lambda k: np.asarray(h[k], dtype=np.float32)  # noqa: E731
        return cls(net, list(h["facility_ids"]), f32("x_mean"), f32("x_std"), f32("y_mean"), f32("y_std"), cfg,
                   bool(h["residual"]), dict(h.get("meta") or {}))

    @classmethod
    def load(cls, path: str | Path) -> "ZoneResponseModel":
        p = Path(path)
        return cls.from_bytes(p.read_bytes(), name=str(p))


def _std(a: NDArray) -> NDArray[np.float32]:
    s = a.std(axis=0)
    return np.where(s > 1e-6, s, 1.0).astype(np.float32)


def _target(s: FacilitySeries, residual: bool) -> NDArray[np.float32]:
    y = s.flat()[1]
    if residual:
        base = getattr(s, "base", None)
        if base is None:
            raise SpecError(f"{s.facility_id}: a residual model needs the twin's prediction (series.base)")
        y = y - np.asarray(base, dtype=np.float32).reshape(y.shape)
    return y


def _tensors(model: ZoneResponseModel, series: Sequence[FacilitySeries]) -> tuple[torch.Tensor, ...]:
    xs, ys, fs = [], [], []
    for s in series:
        x = s.flat()[0]
        xs.append((x - model.x_mean) / model.x_std)
        ys.append((_target(s, model.residual) - model.y_mean) / model.y_std)
        fs.append(np.full(x.shape[0], model.index(s.facility_id), dtype=np.int64))
    return (torch.from_numpy(np.concatenate(xs).astype(np.float32)),
            torch.from_numpy(np.concatenate(ys).astype(np.float32)), torch.from_numpy(np.concatenate(fs)))


def evaluate(model: ZoneResponseModel, series: Sequence[FacilitySeries]) -> dict:
    """Errors on ``series``: per target the model's RMSE and the persistence baseline's RMSE (in
    the targets' units), their ratio (``skill``, < 1 beats persistence) and ``val_error``, the
    mean of the four ratios (the one number the transfer benchmark compares)."""
    se = np.zeros(len(TARGET_NAMES))
    sp = np.zeros(len(TARGET_NAMES))
    n = 0
    for s in series:
        x, y = s.flat()
        base = getattr(s, "base", None)
        pred = model.predict(x, s.facility_id, base=None if base is None else np.asarray(base).reshape(y.shape))
        se += ((pred - y) ** 2).sum(0)
        sp += ((persistence(x) - y) ** 2).sum(0)
        n += y.shape[0]
    rmse = np.sqrt(se / n)
    rmse_p = np.sqrt(sp / n)
    skill = rmse / np.maximum(rmse_p, 1e-12)
    return {"n": int(n), "val_error": float(skill.mean()),
            "rmse": dict(zip(TARGET_NAMES, map(float, rmse))),
            "persistence_rmse": dict(zip(TARGET_NAMES, map(float, rmse_p))),
            "skill": dict(zip(TARGET_NAMES, map(float, skill)))}


def fit(model: ZoneResponseModel, series: Sequence[FacilitySeries], *, epochs: int, lr: float | None = None,
        on_epoch: Callable[[int, float, float], bool | None] | None = None, seed: int | None = None) -> dict:
    """Train ``model`` in place on ``series`` for ``epochs`` passes (Adam, MSE on normalised
    targets, batches in a seeded order). ``on_epoch(epoch, train_loss, train_wall_s)`` is called
    after each epoch (1-based; ``train_wall_s`` counts training only, cumulative) and may return
    True to stop. Returns ``{"epochs", "train_wall_s", "loss"}``."""
    cfg = model.config
    x, y, f = _tensors(model, series)
    n = x.shape[0]
    gen = torch.Generator().manual_seed(cfg.seed if seed is None else seed)
    opt = torch.optim.Adam(model.net.parameters(), lr=cfg.lr if lr is None else lr, weight_decay=cfg.weight_decay)
    wall = 0.0
    losses: list[float] = []
    done = 0
    with _threads(cfg.threads):
        for ep in range(1, epochs + 1):
            t0 = time.perf_counter()
            model.net.train()
            perm = torch.randperm(n, generator=gen)
            tot = 0.0
            for b in range(0, n, cfg.batch):
                idx = perm[b:b + cfg.batch]
                opt.zero_grad(set_to_none=True)
                loss = torch.mean((model.net(x[idx], f[idx]) - y[idx]) ** 2)
                loss.backward()
                opt.step()
                tot += float(loss.detach()) * idx.numel()
            wall += time.perf_counter() - t0
            losses.append(tot / n)
            done = ep
            if on_epoch is not None and on_epoch(ep, losses[-1], wall):
                break
    return {"epochs": done, "train_wall_s": wall, "loss": losses}


def train(series: Sequence[FacilitySeries], config: TrainConfig | None = None, *, residual: bool = False,
          progress: Callable[[int, int, float], None] | None = None) -> tuple[ZoneResponseModel, dict]:
    """Train the shared model on every facility of ``series`` for ``config.epochs`` epochs.
    ``progress(epoch, epochs, loss)`` after each epoch. Returns the model and the fit record."""
    config = config or TrainConfig()
    model = ZoneResponseModel.new(series, config, residual=residual)
    cb = None if progress is None else (lambda ep, loss, wall: progress(ep, config.epochs, loss))
    rec = fit(model, series, epochs=config.epochs, on_epoch=cb)
    return model, rec
