"""Weather: EPW/TMY3 readers, climate normals and a seeded generator, forecasts, sun position.

Everything returns a :class:`WeatherSeries` (numpy arrays, time in seconds since the epoch UTC).
"""

from twin.weather.epw import read_epw
from twin.weather.forecast import Forecast, ForecastErrorModel, make_forecast
from twin.weather.normals import (
    GeneratorParams,
    Normals,
    generate_weather,
    load_normals,
    station_normals,
)
from twin.weather.series import WeatherSeries, to_epoch_s
from twin.weather.solar import SunPosition, clear_sky_ghi, sun_position
from twin.weather.tmy3 import read_tmy3

__all__ = [
    "Forecast", "ForecastErrorModel", "GeneratorParams", "Normals", "SunPosition",
    "WeatherSeries", "clear_sky_ghi", "generate_weather", "load_normals", "make_forecast",
    "read_epw", "read_tmy3", "station_normals", "sun_position", "to_epoch_s",
]
