"""Facility specification: location, tariff, zones, adjacency and recipes.

Facility-level checks: zone ids unique; adjacency refers to existing, distinct zones, at most
once per pair; every zone's recipe exists; the facility kind agrees with its zones; the tariff
covers every hour of every day type of every month exactly once.
"""

from __future__ import annotations

from typing import Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from pydantic import Field, field_validator, model_validator

from twin.spec._base import SpecModel
from twin.spec.recipe import Recipe
from twin.spec.zone import Zone

DayType = Literal["all", "weekday", "weekend"]


class Location(SpecModel):
    """Site location."""

    latitude_deg: float = Field(ge=-90, le=90, description="latitude, north positive [°]")
    longitude_deg: float = Field(ge=-180, le=180, description="longitude, east positive [°]")
    elevation_m: float = Field(ge=-500, le=6000, description="elevation above sea level [m]")
    time_zone: str = Field(description="IANA time zone, e.g. 'America/Los_Angeles'")
    state: str = Field("", pattern=r"^([A-Z]{2})?$", description="U.S. state code")
    city: str = ""

    @field_validator("time_zone")
    @classmethod
    def _tz(cls, v: str) -> str:
        try:
            ZoneInfo(v)
        except (ZoneInfoNotFoundError, ValueError) as exc:
            raise ValueError(f"expected an IANA time zone name; found {v!r}") from exc
        return v


class TouPeriod(SpecModel):
    """One time-of-use price period: local hours ``[start_hour, end_hour)``."""

    name: str = Field(min_length=1)
    price_usd_kwh: float = Field(ge=0, le=5, description="energy price [USD/kWh]")
    start_hour: int = Field(ge=0, le=23, description="first local hour [h]")
    end_hour: int = Field(ge=1, le=24, description="end local hour, exclusive [h]")
    days: DayType = "all"
    months: list[int] = Field(
        default_factory=lambda: list(range(1, 13)), description="months 1-12 it applies in"
    )

    @model_validator(mode="after")
    def _order(self) -> "TouPeriod":
        if self.end_hour <= self.start_hour:
            raise ValueError(
                f"period {self.name!r}: expected start_hour < end_hour; found "
                f"{self.start_hour} >= {self.end_hour}"
            )
        bad = [m for m in self.months if not 1 <= m <= 12]
        if bad or not self.months:
            raise ValueError(f"period {self.name!r}: expected months within 1..12; found {self.months}")
        return self

    def applies(self, *, hour: int, weekday: bool, month: int) -> bool:
        """Whether the period covers local ``hour`` of a (week)day in ``month``."""
        day_ok = self.days == "all" or (self.days == "weekday") == weekday
        return day_ok and month in self.months and self.start_hour <= hour < self.end_hour


class Tariff(SpecModel):
    """Utility tariff: time-of-use energy prices plus demand, gas, water and CO2 prices."""

    name: str = ""
    source: str = Field("", description="utility schedule the numbers come from")
    periods: list[TouPeriod] = Field(min_length=1)
    demand_usd_kw_month: float = Field(0.0, ge=0, le=100, description="demand charge [USD/kW/month]")
    gas_usd_kwh: float = Field(0.03, ge=0, le=1, description="natural gas price [USD/kWh_th]")
    water_usd_m3: float = Field(1.5, ge=0, le=20, description="water price [USD/m³]")
    co2_usd_kg: float = Field(0.2, ge=0, le=10, description="liquid CO2 price [USD/kg]")

    @model_validator(mode="after")
    def _coverage(self) -> "Tariff":
        for month in range(1, 13):
            for weekday in (True, False):
                for hour in range(24):
                    hits = [p.name for p in self.periods
                            if p.applies(hour=hour, weekday=weekday, month=month)]
                    if len(hits) != 1:
                        kind = "weekday" if weekday else "weekend"
                        raise ValueError(
                            f"expected exactly one tariff period at month {month}, {kind}, hour "
                            f"{hour}; found {len(hits)} {hits}"
                        )
        return self

    def price_usd_kwh(self, *, hour: int, weekday: bool, month: int) -> float:
        """Energy price [USD/kWh] at local ``hour`` (0-23) of a (week)day in ``month``."""
        for p in self.periods:
            if p.applies(hour=hour, weekday=weekday, month=month):
                return p.price_usd_kwh
        raise ValueError(f"expected hour 0-23 and month 1-12; found hour={hour}, month={month}")


class Adjacency(SpecModel):
    """A partition between two zones exchanging heat (and air through ``open_area_m2``)."""

    zone_a: str
    zone_b: str
    area_m2: float = Field(gt=0, le=1e5, description="partition area [m²]")
    u_w_m2k: float = Field(gt=0, le=8, description="partition U-value [W/m²K]")
    open_area_m2: float = Field(0.0, ge=0, le=1e3, description="permanent opening (doors) [m²]")


class Facility(SpecModel):
    """A controlled-environment agriculture facility."""

    id: str = Field(pattern=r"^[a-z0-9][a-z0-9_-]*$")
    name: str = Field(min_length=1)
    kind: Literal["greenhouse", "indoor", "vertical_farm"]
    location: Location
    climate_zone: str = Field(
        pattern=r"^[0-8][ABC]?$", description="ASHRAE 169 climate zone, e.g. '3B', '5A'"
    )
    weather_station: str = Field(
        "", description="id of the climate-normals station (datasets/climate/normals.csv)"
    )
    tariff: Tariff
    zones: list[Zone] = Field(min_length=1)
    adjacency: list[Adjacency] = Field(default_factory=list)
    recipes: dict[str, Recipe] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _facility_checks(self) -> "Facility":
        ids = [z.id for z in self.zones]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"expected unique zone ids; found repeated {dup}")
        known = set(ids)
        pairs: set[frozenset[str]] = set()
        for i, adj in enumerate(self.adjacency):
            for end in (adj.zone_a, adj.zone_b):
                if end not in known:
                    raise ValueError(
                        f"adjacency[{i}]: expected an existing zone id (one of {sorted(known)}); "
                        f"found {end!r}"
                    )
            if adj.zone_a == adj.zone_b:
                raise ValueError(f"adjacency[{i}]: expected two different zones; found {adj.zone_a!r} twice")
            pair = frozenset((adj.zone_a, adj.zone_b))
            if pair in pairs:
                raise ValueError(f"adjacency[{i}]: pair {sorted(pair)} declared twice")
            pairs.add(pair)
        for z in self.zones:
            if z.recipe is None:
                continue
            if z.recipe not in self.recipes:
                raise ValueError(
                    f"zone {z.id!r}: expected recipe among {sorted(self.recipes)}; found {z.recipe!r}"
                )
            rec = self.recipes[z.recipe]
            assert z.crop is not None  # Zone guarantees a crop when a recipe is set
            if rec.crop != z.crop.species:
                raise ValueError(
                    f"zone {z.id!r}: expected crop.species equal to recipe {rec.id!r} crop "
                    f"{rec.crop!r}; found {z.crop.species!r}"
                )
            if abs(rec.cycle_days - z.crop.cycle_days) > 1e-6:
                raise ValueError(
                    f"zone {z.id!r}: expected crop.cycle_days equal to recipe {rec.id!r} length "
                    f"{rec.cycle_days} days; found {z.crop.cycle_days}"
                )
        for key, rec in self.recipes.items():
            if key != rec.id:
                raise ValueError(f"recipes: key {key!r} differs from the recipe id {rec.id!r}")
        kinds = {z.kind for z in self.zones}
        if self.kind == "greenhouse" and "greenhouse" not in kinds:
            raise ValueError("expected at least one greenhouse zone in a greenhouse facility; found none")
        if self.kind != "greenhouse" and kinds != {"indoor"}:
            raise ValueError(
                f"expected only indoor zones in a {self.kind!r} facility; found kinds {sorted(kinds)}"
            )
        return self

    def zone(self, zone_id: str) -> Zone:
        """The zone with id ``zone_id``."""
        for z in self.zones:
            if z.id == zone_id:
                return z
        raise KeyError(f"expected a zone id among {[z.id for z in self.zones]}; found {zone_id!r}")

    @property
    def floor_area_m2(self) -> float:
        """Total zone floor area [m²]."""
        return sum(z.floor_area_m2 for z in self.zones)
