"""The simulated fleet: telemetry generation from fleet files (:mod:`twin.spec.fleet`; true point
values from the twin: :mod:`twin.sensors.truth`).

- :mod:`twin.fleetgen.generate`: one facility's MCAP file (:func:`generate_facility`) and a whole
  fleet on a process pool (:func:`generate_fleet`).
``canopy bench fleet`` is :mod:`fleet.bench` (it also runs the edge agents' workload).

See ``docs/fleet.md``.
"""

from twin.fleetgen.generate import generate_facility, generate_fleet, simulate_facility

__all__ = ["generate_facility", "generate_fleet", "simulate_facility"]
