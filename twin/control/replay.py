"""Open-loop replay: recorded actuator signals in place of a controller (calibration, replaying a
site; ``canopy twin simulate --controller open-loop --actions FILE``).

The file is a long table as :func:`twin.sim.runner.write_parquet` writes it (or a CSV of the
same columns): ``time_s``, ``zone``, one column per action channel, optionally
``action_time_s``; the state columns (:data:`twin.physics.OUTPUTS`) and outdoor-condition
columns (:data:`WEATHER_UNITS`) of a run file are ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from twin.errors import SpecError
from twin.physics import ACTION_NAMES, OUTPUT_NAMES

__all__ = ["ActionSeries", "OpenLoopPolicy", "WEATHER_UNITS"]

#: Outdoor conditions written with each sample of a run file (site-wide, repeated per zone), at
#: the sample time (:func:`twin.sim.runner.write_parquet`).
WEATHER_UNITS = {"t_out_c": "degC", "rh_out_pct": "%", "ghi_w_m2": "W/m2", "wind_m_s": "m/s",
                 "co2_out_ppm": "umol/mol"}
N_ACTIONS = len(ACTION_NAMES)


@dataclass(frozen=True)
class ActionSeries:
    """Recorded actuator signals: ``time_s`` (n,) [s since epoch], ``actions`` (n, n_zones, 10)."""

    time_s: NDArray
    zone_ids: list[str]
    actions: NDArray

    @classmethod
    def from_file(cls, path: str | Path, *, zone_ids: list[str]) -> "ActionSeries":
        """Read a long table (CSV or Parquet) with columns ``time_s``, ``zone`` and one column per
        action channel (``heat_frac`` ...); missing channels are 0. A row's actions are in force
        from its ``action_time_s`` when the file has that column, else from its ``time_s``.

        The output of ``canopy twin simulate`` is such a file: its rows are samples at the end
        of an interval, carrying the actions in force during it and ``action_time_s`` (when they
        took effect); its output and weather columns are ignored here."""
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        path = Path(path)
        if not path.exists():
            raise SpecError(f"actions file: expected a CSV or Parquet file at {str(path)!r}; found none")
        try:
            table = pq.read_table(path) if path.suffix.lower() in (".parquet", ".pq") else pacsv.read_csv(path)
        except Exception as exc:  # pyarrow raises ArrowInvalid and friends
            raise SpecError(f"actions file {path}: could not be read as {path.suffix or 'CSV'}: {exc}") from exc
        cols = set(table.column_names)
        for need in ("time_s", "zone"):
            if need not in cols:
                raise SpecError(f"actions file {path}: expected a column {need!r}; found {sorted(cols)}")
        unknown = cols - {"time_s", "zone", "action_time_s"} - set(ACTION_NAMES) - set(OUTPUT_NAMES) - set(WEATHER_UNITS)
        if unknown:
            raise SpecError(f"actions file {path}: unknown columns {sorted(unknown)}; expected among {list(ACTION_NAMES)}")
        if not cols & set(ACTION_NAMES):
            raise SpecError(f"actions file {path}: expected at least one actuator column among {list(ACTION_NAMES)}; "
                            f"found none (a run written before actuator columns were added cannot be replayed)")
        tcol = "action_time_s" if "action_time_s" in cols else "time_s"
        t = np.asarray(table.column(tcol).to_numpy(), dtype=float)
        if not np.all(np.isfinite(t)):
            raise SpecError(f"actions file {path}: column {tcol!r} expected finite times [s since epoch], found a missing value")
        z = [str(v) for v in table.column("zone").to_pylist()]
        bad = sorted(set(z) - set(zone_ids))
        if bad:
            raise SpecError(f"actions file {path}: unknown zones {bad}; expected among {zone_ids}")
        times = np.unique(t)
        zi = {k: i for i, k in enumerate(zone_ids)}
        acts = np.zeros((times.size, len(zone_ids), N_ACTIONS))
        rows = np.searchsorted(times, t)
        zrow = np.array([zi[k] for k in z])
        for c, name in enumerate(ACTION_NAMES):
            if name in cols:
                v = np.asarray(table.column(name).to_numpy(), dtype=float)
                if np.any(~np.isfinite(v)) or v.min() < 0 or v.max() > 1:
                    raise SpecError(f"actions file {path}: column {name!r} expected fractions in [0, 1], "
                                    f"found [{np.nanmin(v)}, {np.nanmax(v)}]")
                acts[rows, zrow, c] = v
        return cls(times, list(zone_ids), acts)

    def at(self, t_s: float) -> NDArray:
        """Actions in force at ``t_s`` (the last row at or before it, within 1 ms of rounding in a
        text file; the first row before the start)."""
        i = int(np.searchsorted(self.time_s, t_s + 1e-3, side="right")) - 1
        return self.actions[max(i, 0)]


@dataclass
class OpenLoopPolicy:
    """Replays an :class:`ActionSeries` instead of a controller (calibration, replaying a site)."""

    series: ActionSeries

    def act(self, obs: dict) -> NDArray:
        return self.series.at(obs["time_s"])
