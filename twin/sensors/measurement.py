"""Measurement model: true value -> sensor reading, vectorised over points and samples.

For every point of a zone (the paper's Table I sensors, expanded by
:func:`twin.spec.sensors.sensor_points`) a reading is

.. math::

    y = Q\\big(x\\,(1 + b_r) + b_a + \\varepsilon\\big), \\qquad
    \\varepsilon \\sim \\mathcal N\\big(0, \\sigma_n^2\\big)

with a fixed per-sensor bias (:math:`b_a` for sensors whose accuracy is absolute, a gain error
:math:`b_r` for sensors whose accuracy is a fraction of the reading), white Gaussian noise and
the quantisation/saturation :math:`Q` of the sensor's interface.

Accuracy to standard uncertainty
--------------------------------
Datasheets and the paper's Table I state accuracy as "± a". Following the GUM [1]_ (§6.2-6.3,
expanded uncertainty :math:`U = k\\,u_c`) and the common manufacturer convention that a stated
accuracy is a ~95 % bound, we read ± a as an expanded uncertainty with coverage factor
``k = 2``: the combined standard uncertainty of one reading is :math:`u_c = a / k` (absolute
accuracy) or :math:`u_c = a\\,|x| / k` (relative accuracy). The combined uncertainty is split
between a bias that is fixed per sensor and noise that is new at every sample, by root-sum-square
of uncorrelated components (GUM eq. (10)): :math:`u_b = u_c\\sqrt{f}`,
:math:`\\sigma_n = u_c\\sqrt{1-f}` with ``bias_fraction`` ``f`` (default 0.5, our assumption:
Table I gives no split). Across a population of sensors the total error therefore has standard
deviation :math:`u_c` and ~95 % of readings lie within ± a.

Interfaces and quantisation
---------------------------
:data:`REGISTER_RESOLUTION` holds the value resolution of digital interfaces per quantity
(Modbus int16 registers with a decimal scale factor, SDI-12 ASCII values with fixed decimals,
pulse counts); analog 4-20 mA / 0-10 V signals go through an ``adc_bits`` ADC whose codes
``0 .. 2**bits - 1`` span the transmitter range ``scale_min .. scale_max`` of the point's
:class:`twin.spec.sensors.Interface`, so the step is ``(max - min) / (2**bits - 1)``. Readings
outside what the interface can represent saturate at its limits and get
:data:`twin.telemetry.schema.QUALITY_OUT_OF_RANGE`.

References
----------
.. [1] JCGM 100:2008, "Evaluation of measurement data - Guide to the expression of uncertainty
   in measurement" (GUM), BIPM, 2008, §5.1.2 eq. (10), §6.2-6.3.
.. [2] Modbus Organization, "MODBUS Application Protocol Specification V1.1b3", 2012, §4.3
   (16-bit registers).
.. [3] SDI-12 Support Group, "SDI-12: A Serial-Digital Interface Standard for Microprocessor-Based
   Sensors", Version 1.4, 2017, §4.4.6 (values as ASCII, at most 7 digits).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import DomainError
from twin.spec.sensors import TABLE_I, SensorPoint
from twin.telemetry.schema import QUALITY_MISSING, QUALITY_OUT_OF_RANGE, PointInfo

COVERAGE_FACTOR = 2.0
"""Coverage factor ``k`` of a stated accuracy (≈95 % for a normal error), GUM §6.2-6.3 [-]."""
BIAS_FRACTION = 0.5
"""Share of the variance ``u_c**2`` that is a fixed per-sensor bias (our assumption) [-]."""
ADC_BITS = 16
"""Resolution of the analog-input ADC of the edge I/O (12 or 16 bit cards are common) [bit]."""
INT16_MIN, INT16_MAX = -32768, 32767
"""Range of a signed 16-bit Modbus holding/input register [2]_ [count]."""

#: Value resolution of digital interfaces, per protocol and quantity [point unit per count].
#: Modbus: int16 register holding ``value / resolution`` (e.g. 0.01 °C = register ×100, the
#: usual climate-station scaling). SDI-12: the number of decimals the probe prints. Pulse: one
#: pulse of a K = 100 pulse/L meter counted over a 1 s poll, 60/(K·1 s) = 0.6 L/min. All values
#: are typical datasheet choices (ours), not from the paper.
REGISTER_RESOLUTION: dict[str, dict[str, float]] = {
    "Modbus RTU": {
        "air_t": 0.01, "air_rh": 0.01, "co2": 1.0, "leaf_t": 0.01, "sol_ec": 0.001,
        "sol_ph": 0.01, "ppfd": 0.1, "vwc": 0.1, "sub_ec": 0.001, "sub_t": 0.01,
        "flow": 0.1, "dp": 0.01, "power": 1.0,
    },
    "Modbus TCP": {
        "air_t": 0.01, "air_rh": 0.01, "co2": 1.0, "leaf_t": 0.01, "sol_ec": 0.001,
        "sol_ph": 0.01, "ppfd": 0.1, "vwc": 0.1, "sub_ec": 0.001, "sub_t": 0.01,
        "flow": 0.1, "dp": 0.01, "power": 1.0,
    },
    "SDI-12": {
        "vwc": 0.1, "sub_ec": 0.001, "sub_t": 0.1, "ppfd": 0.1, "air_t": 0.01,
        "air_rh": 0.01, "co2": 1.0, "leaf_t": 0.01,
    },
    "Pulse": {"flow": 0.6},
}
_DEFAULT_REGISTER_RESOLUTION = 0.01
_FLOAT_PROTOCOLS = ("BACnet/IP", "MQTT")  # IEEE-754 values on the wire: no extra quantisation
_ANALOG = ("4-20 mA", "0-10 V")


def accuracy_to_sigma(accuracy: ArrayLike, *, coverage_factor: float = COVERAGE_FACTOR) -> NDArray[np.float64]:
    """Standard uncertainty of a stated ± accuracy, ``u = a / k`` (GUM §6.2-6.3 [1]_).

    Parameters
    ----------
    accuracy : array_like
        Stated accuracy ``a`` [point unit] (absolute) or [-] (fraction of reading).
    coverage_factor : float
        ``k``; 2 for a ≈95 % bound of a normal error [-].

    Returns
    -------
    numpy.ndarray
        ``u`` in the unit of ``accuracy``.
    """
    a = np.asarray(accuracy, dtype=float)
    if coverage_factor <= 0 or np.any(a < 0):
        raise DomainError(
            f"expected accuracy >= 0 and coverage_factor > 0; found accuracy min "
            f"{float(np.min(a)) if a.size else 'n/a'}, coverage_factor {coverage_factor}"
        )
    return a / coverage_factor


def zone_stream_seed(seed: int, zone_id: str, *, stream: int) -> np.random.SeedSequence:
    """Seed sequence of one random stream of a zone: stable across runs and Python versions.

    ``stream`` 0 = biases, 1 = noise, 2 = fault schedule (see :mod:`twin.sensors.faults`).
    """
    return np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(zone_id.encode()), int(stream)])


def point_infos(points: Sequence[SensorPoint]) -> list[PointInfo]:
    """Telemetry point catalogue (:class:`twin.telemetry.schema.PointInfo`) of spec points.

    The interface string names the protocol and, for analog signals, the span; for digital ones
    the register resolution used by :class:`ZoneSensors`.
    """
    out: list[PointInfo] = []
    for i, p in enumerate(points):
        proto = p.interface.protocol
        if proto in _ANALOG:
            iface = f"{proto} {p.interface.scale_min:g}..{p.interface.scale_max:g} {p.unit}"
        elif proto in _FLOAT_PROTOCOLS:
            iface = f"{proto} float32"
        else:
            res = REGISTER_RESOLUTION.get(proto, {}).get(p.quantity, _DEFAULT_REGISTER_RESOLUTION)
            iface = f"{proto} resolution {res:g} {p.unit}"
        out.append(
            PointInfo(
                index=i, name=p.point, quantity=p.quantity, unit=p.unit, sensor=p.sensor,
                interface=iface, accuracy=float(p.accuracy),
                accuracy_kind="absolute" if p.accuracy_kind == "abs" else "relative",
            )
        )
    return out


def true_vector(points: Sequence[SensorPoint], states: Mapping[str, ArrayLike]) -> NDArray[np.float64]:
    """Expand true zone states onto the zone's points (co-located sensors share a true value).

    Each point takes ``states[point name]`` if present, else ``states[f"{quantity}_{role}"]``
    (solution sensors: ``sol_ec_supply``, ``sol_ec_drain``), else ``states[quantity]``.

    Parameters
    ----------
    points : sequence of SensorPoint
    states : mapping of str to float or array of shape (m,)
        True values in the points' units (e.g. ``{"air_t": 24.1, "air_rh": 65.0, ...}``).

    Returns
    -------
    numpy.ndarray, shape (n_points,) or (m, n_points)
    """
    cols = []
    for p in points:
        for key in (p.point, f"{p.quantity}_{p.role}" if p.role else None, p.quantity):
            if key is not None and key in states:
                cols.append(np.asarray(states[key], dtype=float))
                break
        else:
            raise DomainError(
                f"true_vector: no true state for point {p.point!r}; expected a key among "
                f"{[p.point, p.quantity]}, found {sorted(states)}"
            )
    return np.stack(np.broadcast_arrays(*cols), axis=-1)


@dataclass(frozen=True)
class _Digitiser:
    step: NDArray[np.float64]  # quantisation step [unit]; 0 = none
    origin: NDArray[np.float64]  # value of code 0 [unit]
    lo: NDArray[np.float64]  # lowest representable value [unit]
    hi: NDArray[np.float64]  # highest representable value [unit]


class ZoneSensors:
    """The sensors of one zone: per-point noise, fixed bias and interface quantisation.

    Parameters
    ----------
    points : sequence of SensorPoint
        The zone's points (:meth:`twin.spec.Zone.sensor_points`), in catalogue order.
    zone_id : str
        Zone id; part of the random-stream seed.
    seed : int
        Seed; the same seed gives the same biases and the same noise sequence.
    coverage_factor : float
        ``k`` of the stated accuracy [-] (see module docstring).
    bias_fraction : float
        Share ``f`` of the variance that is fixed bias, 0..1 [-].
    adc_bits : int
        ADC resolution of analog inputs [bit].

    Attributes
    ----------
    u_abs, u_rel : ndarray, shape (n,)
        Combined standard uncertainty, absolute [unit] (0 for relative sensors) and relative [-]
        (0 for absolute sensors).
    noise_abs, noise_rel : ndarray, shape (n,)
        Noise standard deviation, absolute [unit] and relative [-].
    bias_abs, bias_rel : ndarray, shape (n,)
        The drawn fixed biases, absolute [unit] and relative gain error [-].
    step : ndarray, shape (n,)
        Quantisation step [unit] (0: no quantisation beyond float32).
    """

    def __init__(
        self,
        points: Sequence[SensorPoint],
        *,
        zone_id: str,
        seed: int,
        coverage_factor: float = COVERAGE_FACTOR,
        bias_fraction: float = BIAS_FRACTION,
        adc_bits: int = ADC_BITS,
    ) -> None:
        if not points:
            raise DomainError("ZoneSensors: expected at least 1 point, found 0")
        if not 0.0 <= bias_fraction <= 1.0:
            raise DomainError(f"bias_fraction: expected within [0, 1], found {bias_fraction}")
        if not 2 <= adc_bits <= 32:
            raise DomainError(f"adc_bits: expected 2..32, found {adc_bits}")
        self.points = tuple(points)
        self.zone_id = zone_id
        self.names = tuple(p.point for p in self.points)
        n = len(self.points)
        acc = np.array([p.accuracy for p in self.points], dtype=float)
        rel = np.array([p.accuracy_kind == "rel" for p in self.points])
        u = accuracy_to_sigma(acc, coverage_factor=coverage_factor)
        self.u_abs = np.where(rel, 0.0, u)
        self.u_rel = np.where(rel, u, 0.0)
        self.noise_abs = self.u_abs * np.sqrt(1.0 - bias_fraction)
        self.noise_rel = self.u_rel * np.sqrt(1.0 - bias_fraction)
        b = np.random.default_rng(zone_stream_seed(seed, zone_id, stream=0)).standard_normal(n)
        self.bias_abs = b * self.u_abs * np.sqrt(bias_fraction)
        self.bias_rel = b * self.u_rel * np.sqrt(bias_fraction)
        self._rng = np.random.default_rng(zone_stream_seed(seed, zone_id, stream=1))
        self._dig = self._digitiser(adc_bits)

    @property
    def step(self) -> NDArray[np.float64]:
        return self._dig.step

    @property
    def span(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Lowest and highest value the interface can represent [unit]."""
        return self._dig.lo, self._dig.hi

    def _digitiser(self, adc_bits: int) -> _Digitiser:
        n = len(self.points)
        step = np.zeros(n)
        origin = np.zeros(n)
        lo = np.full(n, -np.inf)
        hi = np.full(n, np.inf)
        for i, p in enumerate(self.points):
            proto = p.interface.protocol
            if proto in _ANALOG:
                a, c = float(p.interface.scale_min), float(p.interface.scale_max)  # type: ignore[arg-type]
                step[i] = (c - a) / (2**adc_bits - 1)
                origin[i], lo[i], hi[i] = a, a, c
            elif proto in _FLOAT_PROTOCOLS:
                continue
            else:
                res = REGISTER_RESOLUTION.get(proto, {}).get(p.quantity, _DEFAULT_REGISTER_RESOLUTION)
                step[i] = res
                if proto.startswith("Modbus"):
                    lo[i], hi[i] = INT16_MIN * res, INT16_MAX * res
                else:  # SDI-12 / pulse: physical limits of the quantity (Table I transmitter span)
                    span = TABLE_I[p.quantity].scale
                    lo[i], hi[i] = span[0], span[1]
        return _Digitiser(step=step, origin=origin, lo=lo, hi=hi)

    def standard_uncertainty(
        self, values: ArrayLike, *, columns: Sequence[int] | None = None
    ) -> NDArray[np.float64]:
        """Combined standard uncertainty ``u_c`` of readings [unit], shape of ``values``.

        ``values`` has the zone's points as its last dimension, or only the points ``columns``
        (e.g. one group from :func:`twin.sensors.crosscheck.peer_groups`).
        """
        x = np.asarray(values, dtype=float)
        idx = slice(None) if columns is None else list(columns)
        return self.u_abs[idx] + self.u_rel[idx] * np.abs(x)

    def sense(self, true_values: ArrayLike) -> NDArray[np.float64]:
        """Analog sensor output before the interface: bias and noise added, not quantised.

        Parameters
        ----------
        true_values : array_like, shape (n,) or (m, n)
            True values in the points' units.

        Returns
        -------
        numpy.ndarray, float64, same shape
        """
        x = np.asarray(true_values, dtype=float)
        if x.shape[-1:] != (len(self.points),):
            raise DomainError(
                f"zone {self.zone_id!r}: expected true values with last dimension "
                f"{len(self.points)}, found shape {x.shape}"
            )
        eps = self._rng.standard_normal(x.shape)
        sigma = self.noise_abs + self.noise_rel * np.abs(x)
        return x * (1.0 + self.bias_rel) + self.bias_abs + eps * sigma

    def digitise(self, raw: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
        """Interface quantisation and saturation of sensed values.

        Returns
        -------
        values : float64 array, same shape as ``raw`` (NaN stays NaN)
        quality : uint8 array
            ``QUALITY_OUT_OF_RANGE`` where the value saturated, ``QUALITY_MISSING`` where NaN.
        """
        r = np.asarray(raw, dtype=float)
        d = self._dig
        with np.errstate(invalid="ignore"):
            out_of_range = (r < d.lo) | (r > d.hi)
        y = np.clip(r, d.lo, d.hi)
        has_step = d.step > 0
        safe = np.where(has_step, d.step, 1.0)
        q = d.origin + np.round((y - d.origin) / safe) * safe
        y = np.where(has_step, q, y)
        quality = np.where(out_of_range, QUALITY_OUT_OF_RANGE, 0).astype(np.uint8)
        quality[np.isnan(y)] |= QUALITY_MISSING
        return y, quality

    def measure(self, true_values: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
        """Readings of true values: :meth:`sense` then :meth:`digitise` (no faults)."""
        return self.digitise(self.sense(true_values))
