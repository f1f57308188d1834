"""One fleet-wide autoencoder over windows of a zone's 1-minute features.

Model (:class:`_Net`)
    Input: a window of :data:`WINDOW` minutes of the standardised features of
    :mod:`fleet.anomaly.features` (F = 15, 0 where missing), their mask, the context series
    (time of day, lights, outdoor weather) and an 8-dimensional embedding of the facility. An
    MLP encoder squeezes this into a 16-dimensional code; the decoder reconstructs the features from
    the code, the same context and the embedding. Because the decoder is given the weather and the
    lights, a hot afternoon or lights-on is explained by the context, not flagged. Embedding index
    0 is "unknown facility": in training 20 % of windows are shown with it, so a new site gets
    the fleet's normal envelope from its first day (paper, Section V-C item 4) and its own
    embedding after a retrain.
Loss
    Mean squared error over the present entries only (masked); in training 15 % of the present
    feature columns of a window are hidden from the encoder (but still scored), so the model
    learns to reconstruct a zone with a missing point or a gap from the others.
Score
    Per minute, the masked mean squared reconstruction error, averaged over the windows (stride
    :data:`SCORE_STRIDE`) that cover the minute; per feature, its squared error (the top
    contributing features give the top points).
Threshold
    Calibrated on held-out normal data (the last :data:`HOLDOUT_FRACTION` of every training
    zone, never seen by the optimiser) to :data:`FALSE_ALARM_TARGET` alarm events per zone-month:
    the lowest threshold whose runs of exceedance (merged when closer than
    :data:`MERGE_GAP_MIN`) number at most that rate. Nothing is picked per file.

Deterministic: the same zones, seed and epochs give the same weights (single-threaded torch; the
thread count is the caller's).
"""

from __future__ import annotations

import io
import json
import os
import time
from dataclasses import dataclass, field
from typing import Any, BinaryIO, Callable

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from fleet.anomaly.features import CONTEXT, FEATURES, Norm, context_matrix, feature_matrix, fit_norm
from fleet.anomaly.types import ZoneMinutes

__all__ = ["FALSE_ALARM_TARGET", "HOLDOUT_FRACTION", "WINDOW", "FleetAutoencoder", "alarm_runs",
           "train_fleet_autoencoder"]

WINDOW = 30
"""Window length [min]: long enough to see a control cycle and a short disturbance in context."""
TRAIN_STRIDE = 10
"""Stride of the training windows [min]."""
SCORE_STRIDE = 5
"""Stride of the scoring windows [min]."""
HOLDOUT_FRACTION = 0.2
"""Share of each training zone's minutes (its end) held out for threshold calibration [-]."""
FALSE_ALARM_TARGET = 0.3
"""Alarm events per zone per 30-day month allowed on held-out normal data [1/(zone·month)]: a
third of the one-per-zone-month budget of the whole L1 detector set."""
MERGE_GAP_MIN = 30
"""Exceedances closer than this merge into one alarm event [min]."""
EMBED = 8
HIDDEN = 128
CODE = 16
MODEL_VERSION = "canopy-fleet-ae/1"


class _Net(nn.Module):
    def __init__(self, n_facilities: int, window: int, n_feat: int, n_ctx: int) -> None:
        super().__init__()
        self.window, self.n_feat = window, n_feat
        self.emb = nn.Embedding(n_facilities + 1, EMBED)
        self.enc = nn.Sequential(nn.Linear(window * (2 * n_feat + n_ctx) + EMBED, HIDDEN), nn.ReLU(),
                                 nn.Linear(HIDDEN, CODE))
        self.dec = nn.Sequential(nn.Linear(CODE + window * n_ctx + EMBED, HIDDEN), nn.ReLU(),
                                 nn.Linear(HIDDEN, window * n_feat))

    def forward(self, x: torch.Tensor, m: torch.Tensor, c: torch.Tensor, fid: torch.Tensor) -> torch.Tensor:
        e = self.emb(fid)
        h = self.enc(torch.cat([(x * m).flatten(1), m.flatten(1), c.flatten(1), e], 1))
        return self.dec(torch.cat([h, c.flatten(1), e], 1)).view(-1, self.window, self.n_feat)


def alarm_runs(flag: NDArray[np.bool_], *, merge_gap: int = MERGE_GAP_MIN) -> list[tuple[int, int]]:
    """Runs ``[i0, i1)`` of True in ``flag``, merging runs separated by fewer than ``merge_gap`` False."""
    idx = np.flatnonzero(flag)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) - 1 > merge_gap)
    starts = np.concatenate(([idx[0]], idx[breaks + 1]))
    ends = np.concatenate((idx[breaks], [idx[-1]])) + 1
    return list(zip(starts.tolist(), ends.tolist()))


@dataclass
class FleetAutoencoder:
    """The trained fleet model: network, facility vocabulary, per-zone norms and threshold."""

    net: _Net
    facilities: list[str]
    threshold: float
    norms: dict[str, Norm] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------ scoring
    def facility_index(self, facility_id: str) -> int:
        """Embedding index of a facility (0: not seen in training)."""
        try:
            return self.facilities.index(facility_id) + 1
        except ValueError:
            return 0

    def norm_for(self, zone: ZoneMinutes, baseline: ZoneMinutes | None = None) -> Norm:
        """The zone's standardisation: from ``baseline`` if given, else the one stored at training,
        else from the zone itself."""
        if baseline is not None:
            return fit_norm(baseline)
        key = f"{zone.facility_id}/{zone.zone_id}"
        return self.norms[key] if key in self.norms else fit_norm(zone)

    def score(self, zone: ZoneMinutes, *, baseline: ZoneMinutes | None = None, norm: Norm | None = None
              ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Per-minute score (n,), per-minute per-feature squared error (n, F) and mask (n, F).

        ``norm`` (e.g. ``fit_norm(baseline)`` kept by a caller's cache) overrides
        :meth:`norm_for`. Minutes no window covers (zones shorter than :data:`WINDOW`) score NaN.
        """
        if norm is None:
            norm = self.norm_for(zone, baseline)
        x, m = feature_matrix(zone, norm)
        c = context_matrix(zone)
        n, w = x.shape[0], self.net.window
        err = np.zeros((n, len(FEATURES)))
        cover = np.zeros(n)
        if n >= w:
            starts = np.arange(0, n - w + 1, SCORE_STRIDE)
            if starts[-1] != n - w:
                starts = np.append(starts, n - w)
            idx = starts[:, None] + np.arange(w)[None, :]
            fid = torch.full((starts.size,), self.facility_index(zone.facility_id), dtype=torch.long)
            xt, mt, ct = torch.from_numpy(x[idx]), torch.from_numpy(m[idx]), torch.from_numpy(c[idx])
            with torch.no_grad():
                out = torch.cat([self.net(xt[i:i + 4096], mt[i:i + 4096], ct[i:i + 4096], fid[i:i + 4096])
                                 for i in range(0, starts.size, 4096)])
            e = ((out - xt) ** 2 * mt).numpy().astype(np.float64)
            np.add.at(err, idx.reshape(-1), e.reshape(-1, len(FEATURES)))
            np.add.at(cover, idx.reshape(-1), 1.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            err = err / cover[:, None]
            present = m.sum(axis=1)
            s = np.where((cover > 0) & (present > 0), err.sum(axis=1) / np.maximum(present, 1), np.nan)
        return s, err, m.astype(np.float64)

    # ------------------------------------------------------------ persistence
    def save(self, path_or_file: str | os.PathLike[str] | BinaryIO) -> None:
        """Write the state_dict and the JSON metadata (one ``torch.save`` file). The file holds
        nothing that varies between identical trainings (no wall times), so the same zones, seed
        and epochs give the same bytes and the registry's same weights hash."""
        meta = dict({k: v for k, v in self.meta.items() if k != "train_wall_s"}, facilities=self.facilities, threshold=self.threshold, window=self.net.window,
                    features=list(FEATURES), context=list(CONTEXT), version=MODEL_VERSION,
                    norms={k: v.to_json() for k, v in self.norms.items()})
        torch.save({"state_dict": self.net.state_dict(), "meta_json": json.dumps(meta)}, path_or_file)

    @classmethod
    def load(cls, path_or_file: str | os.PathLike[str] | BinaryIO) -> "FleetAutoencoder":
        """Read a file written by :meth:`save` (``weights_only``: no code is unpickled)."""
        try:
            blob = torch.load(path_or_file, map_location="cpu", weights_only=True)
            meta = json.loads(blob["meta_json"])
        except Exception as exc:  # torch raises many types for a damaged or foreign file
            raise ValueError(f"FleetAutoencoder.load: not a Canopy fleet autoencoder file ({exc})") from None
        if meta.get("version") != MODEL_VERSION or meta.get("features") != list(FEATURES):
            raise ValueError(f"FleetAutoencoder.load: version {meta.get('version')!r} with features "
                             f"{meta.get('features')}; expected {MODEL_VERSION!r} with {list(FEATURES)}")
        net = _Net(len(meta["facilities"]), int(meta["window"]), len(FEATURES), len(CONTEXT))
        net.load_state_dict(blob["state_dict"])
        net.eval()
        norms = {k: Norm.from_json(v) for k, v in meta.pop("norms").items()}
        fac = meta.pop("facilities")
        thr = float(meta.pop("threshold"))
        return cls(net=net, facilities=fac, threshold=thr, norms=norms, meta=meta)

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        self.save(buf)
        return buf.getvalue()


def calibrate_threshold(scores: list[NDArray[np.float64]], *, target: float = FALSE_ALARM_TARGET) -> float:
    """Lowest threshold with at most ``target`` alarm events per zone-month over the held-out
    per-minute ``scores`` (one array per zone)."""
    minutes = sum(int(np.sum(~np.isnan(s))) for s in scores)
    if minutes == 0:
        raise ValueError("calibrate_threshold: no held-out minutes with a score")
    allowed = target * minutes / (30 * 1440)
    allv = np.concatenate([s[~np.isnan(s)] for s in scores])
    top = np.partition(allv, allv.size - min(allv.size, 20000))[allv.size - min(allv.size, 20000):]
    cands = np.unique(np.concatenate([np.quantile(allv, np.linspace(0.9, 1.0, 201)), top]))

    def events(t: float) -> int:
        return sum(len(alarm_runs(np.nan_to_num(s, nan=0.0) > t)) for s in scores)

    lo, hi = 0, cands.size - 1  # events(cands[hi]) == 0
    if events(cands[lo]) <= allowed:
        return float(cands[lo])
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if events(cands[mid]) <= allowed:
            hi = mid
        else:
            lo = mid
    return float(cands[hi])


def train_fleet_autoencoder(zones: list[ZoneMinutes], *, seed: int = 0, epochs: int = 6,
                            progress: Callable[[float], None] | None = None, batch_size: int = 256,
                            lr: float = 2e-3, max_windows_per_zone: int = 500) -> FleetAutoencoder:
    """Train the fleet model on normal-operation zones (e.g. 14-day baselines) and calibrate its
    threshold on their held-out ends (see the module docstring).

    Parameters
    ----------
    zones : list of ZoneMinutes
        Normal operation of any number of facilities and zones; each needs at least
        ``WINDOW / (1 - HOLDOUT_FRACTION)`` minutes plus a held-out window.
    seed : int
        Seeds weight init, window sampling and dropout.
    epochs : int
        Passes over the training windows.
    progress : callable, optional
        ``progress(fraction_done)`` after each epoch.
    max_windows_per_zone : int
        At most this many training windows per zone (evenly spaced), bounding time and memory.
    """
    if not zones:
        raise ValueError("train_fleet_autoencoder: expected at least one zone")
    if epochs < 1:
        raise ValueError(f"epochs: expected >= 1, found {epochs}")
    t0 = time.perf_counter()
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    facilities = sorted({z.facility_id for z in zones})
    net = _Net(len(facilities), WINDOW, len(FEATURES), len(CONTEXT))
    fidx = {f: i + 1 for i, f in enumerate(facilities)}
    xs, ms, cs, fs, idxs = [], [], [], [], []
    holdout: list[tuple[ZoneMinutes, Norm, int]] = []
    norms: dict[str, Norm] = {}
    off = 0
    for z in zones:
        n = z.t_ns.size
        n_train = int(n * (1 - HOLDOUT_FRACTION))
        if n_train < WINDOW or n - n_train < WINDOW:
            raise ValueError(f"zone {z.facility_id}/{z.zone_id}: {n} minutes; expected at least "
                             f"{int(np.ceil(2 * WINDOW / HOLDOUT_FRACTION))} for training and held-out windows")
        train_part = _slice(z, 0, n_train)
        norm = fit_norm(train_part)
        norms[f"{z.facility_id}/{z.zone_id}"] = norm
        x, m = feature_matrix(train_part, norm)
        c = context_matrix(train_part)
        starts = np.arange(0, n_train - WINDOW + 1, TRAIN_STRIDE)
        if starts.size > max_windows_per_zone:
            starts = starts[np.linspace(0, starts.size - 1, max_windows_per_zone).astype(int)]
        cov = np.array([m[s:s + WINDOW].mean() for s in starts]) if starts.size else np.zeros(0)
        starts = starts[cov > 0.0]
        xs.append(x), ms.append(m), cs.append(c)
        idxs.append(starts + off)
        fs.append(np.full(starts.size, fidx[z.facility_id]))
        off += n_train
        holdout.append((_slice(z, n_train, n), norm, fidx[z.facility_id]))
    X = torch.from_numpy(np.concatenate(xs))
    M = torch.from_numpy(np.concatenate(ms))
    C = torch.from_numpy(np.concatenate(cs))
    starts_all = np.concatenate(idxs)
    fac_all = np.concatenate(fs)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    ar = torch.arange(WINDOW)
    losses = []
    for ep in range(epochs):
        order = rng.permutation(starts_all.size)
        tot, cnt = 0.0, 0
        for b in range(0, order.size, batch_size):
            sel = order[b:b + batch_size]
            ii = torch.from_numpy(starts_all[sel])[:, None] + ar[None, :]
            xb, mb, cb = X[ii], M[ii], C[ii]
            fid = torch.from_numpy(fac_all[sel]).long()
            fid = torch.where(torch.from_numpy(rng.random(sel.size) < 0.2), torch.zeros_like(fid), fid)
            hide = torch.from_numpy(rng.random((sel.size, 1, len(FEATURES))) < 0.15).float()
            m_in = mb * (1.0 - hide)
            out = net(xb, m_in, cb, fid)
            loss = ((out - xb) ** 2 * mb).sum() / mb.sum().clamp(min=1.0)
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * sel.size
            cnt += sel.size
        losses.append(tot / max(cnt, 1))
        if progress is not None:
            progress((ep + 1) / epochs)
    net.eval()
    model = FleetAutoencoder(net=net, facilities=facilities, threshold=float("inf"), norms=norms)
    hs = []
    for hz, norm, _ in holdout:
        model.norms[f"{hz.facility_id}/{hz.zone_id}"] = norm
        hs.append(model.score(hz)[0])
    model.threshold = calibrate_threshold(hs)
    model.meta = {"seed": seed, "epochs": epochs, "train_loss": losses, "train_windows": int(starts_all.size),
                  "zones": len(zones), "holdout_minutes": int(sum(int(np.sum(~np.isnan(h))) for h in hs)),
                  "false_alarm_target_per_zone_month": FALSE_ALARM_TARGET, "train_wall_s": time.perf_counter() - t0}
    return model


def _slice(z: ZoneMinutes, a: int, b: int) -> ZoneMinutes:
    return ZoneMinutes(facility_id=z.facility_id, zone_id=z.zone_id, t_ns=z.t_ns[a:b], values=z.values[a:b],
                       points=z.points, context={k: v[a:b] for k, v in z.context.items()})


def slice_time(z: ZoneMinutes, start_ns: int | None = None, end_ns: int | None = None) -> ZoneMinutes:
    """The minutes of ``z`` with ``start_ns <= t < end_ns``."""
    a = 0 if start_ns is None else int(np.searchsorted(z.t_ns, start_ns))
    b = z.t_ns.size if end_ns is None else int(np.searchsorted(z.t_ns, end_ns))
    return _slice(z, a, b)



