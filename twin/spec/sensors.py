"""Sensors per control zone, after Table I of the paper.

:data:`TABLE_I` transcribes the paper's "Sensor Specifications Per Control Zone" (quantity,
sensor type, accuracy, interface, quantity per zone). A zone declares how many sensors of each
quantity it has in :class:`SensorCounts`; :func:`sensor_points` expands that into the zone's
point list with stable names (``air_t_1``, ``air_rh_2``, ``co2_1``, ``ppfd_1``, ``vwc_3``, ...).
Air temperature and humidity sensor *i* are one aspirated climate station and therefore share
the ``station`` id (co-located redundant sensors); substrate VWC, EC and temperature probe *i*
likewise share one capacitance-probe station.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pydantic import Field, model_validator

from twin.spec._base import SpecModel

Quantity = Literal[
    "air_t", "air_rh", "co2", "ppfd", "vwc", "sub_ec", "sub_t", "sol_ec", "sol_ph", "flow",
    "dp", "power", "leaf_t",
]
Protocol = Literal[
    "Modbus RTU", "Modbus TCP", "4-20 mA", "0-10 V", "SDI-12", "Pulse", "BACnet/IP", "MQTT",
]


@dataclass(frozen=True)
class SensorClass:
    """One row of the paper's Table I."""

    parameter: str
    sensor_type: str
    accuracy: float
    accuracy_kind: Literal["abs", "rel"]
    interfaces: tuple[Protocol, ...]
    qty_min: int
    qty_max: int
    unit: str
    scale: tuple[float, float]  # range of an analog (4-20 mA) signal in ``unit``


#: Table I of the paper (accuracy "rel" is a fraction of reading). Scaling ranges for analog
#: signals are typical transmitter spans (ours, not from the paper).
TABLE_I: dict[str, SensorClass] = {
    "air_t": SensorClass("Air temperature", "Aspirated climate station", 0.1, "abs",
                         ("Modbus RTU",), 2, 4, "degC", (-20.0, 60.0)),
    "air_rh": SensorClass("Relative humidity", "Aspirated climate station", 1.5, "abs",
                          ("Modbus RTU",), 2, 4, "%", (0.0, 100.0)),
    "co2": SensorClass("CO2 concentration", "NDIR sensor", 50.0, "abs",
                       ("Modbus RTU", "4-20 mA"), 1, 2, "ppm", (0.0, 2000.0)),
    "ppfd": SensorClass("PAR/PPFD", "Quantum sensor (400-700 nm)", 0.05, "rel",
                        ("SDI-12", "4-20 mA"), 1, 2, "umol/m2/s", (0.0, 2500.0)),
    "vwc": SensorClass("Substrate VWC", "Capacitance probe", 3.0, "abs",
                       ("SDI-12",), 3, 8, "%", (0.0, 100.0)),
    "sub_ec": SensorClass("Substrate EC", "Capacitance probe", 0.10, "rel",
                          ("SDI-12",), 3, 8, "mS/cm", (0.0, 20.0)),
    "sub_t": SensorClass("Substrate temperature", "Thermistor", 0.5, "abs",
                         ("SDI-12",), 3, 8, "degC", (-10.0, 50.0)),
    "sol_ec": SensorClass("Solution EC (in/out)", "Inline transmitter", 0.02, "rel",
                          ("4-20 mA", "Modbus RTU"), 2, 2, "mS/cm", (0.0, 10.0)),
    "sol_ph": SensorClass("Solution pH (in/out)", "ISFET / glass electrode", 0.02, "abs",
                          ("4-20 mA", "Modbus RTU"), 2, 2, "pH", (0.0, 14.0)),
    "flow": SensorClass("Water flow", "Pulse flow meter", 0.02, "rel",
                        ("Pulse",), 1, 4, "L/min", (0.0, 500.0)),
    "dp": SensorClass("Differential pressure", "Transmitter", 1.0, "abs",
                      ("4-20 mA",), 1, 1, "Pa", (-50.0, 50.0)),
    "power": SensorClass("Power consumption", "CT clamp per circuit", 0.01, "rel",
                         ("4-20 mA",), 4, 16, "W", (0.0, 100000.0)),
    "leaf_t": SensorClass("Leaf temperature", "IR thermometer", 0.5, "abs",
                          ("Modbus RTU",), 1, 2, "degC", (-10.0, 60.0)),
}

#: Quantities measured by one shared physical station (co-located sensors).
_STATION_OF: dict[str, str] = {
    "air_t": "clim", "air_rh": "clim", "vwc": "sub", "sub_ec": "sub", "sub_t": "sub",
}


class Interface(SpecModel):
    """How a point is read; analog interfaces carry their scaling range."""

    protocol: Protocol
    scale_min: float | None = Field(
        None, ge=-1e9, le=1e9, description="value at 4 mA / 0 V [point unit]"
    )
    scale_max: float | None = Field(
        None, ge=-1e9, le=1e9, description="value at 20 mA / 10 V [point unit]"
    )

    @model_validator(mode="after")
    def _analog_scaled(self) -> "Interface":
        analog = self.protocol in ("4-20 mA", "0-10 V")
        if analog and (self.scale_min is None or self.scale_max is None):
            raise ValueError(
                f"expected scale_min and scale_max for analog protocol {self.protocol!r}; "
                f"found scale_min={self.scale_min}, scale_max={self.scale_max}"
            )
        if analog and self.scale_min >= self.scale_max:  # type: ignore[operator]
            raise ValueError(
                f"expected scale_min < scale_max; found {self.scale_min} >= {self.scale_max}"
            )
        return self


class SensorPoint(SpecModel):
    """One measured point of a zone."""

    point: str = Field(pattern=r"^[a-z][a-z0-9_]*_[0-9]+$", description="stable point name")
    quantity: Quantity
    unit: str
    sensor: str = Field(description="sensor type (Table I)")
    interface: Interface
    accuracy: float = Field(ge=0, description="accuracy, in ``unit`` (abs) or fraction (rel)")
    accuracy_kind: Literal["abs", "rel"]
    station: str = Field(description="physical station id; co-located sensors share it")
    index: int = Field(ge=1, description="1-based index among sensors of the quantity")
    role: Literal["", "supply", "drain"] = Field(
        "", description="for in/out solution sensors: supply (in) or drain (out)"
    )


class SensorCounts(SpecModel):
    """How many sensors of each quantity a zone has: 0 (absent) or within Table I's range.

    Field names are the :data:`Quantity` codes; counts are dimensionless [-].
    """

    air_t: int = 2
    air_rh: int = 2
    co2: int = 1
    ppfd: int = 1
    vwc: int = 3
    sub_ec: int = 3
    sub_t: int = 3
    sol_ec: int = 0
    sol_ph: int = 0
    flow: int = 1
    dp: int = 0
    power: int = 4
    leaf_t: int = 0
    interfaces: dict[Quantity, Interface] = Field(
        default_factory=dict, description="per-quantity interface overrides"
    )

    @model_validator(mode="after")
    def _within_table(self) -> "SensorCounts":
        for q, row in TABLE_I.items():
            n = getattr(self, q)
            if n != 0 and not row.qty_min <= n <= row.qty_max:
                raise ValueError(
                    f"{q}: expected 0 or {row.qty_min}..{row.qty_max} sensors per zone "
                    f"(paper Table I); found {n}"
                )
        if self.air_t != self.air_rh:
            raise ValueError(
                "expected air_t == air_rh (one aspirated station measures both); "
                f"found air_t={self.air_t}, air_rh={self.air_rh}"
            )
        return self


def default_interface(quantity: str) -> Interface:
    """Interface of a quantity: the first one Table I lists, with its analog scaling."""
    row = TABLE_I[quantity]
    proto = row.interfaces[0]
    if proto in ("4-20 mA", "0-10 V"):
        return Interface(protocol=proto, scale_min=row.scale[0], scale_max=row.scale[1])
    return Interface(protocol=proto)


def sensor_points(counts: SensorCounts) -> list[SensorPoint]:
    """Expand sensor counts into the zone's point list, in Table I order.

    Point names are ``{quantity}_{i}`` with ``i`` from 1; they depend only on the counts, so
    they are stable across runs and versions.
    """
    points: list[SensorPoint] = []
    for q, row in TABLE_I.items():
        iface = counts.interfaces.get(q) or default_interface(q)  # type: ignore[arg-type]
        for i in range(1, getattr(counts, q) + 1):
            station = f"{_STATION_OF.get(q, q)}_{i}"
            role: Literal["", "supply", "drain"] = ""
            if q in ("sol_ec", "sol_ph"):
                role = "supply" if i == 1 else "drain"
                station = f"sol_{role}"
            points.append(
                SensorPoint(
                    point=f"{q}_{i}", quantity=q, unit=row.unit, sensor=row.sensor_type,  # type: ignore[arg-type]
                    interface=iface, accuracy=row.accuracy, accuracy_kind=row.accuracy_kind,
                    station=station, index=i, role=role,
                )
            )
    return points
