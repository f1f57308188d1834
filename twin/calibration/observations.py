"""What a calibration fits to: a facility's recorded zone quantities on a 1-minute grid.

:class:`Observations` holds, per zone, the 1-minute means of the quantities the zone physics
predicts and the telemetry records (paper Table I points, :mod:`twin.spec.sensors`):

===============  ============================================  ===============================
channel          from the zone's points                        unit
===============  ============================================  ===============================
``air_t_c``      mean of its ``air_t`` sensors                 °C
``rh_pct``       mean of its ``air_rh`` sensors                %RH
``co2_ppm``      mean of its ``co2`` sensors                   µmol/mol
``power_w``      sum of its CT clamps (``power``): the zone's  W
                 whole electric load (:func:`twin.sensors.truth.ct_circuits` puts every
                 electric class on some clamp); NaN in a minute where any clamp is missing
===============  ============================================  ===============================

and, for the initial state only, ``t_mass_c`` (``sub_t``: the substrate is part of the lumped
thermal-mass node) and ``vwc_m3_m3`` (``vwc`` / 100). A channel a zone has no point for is
all-NaN: its residual terms drop out and the parameters only it informs are reported as not
identified (:func:`twin.calibration.fit.calibrate`).

Actuator states are *not* among the channels: the telemetry records no actuator command
(``ppfd``, ``flow``, ``dp`` and the CT clamps are consequences of them), so the replay runs the
facility's own controller in the loop (:mod:`twin.calibration.replay`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from twin.errors import SpecError

__all__ = ["CHANNELS", "CHANNEL_UNITS", "Observations", "zone_channels"]

#: Channels fitted, with their units.
CHANNEL_UNITS: dict[str, str] = {"air_t_c": "degC", "rh_pct": "%RH", "co2_ppm": "ppm", "power_w": "W"}
CHANNELS: tuple[str, ...] = tuple(CHANNEL_UNITS)
#: Initial-state channels (first valid minute only).
INIT_CHANNELS: tuple[str, ...] = ("t_mass_c", "vwc_m3_m3")
MINUTE_S = 60.0

_QUANTITY_CHANNEL = {"air_t": "air_t_c", "air_rh": "rh_pct", "co2": "co2_ppm", "sub_t": "t_mass_c", "vwc": "vwc_m3_m3"}
#: Plausible ranges of each channel's minute means; values outside are treated as gaps.
_RANGES = {"air_t_c": (-40.0, 70.0), "rh_pct": (0.0, 100.0), "co2_ppm": (0.0, 20_000.0),
           "power_w": (0.0, 1e8), "t_mass_c": (-40.0, 70.0), "vwc_m3_m3": (0.0, 1.0)}


def nanmean(a: NDArray[np.float64], axis: int) -> NDArray[np.float64]:
    """``np.nanmean`` without the warning for all-NaN slices (they give NaN)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(a, axis=axis)


def zone_channels(values: NDArray[np.float64], quantities: Sequence[str]) -> dict[str, NDArray[np.float64]]:
    """A zone's channels from its points' 1-minute means.

    ``values`` (m, n_points) in Table I units with NaN gaps, ``quantities`` the Table I
    quantity code of each column. Returns channel -> (m,) arrays (all-NaN where the zone has
    no point of the channel)."""
    v = np.asarray(values, dtype=np.float64)
    q = list(quantities)
    if v.ndim != 2 or v.shape[1] != len(q):
        raise SpecError(f"values: expected shape (m, {len(q)}) (one column per point), found {v.shape}")
    m = v.shape[0]
    out: dict[str, NDArray[np.float64]] = {}
    for quantity, ch in _QUANTITY_CHANNEL.items():
        cols = [j for j, x in enumerate(q) if x == quantity]
        if not cols:
            out[ch] = np.full(m, np.nan)
            continue
        mean = nanmean(v[:, cols], axis=1)
        out[ch] = mean / 100.0 if ch == "vwc_m3_m3" else mean
    cols = [j for j, x in enumerate(q) if x == "power"]
    out["power_w"] = v[:, cols].sum(axis=1) if cols else np.full(m, np.nan)  # NaN if any clamp missing
    return out


@dataclass
class Observations:
    """Recorded zone channels on a regular 1-minute grid.

    Attributes
    ----------
    t_s : ndarray (m,)
        Minute starts [s since the Unix epoch], spacing 60 s.
    zone_ids : list of str
        Zone ids, in the facility's (kernel) order.
    values : dict of channel -> ndarray (m, n_zones)
        1-minute means in :data:`CHANNEL_UNITS` (plus the initial-state channels), NaN gaps.
    notes : list of str
        Where the data came from.
    sample_period_s : float
        Sampling period of the telemetry the minutes were averaged from [s] (1: 1 Hz; 60: one
        sample per minute, at its start): which physics steps a minute's mean sees
        (:func:`twin.calibration.replay.minute_weights`).
    """

    t_s: NDArray[np.float64]
    zone_ids: list[str]
    values: dict[str, NDArray[np.float64]]
    notes: list[str] = field(default_factory=list)
    sample_period_s: float = 1.0

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, dtype=np.float64)
        self.t_s = t
        if t.ndim != 1 or t.size < 2:
            raise SpecError(f"t_s: expected at least 2 minute starts, found {t.size}")
        d = np.diff(t)
        if not np.allclose(d, MINUTE_S):
            raise SpecError(f"t_s: expected a regular 60 s grid, found steps from {d.min():g} to {d.max():g} s")
        if abs(t[0] % MINUTE_S) > 1e-6:
            raise SpecError(f"t_s: expected minute starts (multiples of 60 s), found t_s[0] = {t[0]!r}")
        nz = len(self.zone_ids)
        vals = {}
        for ch in (*CHANNELS, *INIT_CHANNELS):
            a = self.values.get(ch)
            if a is None:
                a = np.full((t.size, nz), np.nan)
            a = np.array(a, dtype=np.float64)
            if a.shape != (t.size, nz):
                raise SpecError(f"values[{ch!r}]: expected shape ({t.size}, {nz}), found {a.shape}")
            lo, hi = _RANGES[ch]
            with np.errstate(invalid="ignore"):
                a[(a < lo) | (a > hi)] = np.nan
            vals[ch] = a
        if not (1.0 <= float(self.sample_period_s) <= 3600.0):
            raise SpecError(f"sample_period_s: expected 1..3600 s, found {self.sample_period_s!r}")
        unknown = set(self.values) - set(vals)
        if unknown:
            raise SpecError(f"values: unknown channels {sorted(unknown)}; expected {list(vals)}")
        self.values = vals

    @classmethod
    def from_zones(cls, t_s: NDArray, zones: Mapping[str, tuple[NDArray, Sequence[str]]],
                   zone_ids: Sequence[str], *, notes: Sequence[str] = (),
                   sample_period_s: float = 1.0) -> "Observations":
        """From each zone's point means ``zones[zone_id] = (values (m, n_points), quantities)``
        (:func:`zone_channels`); a zone of ``zone_ids`` missing from ``zones`` is all gaps."""
        t = np.asarray(t_s, dtype=np.float64)
        cols: dict[str, list[NDArray]] = {ch: [] for ch in (*CHANNELS, *INIT_CHANNELS)}
        for z in zone_ids:
            got = zones.get(z)
            ch = zone_channels(*got) if got is not None else {c: np.full(t.size, np.nan) for c in cols}
            for c in cols:
                cols[c].append(ch[c])
        return cls(t, list(zone_ids), {c: np.stack(v, axis=1) for c, v in cols.items()}, list(notes),
                   float(sample_period_s))

    @property
    def n_minutes(self) -> int:
        return int(self.t_s.size)

    def channel_present(self, ch: str) -> NDArray[np.bool_]:
        """Per zone, whether the channel has any value."""
        return np.isfinite(self.values[ch]).any(axis=0)

    def initial(self, *, first: int = 0, n: int = 30) -> dict[str, NDArray[np.float64]]:
        """Initial air state per zone from the minutes ``first .. first+n``: the mean of the
        valid ones (22 °C / 60 %RH / 420 ppm where a channel has none; mass temperature = air
        temperature where ``sub_t`` is not recorded; substrate water: the spec's field capacity
        where ``vwc`` is not recorded)."""
        out = {}
        defaults = {"air_t_c": 22.0, "rh_pct": 60.0, "co2_ppm": 420.0}
        for ch in (*defaults, *INIT_CHANNELS):
            m = nanmean(self.values[ch][first:first + n], axis=0)
            if ch in defaults:
                m = np.where(np.isfinite(m), m, defaults[ch])
            out[ch] = m
        out["t_mass_c"] = np.where(np.isfinite(out["t_mass_c"]), out["t_mass_c"], out["air_t_c"])
        return out

    def slice(self, start: int, stop: int) -> "Observations":
        """Minutes ``start:stop`` as new observations."""
        return Observations(self.t_s[start:stop], list(self.zone_ids),
                            {k: v[start:stop] for k, v in self.values.items()}, list(self.notes),
                            self.sample_period_s)
