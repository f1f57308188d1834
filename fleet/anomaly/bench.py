"""``canopy bench anomaly``: the L1 detectors on generated fleet data with ground truth.

Workload (nothing here is tuned to the results):

1. For the first ``facilities`` facilities of the paper fleet (``datasets/fleets/paper-fleet.toml``)
   two runs of ``days + eval_days`` days at 60 s polling (:func:`twin.fleetgen.generate_facility`
   with ``sample_period_s=60``): one **fault-free** (:meth:`twin.sensors.FaultRates.none`) and
   one with the default seeded fault schedule (:class:`twin.sensors.FaultRates`). Both share the
   facility's seed, so weather, controller and sensor biases are the same and they differ only by
   the faults. Cached under ``--cache`` (default ``$CANOPY_HOME/bench-cache/anomaly`` or
   ``./.canopy/bench-cache/anomaly``).
2. **Training**: the fleet autoencoder on the first ``days`` days of every fault-free run (the
   14-day normal baseline; its last 20 % per zone is the held-out calibration data).
   ``train_wall_s`` is its wall time (``torch.set_num_threads(threads)``).
3. **Scoring**: for each facility, :func:`fleet.anomaly.detect.detect_facility` on days
   ``[days, days + eval_days)`` of the faulty run with the fault-free first ``days`` as baseline
   -> detections scored against the labels starting in that window (a fault that began in the
   baseline days and goes on is not scored, nor are the detections of its category and zone
   that overlap it)
   (:func:`fleet.anomaly.evaluate.evaluate`); the same on the fault-free run's days
   ``[days, days + eval_days)`` -> ``false_alarms_per_zone_month`` (data no model or threshold saw).
   ``score_facility_day_s`` is the median over facilities of the scoring wall time per facility-day
   of that one call over the ``eval_days`` (the baseline statistics derived once per call).
   The product path scores one day per call: each facility's eval days are also scored one day
   per call with a fresh :class:`fleet.anomaly.baseline.BaselineCache` ->
   ``score_facility_day_cold_s`` (median over facilities of the first day: the 14-day baseline
   statistics derived) and ``score_facility_day_warm_s`` (median over facilities of the median of
   the later days: the statistics read from the cache, as for every later call on the same
   baseline window).

4. **Scoring any CSV** (:func:`fleet.anomaly.bench_csv.run_csv_benchmark`): ``canopy anomaly
   score`` as a subprocess (start-up included) on a 10,000-row, 8-column CSV with planted
   events -> ``csv_score_wall_s`` and the planted events' ``csv_event_recall`` /
   ``csv_event_precision``.
5. **Transfer** (:func:`fleet.models.transfer.run_transfer_benchmark`, protocol there): the
   shared zone-response model of the first ``transfer_facilities`` paper facilities, each held out
   in turn and fine-tuned from the fleet prior on 2 days vs trained from scratch ->
   ``transfer_speedup`` (from-scratch epochs ÷ fine-tune epochs to the same validation error,
   median over held-out facilities; 0 where the fine-tune never reached it) and
   ``transfer_time_reduction``.

Targets (claims to test): F1 >= 0.9 overall, drift detected within 6 h, <= 1 false alarm per
zone-month, training <= 10 min on 2 cores, scoring a facility-day <= 1 s, the CSV scorer <= 10 s
on 10,000 × 8, transfer 60-70 % faster (paper Section V-C).
"""

from __future__ import annotations

import os
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

ROOT = Path(__file__).resolve().parents[2]
PAPER_FLEET = ROOT / "datasets" / "fleets" / "paper-fleet.toml"
NS_PER_DAY = 86_400 * 10**9
PERIOD_S = 60


def _cache_dir(cache: str | None) -> Path:
    if cache:
        return Path(cache)
    home = os.environ.get("CANOPY_HOME") or ".canopy"
    return Path(home) / "bench-cache" / "anomaly"


def _gen_one(fleet_path: str, fid: str, days: float, out_dir: str, clean: bool) -> tuple[str, float]:
    from twin.fleetgen.generate import generate_facility
    from twin.sensors.faults import FaultRates
    from twin.spec.fleet import load_fleet

    t0 = time.perf_counter()
    entry = load_fleet(fleet_path).entry(fid)
    generate_facility(entry, days=days, out_dir=out_dir, sample_period_s=PERIOD_S,
                      rates=FaultRates.none() if clean else None)
    return fid, time.perf_counter() - t0


def generate_cached(fleet_path: Path, ids: list[str], days: float, cache: Path, *, workers: int = 2
                    ) -> tuple[dict[str, dict[str, Path]], dict[str, float]]:
    """Fault-free and faulty runs of ``days`` days at 60 s for ``ids`` (generated when missing).
    Returns paths per kind (``clean``/``faulty``) and facility, and generation wall times."""
    paths: dict[str, dict[str, Path]] = {"clean": {}, "faulty": {}}
    jobs = []
    for fid in ids:
        for kind in ("clean", "faulty"):
            d = cache / f"{fleet_path.stem}-{kind}-{days:g}d-{PERIOD_S}s"
            p = d / f"{fid}.mcap"
            paths[kind][fid] = p
            if not p.exists():
                jobs.append((str(fleet_path), fid, days, str(d), kind == "clean"))
    walls: dict[str, float] = {}
    if jobs:
        if workers <= 1:
            for j in jobs:
                fid, w = _gen_one(*j)
                walls[f"{j[4] and 'clean' or 'faulty'}/{fid}"] = w
        else:
            import multiprocessing as mp

            with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
                futs = {pool.submit(_gen_one, *j): j for j in jobs}
                for f, j in futs.items():
                    fid, w = f.result()
                    walls[f"{'clean' if j[4] else 'faulty'}/{fid}"] = w
    return paths, walls


def run_benchmark(*, days: float = 14, facilities: int = 30, eval_days: float = 7, epochs: int = 6,
                  threads: int = 2, workers: int = 2, cache: str | None = None, seed: int = 0,
                  fleet_path: Path = PAPER_FLEET) -> dict[str, Any]:
    """Run the workload of the module docstring and return the figures."""
    import numpy as np
    import torch

    from fleet.anomaly.data import fault_labels_from_mcap, zone_minutes_from_mcap
    from fleet.anomaly.detect import detect_facility
    from fleet.anomaly.evaluate import GRACE_NS, evaluate
    from fleet.anomaly.model import slice_time, train_fleet_autoencoder
    from twin.spec.fleet import load_fleet

    if not days > 0 or not eval_days > 0:
        raise ValueError(f"days and eval_days: expected > 0, found {days}, {eval_days}")
    torch.set_num_threads(threads)
    fl = load_fleet(fleet_path)
    ids = [e.id for e in fl.entries][: facilities if facilities > 0 else None]
    total = days + eval_days
    cdir = _cache_dir(cache)
    t0 = time.perf_counter()
    paths, gen_walls = generate_cached(fleet_path, ids, total, cdir, workers=workers)
    gen_wall = time.perf_counter() - t0
    # training data: the first `days` of the fault-free runs
    train, base, clean_eval, fault_eval = [], {}, {}, {}
    t_load = time.perf_counter()
    for fid in ids:
        zs = zone_minutes_from_mcap(paths["clean"][fid])
        t_start = int(zs[0].t_ns[0])
        split = t_start + int(days * NS_PER_DAY)
        b = [slice_time(z, None, split) for z in zs]
        train.extend(b)
        base[fid] = {z.zone_id: z for z in b}
        clean_eval[fid] = [slice_time(z, split, None) for z in zs]
        fz = zone_minutes_from_mcap(paths["faulty"][fid])
        fault_eval[fid] = [slice_time(z, split, None) for z in fz]
    load_wall = time.perf_counter() - t_load
    t1 = time.perf_counter()
    model = train_fleet_autoencoder(train, seed=seed, epochs=epochs)
    train_wall = time.perf_counter() - t1
    dets, labels, clean_dets, score_walls = [], [], [], []
    n_zones = 0
    span = 0
    end_max = 0
    for fid in ids:
        ev = fault_eval[fid]
        t_s = time.perf_counter()
        d = detect_facility(ev, model, base[fid])
        fd = (ev[0].t_ns.size / 1440.0) if ev else 1.0
        score_walls.append((time.perf_counter() - t_s) / fd)
        lo, hi = int(ev[0].t_ns[0]), int(ev[0].t_ns[-1]) + 60 * 10**9
        labs = fault_labels_from_mcap(paths["faulty"][fid])
        labels.extend(lab for lab in labs if lo <= lab.start_ns < hi)
        # a fault that began in the baseline days and goes on: detections of it are neither
        # true nor false positives of the scored window
        early = [lab for lab in labs if lab.start_ns < lo < lab.end_ns + GRACE_NS and lab.category is not None]
        d = [x for x in d if not any(x.zone_id == e.zone_id and x.category == e.category
                                     and x.start_ns < e.end_ns + GRACE_NS for e in early)]
        dets.extend(d)
        clean_dets.extend(detect_facility(clean_eval[fid], model, base[fid]))
        n_zones += len(ev)
        span = hi - lo
        end_max = max(end_max, hi)
    # the product path scores one day per call against a fixed baseline window: the first call
    # derives the baseline statistics (cold), later calls on the same window read them from the
    # cache (warm; fleet.anomaly.baseline); a fresh cache per facility so the first day is cold
    from fleet.anomaly.baseline import BaselineCache

    cold_walls, warm_walls = [], []
    for fid in ids:
        ev = fault_eval[fid]
        cache_f = BaselineCache()
        t_first = int(ev[0].t_ns[0])
        n_days = max(1, int(round((int(ev[0].t_ns[-1]) + 60 * 10**9 - t_first) / NS_PER_DAY)))
        warm = []
        for k in range(n_days):
            day = [slice_time(z, t_first + k * NS_PER_DAY, t_first + (k + 1) * NS_PER_DAY) for z in ev]
            t_s = time.perf_counter()
            detect_facility(day, model, base[fid], cache=cache_f)
            (cold_walls if k == 0 else warm).append(time.perf_counter() - t_s)
        if warm:
            warm_walls.append(statistics.median(warm))
    res = evaluate(dets, labels, zones=n_zones, span_ns=span, data_end_ns=end_max)
    from fleet.anomaly.evaluate import false_alarms_per_zone_month

    fa_clean = false_alarms_per_zone_month(len(clean_dets), zones=n_zones, span_ns=span)
    by_cat: dict[str, int] = {}
    for d in clean_dets:
        by_cat[d.category] = by_cat.get(d.category, 0) + 1
    n_fac = len(ids)
    full = n_fac == 30 and abs(days - 14) < 1e-9
    fig: dict[str, Any] = {
        "f1": res["f1"], "precision": res["precision"], "recall": res["recall"],
        "per_category": res["per_category"], "per_kind": res["per_kind"],
        "false_alarms_per_zone_month": fa_clean,
        "false_alarms_per_zone_month_by_category": {k: v / (n_zones * span / (30 * NS_PER_DAY)) for k, v in by_cat.items()},
        "false_positives_on_faulty_data_per_zone_month": res["false_alarms_per_zone_month"],
        "drift_delay_h_median": res["drift_delay_h_median"], "delay_h_median": res["delay_h_median"],
        "grace_h": res["grace_h"],
        "train_wall_s": train_wall, "train_windows": model.meta["train_windows"], "train_zones": len(train),
        "train_epochs": epochs, "threshold": model.threshold,
        "score_facility_day_s": statistics.median(score_walls) if score_walls else None,
        "score_facility_day_s_max": max(score_walls) if score_walls else None,
        "score_facility_day_cold_s": statistics.median(cold_walls) if cold_walls else None,
        "score_facility_day_warm_s": statistics.median(warm_walls) if warm_walls else None,
        "facilities": n_fac, "zones": n_zones, "days": days, "eval_days": eval_days, "sample_period_s": PERIOD_S,
        "torch_threads": threads, "labels": len(labels), "detections": len(dets),
        "generate_wall_s": gen_wall, "generated_runs": len(gen_walls), "load_wall_s": load_wall,
        "note": ((f"paper fleet, {n_fac} facilities x {days:g} days of 1-minute data (60 s polling) for training"
                  if full else f"SUBSET: {n_fac} facilities x {days:g} days of 1-minute data (60 s polling) for training; "
                  "the 30-facility x 14-day figure was not measured and is not extrapolated")
                 + f"; evaluated on the next {eval_days:g} days of the same facilities (faulty run, baseline = "
                   "the fault-free first days); false alarms from the fault-free run's same days"),
    }
    return fig


def bench(
    json_: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    days: Annotated[float, typer.Option("--days", help="training/baseline days per facility")] = 14.0,
    facilities: Annotated[int, typer.Option("--facilities", help="the first N facilities of the paper fleet")] = 30,
    eval_days: Annotated[float, typer.Option("--eval-days", help="scored days after the baseline")] = 7.0,
    epochs: Annotated[int, typer.Option("--epochs", help="autoencoder training epochs")] = 6,
    threads: Annotated[int, typer.Option("--threads", help="torch threads")] = 2,
    workers: Annotated[int, typer.Option("--workers", help="generator processes")] = 2,
    cache: Annotated[Optional[str], typer.Option("--cache", help="folder of cached generated data")] = None,
    fleet: Annotated[Optional[str], typer.Option("--fleet", help="fleet TOML (default: the paper fleet)")] = None,
    transfer_facilities: Annotated[int, typer.Option(
        "--transfer-facilities", help="paper facilities of the transfer benchmark (0: skip it)")] = 8,
) -> None:
    """L1 anomaly detection on the paper fleet: F1 per category, drift delay, false alarms per
    zone-month, training and scoring time (targets: F1 >= 0.9, drift <= 6 h, <= 1 false alarm per
    zone-month, training <= 10 min on 2 cores, <= 1 s per facility-day)."""
    from twin.figures import emit

    fig = run_benchmark(days=days, facilities=facilities, eval_days=eval_days, epochs=epochs, threads=threads,
                        workers=workers, cache=cache, fleet_path=Path(fleet) if fleet else PAPER_FLEET)
    fig.update(csv_figures())
    notes = [fig["note"]]
    if transfer_facilities > 0:
        fig.update(transfer_figures(transfer_facilities, threads=threads))
        notes.append(f"transfer: {fig['transfer_note']}")
    emit("canopy bench anomaly", fig, json_out=json_, notes=notes)


def csv_figures(rows: int = 10_000, cols: int = 8, seed: int = 0) -> dict[str, Any]:
    """``canopy anomaly score`` on the planted CSV (:func:`fleet.anomaly.bench_csv.run_csv_benchmark`)."""
    from fleet.anomaly.bench_csv import run_csv_benchmark

    r = run_csv_benchmark(rows=rows, cols=cols, seed=seed)
    return {"csv_score_wall_s": r["csv_score_wall_s"], "csv_rows": r["rows"], "csv_cols": r["cols"],
            "csv_event_recall": r["event_recall"], "csv_event_precision": r["event_precision"],
            "csv_clean_row_flag_rate": r["clean_row_flag_rate"]}


def transfer_figures(n_facilities: int, *, threads: int = 1, seed: int = 0) -> dict[str, Any]:
    """The transfer benchmark on the first ``n_facilities`` paper facilities (each held out in turn)."""
    from fleet.models.transfer import run_transfer_benchmark
    from twin.spec.fleet import load_fleet

    ids = [e.id for e in load_fleet(PAPER_FLEET).entries][:n_facilities]
    r = run_transfer_benchmark(fleet_path=PAPER_FLEET, facilities=ids, seed=seed, threads=threads)
    return {"transfer_speedup": r["transfer_speedup"], "transfer_time_reduction": r["time_reduction"],
            "transfer_scratch_epochs": r["scratch_epochs"], "transfer_finetune_epochs": r["finetune_epochs"],
            "transfer_scratch_wall_s": r["scratch_wall_s"], "transfer_finetune_wall_s": r["finetune_wall_s"],
            "transfer_reached_target": f"{r['reached_target']}/{r['held_out']}",
            "transfer_paper_claim_holds": r["paper_claim_holds"],
            "transfer_note": (f"zone-response model of the first {len(ids)} paper facilities, each held out in turn; "
                              f"target rule: {r['target_rule']}")}
