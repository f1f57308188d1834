"""Declared timebase of an edge: real time, or a simulated run at ``speed`` from an epoch.

An edge whose clock runs faster than the wall clock (``canopy edge run --speed 60``) stamps its
samples with *simulated* times that run ahead of every real clock: after one wall minute at 60×
they are an hour in the future. The cloud must not mistake them for the facility's real data
(they would fill the facility's future coverage, and the next real-time run would find its time
line already covered), nor drop them as clock skew. So the edge *declares* its timebase in every
telemetry put and the cloud files the samples under the declared run, apart from real time.

Declaration (:class:`Timebase`): ``run_id`` (16 random bytes, one per agent start), ``speed``
(simulated seconds per wall second), and one anchor: simulated time ``sim_epoch_ns`` was reached
at wall time ``wall_epoch_ns`` (ns since the Unix epoch, the edge's clock). The declared clock
is ``sim(wall) = sim_epoch_ns + speed × (wall − wall_epoch_ns)``.

It travels in the telemetry attachment (:mod:`twin.telemetry.keyspace`, which packs and parses
it) and in the MCAP metadata record ``canopy.timebase`` of a simulated run's buffer segments
(:meth:`Timebase.metadata`, :data:`twin.telemetry.writer.TIMEBASE_METADATA_NAME`).
"""

from __future__ import annotations

import math
import uuid
from dataclasses import dataclass
from typing import Any

MAX_SPEED = 1e6
"""Largest declared speed accepted [simulated s per wall s]."""


class TimebaseError(ValueError):
    """A timebase declaration is malformed or out of range."""


@dataclass(frozen=True)
class Timebase:
    """A declared simulated clock: ``sim(wall) = sim_epoch_ns + speed × (wall − wall_epoch_ns)``.

    Parameters
    ----------
    run_id : str
        32 lowercase hex digits (16 bytes), unique per run.
    speed : float
        Simulated seconds per wall second.
    sim_epoch_ns, wall_epoch_ns : int
        The anchor [ns since the Unix epoch]: simulated time ``sim_epoch_ns`` at wall time
        ``wall_epoch_ns`` (the edge's clock).
    """

    run_id: str
    speed: float
    sim_epoch_ns: int
    wall_epoch_ns: int

    def __post_init__(self) -> None:
        check_speed(self.speed)
        try:
            raw = bytes.fromhex(self.run_id)
        except ValueError:
            raw = b""
        if len(raw) != 16 or self.run_id != raw.hex():
            raise TimebaseError(f"timebase run_id: expected 32 lowercase hex digits, found {self.run_id!r}")

    @classmethod
    def new(cls, *, speed: float, sim_epoch_ns: int, wall_epoch_ns: int) -> "Timebase":
        """A timebase with a fresh random run id."""
        return cls(uuid.uuid4().hex, float(speed), int(sim_epoch_ns), int(wall_epoch_ns))

    def sim_time_ns(self, wall_ns: int | float) -> float:
        """Declared simulated time at wall time ``wall_ns`` [ns]."""
        return self.sim_epoch_ns + self.speed * (wall_ns - self.wall_epoch_ns)

    def to_dict(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "speed": self.speed, "sim_epoch_ns": self.sim_epoch_ns,
                "wall_epoch_ns": self.wall_epoch_ns}

    def metadata(self) -> dict[str, str]:
        """The MCAP metadata record ``canopy.timebase`` (string values)."""
        return {k: repr(v) if isinstance(v, float) else str(v) for k, v in self.to_dict().items()}


def check_speed(speed: float) -> float:
    """``speed`` if it is a finite number in ``(0, MAX_SPEED]``, else :class:`TimebaseError`."""
    if not isinstance(speed, (int, float)) or not math.isfinite(speed) or not 0 < speed <= MAX_SPEED:
        raise TimebaseError(f"timebase speed: expected a finite number in (0, {MAX_SPEED:g}] simulated seconds "
                            f"per wall second, found {speed!r}")
    return float(speed)
