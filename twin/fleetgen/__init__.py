"""The simulated fleet: fleet files and telemetry generation (true point values from the twin:
:mod:`twin.sensors.truth`).

- :mod:`twin.fleetgen.fleet`: fleet files (:func:`load_fleet`).
- :mod:`twin.fleetgen.generate`: one facility's MCAP file (:func:`generate_facility`) and a whole
  fleet on a process pool (:func:`generate_fleet`).
- :mod:`twin.fleetgen.bench`: ``canopy bench fleet``.

See ``docs/fleet.md``.
"""

from twin.fleetgen.fleet import Fleet, FleetEntry, facility_seed, load_fleet
from twin.fleetgen.generate import generate_facility, generate_fleet, simulate_facility

__all__ = ["Fleet", "FleetEntry", "facility_seed", "generate_facility", "generate_fleet", "load_fleet",
           "simulate_facility"]
