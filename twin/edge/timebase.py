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

Attachment of a telemetry put (``canopy/<facility>/<zone>/telemetry``), all little-endian:

====  =======  =============================================================
off   type     field
====  =======  =============================================================
0     uint32   sequence number
4     int64    publish wall time [ns since the Unix epoch] (live puts)
12    4 bytes  magic ``CTB1`` (Canopy timebase, version 1)
16    float64  speed [simulated s per wall s], finite, ``0 < speed <= 1e6``
24    int64    ``sim_epoch_ns`` [ns]
32    int64    ``wall_epoch_ns`` [ns]
40    16 bytes run id
====  =======  =============================================================

4 bytes: sequence only; 12 bytes: real time with publish time; 56 bytes: declared simulated
time. Any other length or a wrong magic is refused by the ingest with the reason.
"""

from __future__ import annotations

import math
import struct
import uuid
from dataclasses import dataclass
from typing import Any

from twin.telemetry.writer import TIMEBASE_METADATA_NAME

MAGIC = b"CTB1"
MAX_SPEED = 1e6
"""Largest declared speed accepted [simulated s per wall s]."""
ATTACHMENT_SEQ = 4
ATTACHMENT_REAL = 12
ATTACHMENT_SIM = 56
_SIM = struct.Struct("<Iq4sdqq16s")
assert _SIM.size == ATTACHMENT_SIM
METADATA_NAME = TIMEBASE_METADATA_NAME
"""Name of the MCAP metadata record in which the edge's buffer segments declare the timebase."""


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


def pack_attachment(seq: int, publish_ns: int | None = None, timebase: Timebase | None = None) -> bytes:
    """The attachment of a telemetry put (see the module docstring)."""
    if timebase is not None:
        if publish_ns is None:
            raise TimebaseError("a timebase attachment needs the publish time")
        return _SIM.pack(seq & 0xFFFFFFFF, int(publish_ns), MAGIC, timebase.speed, timebase.sim_epoch_ns,
                         timebase.wall_epoch_ns, bytes.fromhex(timebase.run_id))
    if publish_ns is None:
        return struct.pack("<I", seq & 0xFFFFFFFF)
    return struct.pack("<Iq", seq & 0xFFFFFFFF, int(publish_ns))


def parse_attachment(att: bytes | None) -> tuple[int, Timebase | None]:
    """``(publish_ns or -1, timebase or None)`` of a telemetry attachment.

    Raises
    ------
    TimebaseError
        A length other than 0, 4, 12 or 56 bytes, a wrong magic, or a declared speed out of range.
    """
    if not att:
        return -1, None
    n = len(att)
    if n == ATTACHMENT_SEQ:
        return -1, None
    if n == ATTACHMENT_REAL:
        return int.from_bytes(att[4:12], "little", signed=True), None
    if n == ATTACHMENT_SIM:
        _seq, pub, magic, speed, sim0, wall0, run = _SIM.unpack(att)
        if magic != MAGIC:
            raise TimebaseError(f"telemetry attachment: expected magic {MAGIC!r} at bytes 12..15 of a 56-byte "
                                f"timebase attachment, found {magic!r}")
        return int(pub), Timebase(run.hex(), speed, int(sim0), int(wall0))
    raise TimebaseError(f"telemetry attachment: expected 4, 12 or 56 bytes (sequence; + publish time; + "
                        f"timebase declaration, docs/edge.md), found {n} bytes")
