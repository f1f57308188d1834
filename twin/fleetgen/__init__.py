"""The simulated fleet: fleet files, true point values from the twin, telemetry generation.

- :mod:`twin.fleetgen.fleet`: fleet files (:func:`load_fleet`).
- :mod:`twin.fleetgen.truth`: the twin's state -> true values of every Table I point.
- :mod:`twin.fleetgen.generate`: one facility's MCAP file (:func:`generate_facility`) and a whole
  fleet on a process pool (:func:`generate_fleet`).
- :mod:`twin.fleetgen.bench`: ``canopy bench fleet``.

See ``docs/fleet.md``.
"""

from twin.fleetgen.fleet import Fleet, FleetEntry, facility_seed, load_fleet
from twin.fleetgen.generate import generate_facility, generate_fleet, make_controller, simulate_facility

__all__ = ["Fleet", "FleetEntry", "facility_seed", "generate_facility", "generate_fleet", "load_fleet",
           "make_controller", "simulate_facility"]
