"""Transfer of the fleet's zone-response model to a facility it has not seen, against training from scratch.

Protocol (fixed before any run; :func:`run_transfer_benchmark`)
----------------------------------------------------------------
Every facility of the fleet file is simulated for ``D = max(fleet_days, few_days) + val_days``
days (:func:`fleet.models.data.facility_series`). For each held-out facility ``h``:

1. **Fleet prior**: the shared model is trained on the *other* facilities, days ``[0, fleet_days)``,
   for ``fleet_epochs`` epochs.
2. **New facility data**: ``h``'s days ``[0, few_days)`` are its training data; days
   ``[D - val_days, D)`` are its validation data (never trained on, by either model).
3. **Scratch**: a new model (normalised by ``h``'s own training data, one embedding row, the
   same architecture, learning rate and batch order) trains up to ``max_epochs`` epochs; its
   validation error (:func:`fleet.models.zone_response.evaluate` ``val_error``: the mean over
   the four targets of RMSE ÷ persistence RMSE) is measured after every epoch.
4. **Fine-tune**: a copy of the fleet prior gets a new embedding row for ``h`` (the mean of the
   fleet's rows), keeps the fleet's normalisation, and trains on the same data the same way;
   epoch 0 is the prior before any update.
5. **Target** = ``target_factor`` (1.1) × the best validation error the scratch model reaches
   in its ``max_epochs``. Each run's *epochs to target* is the first epoch whose validation
   error is at or below the target (0 for the prior itself), and its *wall to target* the
   training wall time up to that epoch (validation passes excluded).

``transfer_speedup`` = scratch epochs ÷ fine-tune epochs, the fine-tune count taken as at least 1
(so for a prior that already meets the target before any update, reported as ``zero_shot``, it
is a lower bound); ``wall_speedup`` = scratch wall ÷ fine-tune wall (null for a zero-shot prior,
whose wall to target is 0); ``time_reduction`` = 1 − fine-tune wall ÷ scratch wall (1 for a
zero-shot prior), the quantity the paper's "60–70 % faster" (Section V-C) speaks of. The
summary takes the median over held-out facilities; a fine-tune that never reaches the target
counts as speed-up 0 and time reduction −∞, a zero-shot prior as wall speed-up ∞ (a median
that lands on an infinite value is reported as null); ``scratch_epochs``, ``finetune_epochs`` and
their wall times are medians over the facilities whose fine-tune reached the target.
"""

from __future__ import annotations

import copy
import statistics
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from twin.errors import SpecError

from .data import fleet_series
from .zone_response import TrainConfig, ZoneResponseModel, evaluate, fit, train

__all__ = ["DEMO_FLEET", "PAPER_CLAIM", "run_transfer_benchmark", "transfer_one"]

DEMO_FLEET = Path(__file__).resolve().parents[2] / "datasets" / "fleets" / "demo-fleet.toml"
PAPER_CLAIM = (0.60, 0.70)
"""Section V-C: new facilities "achieved optimal performance 60–70 % faster" with transfer [fraction of time saved]."""


def _curve_run(model: ZoneResponseModel, train_s, val_s, *, max_epochs: int, seed: int) -> dict:
    curve = [evaluate(model, val_s)["val_error"]]
    walls = [0.0]

    def on_epoch(ep: int, loss: float, wall: float) -> None:
        walls.append(wall)
        curve.append(evaluate(model, val_s)["val_error"])

    fit(model, train_s, epochs=max_epochs, on_epoch=on_epoch, seed=seed)
    return {"curve": curve, "wall": walls}


def _first_at(run: dict, target: float) -> tuple[int | None, float | None]:
    for ep, v in enumerate(run["curve"]):
        if v <= target:
            return ep, run["wall"][ep]
    return None, None


def transfer_one(prior: ZoneResponseModel, new_train, new_val, *, config: TrainConfig, max_epochs: int,
                 target_factor: float) -> dict:
    """Scratch against fine-tune on one held-out facility (steps 3–5 of the module protocol)."""
    scratch = ZoneResponseModel.new(new_train, config)
    s = _curve_run(scratch, new_train, new_val, max_epochs=max_epochs, seed=config.seed)
    ft_model = copy.deepcopy(prior)
    fid = new_train[0].facility_id
    ft_model.net.add_facility()
    ft_model.facility_ids = [*ft_model.facility_ids, fid]
    f = _curve_run(ft_model, new_train, new_val, max_epochs=max_epochs, seed=config.seed)
    best = min(s["curve"][1:]) if len(s["curve"]) > 1 else s["curve"][0]
    target = target_factor * best
    se, sw = _first_at(s, target)
    fe, fw = _first_at(f, target)
    out: dict[str, Any] = {
        "facility": fid, "target_val_error": target, "scratch_best_val_error": best,
        "scratch_epochs": se, "scratch_wall_s": sw, "finetune_epochs": fe, "finetune_wall_s": fw,
        "zero_shot_val_error": f["curve"][0], "zero_shot": fe == 0,
        "finetune_best_val_error": min(f["curve"]),
        "scratch_curve": s["curve"], "finetune_curve": f["curve"],
        "scratch_wall_curve_s": s["wall"], "finetune_wall_curve_s": f["wall"],
    }
    if se is not None and fe is not None:
        out["transfer_speedup"] = se / max(fe, 1)
        # a prior that meets the target before any update spent no training time on it
        out["time_reduction"] = 1.0 - fw / sw if sw > 0 else None
        out["wall_speedup"] = sw / fw if fw > 0 else None
    else:
        out["transfer_speedup"] = out["wall_speedup"] = out["time_reduction"] = None
    return out


def run_transfer_benchmark(
    *,
    fleet_path: str | Path = DEMO_FLEET,
    facilities: Sequence[str] | None = None,
    holdout: Sequence[str] | None = None,
    fleet_days: float = 6.0,
    few_days: float = 2.0,
    val_days: float = 2.0,
    fleet_epochs: int = 30,
    max_epochs: int = 40,
    target_factor: float = 1.1,
    seed: int = 0,
    threads: int = 1,
    cache: bool = True,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The transfer benchmark of the module protocol. ``holdout``: facility ids to hold out in
    turn (default every facility of the fleet). Returns the summary figures, the fleet prior's
    validation errors against persistence, and ``per_facility`` rows of :func:`transfer_one`.
    ``facilities``: only these facilities of the fleet file form the fleet (default all).
    ``scratch_epochs``, ``finetune_epochs`` and the wall times are medians over the held-out
    facilities that reached the target; ``reached_target`` counts the fine-tunes that did."""
    for name, v, lo in (("fleet_days", fleet_days, 0), ("few_days", few_days, 0), ("val_days", val_days, 0)):
        if not (isinstance(v, (int, float)) and v > lo):
            raise SpecError(f"{name}: expected a number of days > 0, found {v!r}")
    if not (isinstance(target_factor, (int, float)) and target_factor >= 1.0):
        raise SpecError(f"target_factor: expected >= 1, found {target_factor!r}")
    for name, v in (("fleet_epochs", fleet_epochs), ("max_epochs", max_epochs)):
        if not (isinstance(v, int) and v >= 1):
            raise SpecError(f"{name}: expected an integer >= 1, found {v!r}")
    say = progress or (lambda msg: None)
    cfg = TrainConfig(epochs=fleet_epochs, seed=seed, threads=threads)
    total = max(fleet_days, few_days) + val_days
    t0 = time.perf_counter()
    data = fleet_series(fleet_path, days=total, cache=cache, facilities=facilities,
                        progress=lambda fid, i, n: say(f"simulating {fid} ({i + 1}/{n}, {total:g} days)") if fid else None)
    data_wall = time.perf_counter() - t0
    ids = [d.facility_id for d in data]
    if len(ids) < 2:
        raise SpecError(f"{fleet_path}: expected at least 2 facilities (a fleet and a held-out one), found {len(ids)}")
    held = list(holdout) if holdout else ids
    unknown = [h for h in held if h not in ids]
    if unknown:
        raise SpecError(f"holdout: facility {unknown[0]!r} is not in the fleet; expected one of {ids}")
    v0 = total - val_days
    rows = []
    fleet_walls = []
    prior_evals = []
    for h in held:
        fleet_train = [d.days(0, fleet_days) for d in data if d.facility_id != h]
        fleet_val = [d.days(v0, total) for d in data if d.facility_id != h]
        say(f"fleet prior without {h}: {fleet_epochs} epochs on {len(fleet_train)} facilities")
        prior, rec = train(fleet_train, cfg)
        fleet_walls.append(rec["train_wall_s"])
        ev = evaluate(prior, fleet_val)
        prior_evals.append(ev)
        new = next(d for d in data if d.facility_id == h)
        say(f"transfer to {h}: scratch and fine-tune, up to {max_epochs} epochs each")
        row = transfer_one(prior, [new.days(0, few_days)], [new.days(v0, total)], config=cfg, max_epochs=max_epochs,
                           target_factor=target_factor)
        row["fleet_train_wall_s"] = rec["train_wall_s"]
        row["fleet_val_error"] = ev["val_error"]
        rows.append(row)

    inf = float("inf")

    def med(key: str, *, failed: float | None, zero_shot: float | None = None) -> float | None:
        """Median over held-out facilities: a fine-tune that never reached the target counts as
        ``failed``, a zero-shot prior as ``zero_shot`` where the row's value is null for it."""
        vals = []
        for r in rows:
            v = r.get(key)
            if r["finetune_epochs"] is None:
                v = failed
            elif v is None and r["zero_shot"]:
                v = zero_shot
            if v is not None:
                vals.append(v)
        if not vals:
            return None
        m = statistics.median(vals)
        return None if m in (inf, -inf) else m

    def med_reached(key: str) -> float | None:
        vals = [r[key] for r in rows if r["finetune_epochs"] is not None and r[key] is not None]
        return statistics.median(vals) if vals else None

    tr = med("time_reduction", failed=-inf)
    fig: dict[str, Any] = {
        "fleet": Path(fleet_path).stem, "facilities": len(ids), "held_out": len(held),
        "fleet_days": fleet_days, "few_days": few_days, "val_days": val_days,
        "fleet_epochs": fleet_epochs, "max_epochs": max_epochs, "seed": seed, "threads": threads,
        "target_rule": f"{target_factor:g} x the best validation error the scratch model reaches in {max_epochs} epochs",
        "data_wall_s": data_wall,
        "fleet_train_wall_s": statistics.median(fleet_walls),
        "fleet_val_error": statistics.median(e["val_error"] for e in prior_evals),
        "fleet_val_skill": {k: statistics.median(e["skill"][k] for e in prior_evals) for k in prior_evals[0]["skill"]},
        "transfer_speedup": med("transfer_speedup", failed=0.0),
        "scratch_epochs": med_reached("scratch_epochs"),
        "finetune_epochs": med_reached("finetune_epochs"),
        "scratch_wall_s": med_reached("scratch_wall_s"),
        "finetune_wall_s": med_reached("finetune_wall_s"),
        "wall_speedup": med("wall_speedup", failed=0.0, zero_shot=inf),
        "time_reduction": tr,
        "reached_target": sum(1 for r in rows if r["finetune_epochs"] is not None),
        "zero_shot": sum(1 for r in rows if r["zero_shot"]),
        "finetune_better_best": sum(1 for r in rows if r["finetune_best_val_error"] < r["scratch_best_val_error"]),
        "paper_claim": "60-70 % faster with transfer (Section V-C)",
        "paper_claim_holds": bool(tr is not None and PAPER_CLAIM[0] <= tr),
        "per_facility": rows,
    }
    return fig
