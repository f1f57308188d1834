"""Comparison at equal control quality: the baseline's energy / VPD-σ frontier.

A controller can always save energy by letting the VPD wander, so the study compares each
controller with the baseline *at the same control quality*. The baseline is run at several
deadband widths (:data:`twin.sim.study.BASELINE_SWEEP`); each run is one point
(VPD σ [kPa], HVAC energy [kWh]). The frontier is the Pareto set of those points (no other point
has both lower σ and lower energy), sorted by σ: along it the energy falls strictly as σ grows,
so it is a monotone piecewise-linear function E_f(σ) and has an inverse σ_f(E).

For a controller's point (σ_c, E_c):

* ``saving_at_equal_vpd_sigma_pct`` = 100 (E_f(σ_c) - E_c) / E_f(σ_c): the energy the
  controller saves against a baseline tuned to the same VPD σ;
* ``vpd_sigma_reduction_at_equal_energy_pct`` = 100 (σ_f(E_c) - σ_c) / σ_f(E_c): how much
  tighter it holds the VPD than a baseline spending the same energy.

Interpolation is linear between neighbouring Pareto points. **No extrapolation**: when σ_c
(or E_c) lies outside the frontier's swept range, the figure is ``None`` and the note says
``"outside frontier"`` (with which side). A frontier of a single Pareto point gives a figure
only at exactly that point. The functions work on plain row dicts (``vpd_sigma_kpa``,
``hvac_kwh``) of any controller, so an MPC row gets the same fields as the cascade's.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

__all__ = ["compare_to_frontier", "interp_monotone", "pareto_frontier", "plot_frontiers"]


def pareto_frontier(points: Iterable[tuple[float, float]]) -> list[tuple[float, float]]:
    """Pareto points of ``(sigma, energy)`` pairs (both to be minimised), sorted by sigma.

    A point is kept when no other point has sigma <= and energy <= with one of them strictly
    lower; on the result energy strictly decreases as sigma increases. Non-finite points are
    dropped.
    """
    pts = sorted({(float(s), float(e)) for s, e in points
                  if math.isfinite(float(s)) and math.isfinite(float(e))})
    out: list[tuple[float, float]] = []
    best_e = math.inf
    for s, e in pts:  # ascending sigma (ties: ascending energy)
        if e < best_e:
            if out and out[-1][0] == s:
                continue  # same sigma, higher energy than the point already kept
            out.append((s, e))
            best_e = e
    return out


def interp_monotone(x: float, xs: Sequence[float], ys: Sequence[float]) -> float | None:
    """Piecewise-linear interpolation of ``ys`` over strictly monotone ``xs`` (increasing or
    decreasing); ``None`` outside [min(xs), max(xs)] (no extrapolation)."""
    if not xs or not math.isfinite(x):
        return None
    pairs = sorted(zip(xs, ys, strict=True))
    if x < pairs[0][0] or x > pairs[-1][0]:
        return None
    for (x0, y0), (x1, y1) in zip(pairs[:-1], pairs[1:], strict=True):
        if x0 <= x <= x1:
            if x1 == x0:
                return float(y0)
            return float(y0 + (y1 - y0) * (x - x0) / (x1 - x0))
    return float(pairs[0][1])  # a single point, x equal to it


def compare_to_frontier(row: Mapping, frontier: Sequence[tuple[float, float]]) -> dict:
    """The two equal-quality figures of one controller row against a baseline frontier.

    Parameters
    ----------
    row : mapping
        Has ``vpd_sigma_kpa`` [kPa] and ``hvac_kwh`` [kWh].
    frontier : sequence of (sigma, energy)
        :func:`pareto_frontier` of the baseline sweep.

    Returns
    -------
    dict
        ``saving_at_equal_vpd_sigma_pct``, ``vpd_sigma_reduction_at_equal_energy_pct`` (None
        outside the frontier), ``baseline_frontier_kwh_at_sigma``,
        ``baseline_frontier_sigma_at_kwh`` and ``frontier_note`` ("" or says which figure lies
        outside the frontier and on which side).
    """
    sig, e = float(row["vpd_sigma_kpa"]), float(row["hvac_kwh"])
    ss = [p[0] for p in frontier]
    es = [p[1] for p in frontier]
    e_f = interp_monotone(sig, ss, es)
    s_f = interp_monotone(e, es, ss)
    notes = []
    if e_f is None and ss:
        side = "below" if sig < min(ss) else "above"
        notes.append(f"outside frontier: VPD σ {sig:.3f} kPa {side} the swept "
                     f"[{min(ss):.3f}, {max(ss):.3f}]")
    if s_f is None and es:
        side = "below" if e < min(es) else "above"
        notes.append(f"outside frontier: HVAC {e:.0f} kWh {side} the swept "
                     f"[{min(es):.0f}, {max(es):.0f}]")
    saving = None if e_f is None or e_f == 0 else 100.0 * (e_f - e) / e_f
    red = None if s_f is None or s_f == 0 else 100.0 * (s_f - sig) / s_f
    return {"saving_at_equal_vpd_sigma_pct": saving,
            "vpd_sigma_reduction_at_equal_energy_pct": red,
            "baseline_frontier_kwh_at_sigma": e_f, "baseline_frontier_sigma_at_kwh": s_f,
            "frontier_note": "; ".join(notes)}


def plot_frontiers(result: Mapping, path) -> None:
    """PNG of every case's frontier: HVAC energy against VPD σ, the baseline's sweep (Pareto
    points joined, dominated points hollow, deadbands labelled) and one marker per other
    controller. Needs matplotlib (Agg backend; not a dependency of the twin: install it to
    draw the figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(result["cases"])
    rows = list(result["rows"])
    n = len(cases)
    ncol = min(3, n)
    nrow = -(-n // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.6 * nrow), squeeze=False)
    markers = {"cascade": ("o", "tab:red"), "cascade-twin-cost": ("s", "tab:green"),
               "mpc": ("D", "tab:purple")}
    for ax, case in zip(axes.flat, cases, strict=False):
        sw = case["sweep"]
        fr = case["frontier"]
        on = {(p["vpd_sigma_kpa"], p["hvac_kwh"]) for p in fr}
        ax.plot([p["vpd_sigma_kpa"] for p in fr], [p["hvac_kwh"] / 1000 for p in fr], "-",
                color="tab:blue", label="baseline frontier")
        for p in sw:
            pt = (p["vpd_sigma_kpa"], p["hvac_kwh"])
            ax.plot(pt[0], pt[1] / 1000, "o", color="tab:blue",
                    mfc="tab:blue" if pt in on else "none")
            ax.annotate(f"±{p['db_t_k']:g} K", (pt[0], pt[1] / 1000), fontsize=7,
                        xytext=(3, 3), textcoords="offset points", color="tab:blue")
        for r in rows:
            if (r["facility"], r["season"]) != (case["facility"], case["season"]) \
                    or r["controller"] == "baseline":
                continue
            mk, col = markers.get(r["controller"], ("^", "black"))
            ax.plot(r["vpd_sigma_kpa"], r["hvac_kwh"] / 1000, mk, color=col, ms=7,
                    label=r["controller"])
        ax.set_title(f"{case['facility']} {case['season']}", fontsize=10)
        ax.set_xlabel("VPD σ [kPa]")
        ax.set_ylabel("HVAC energy [MWh]")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    h, lab = axes.flat[0].get_legend_handles_labels()
    uniq = dict(zip(lab, h, strict=True))
    fig.legend(uniq.values(), uniq.keys(), loc="lower center", ncol=len(uniq), fontsize=8)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":  # python -m twin.sim.frontier STUDY.json OUT.png
    import json
    import sys

    with open(sys.argv[1]) as fh:
        plot_frontiers(json.load(fh), sys.argv[2])
