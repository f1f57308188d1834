r"""Apparent sky temperature for the long-wave loss of greenhouse covers.

Weather files that carry an effective sky temperature (``t_sky_c``) are used as they are. Where a
file has none, the sky is estimated from the screen-level air temperature, humidity and, where
known, the cloud fraction:

* clear sky, Berdahl & Martin (1984): :math:`\varepsilon_{clr} = 0.711 + 0.56\,(T_d/100) +
  0.73\,(T_d/100)^2` with the dew point :math:`T_d` [degC] (fitted to 6 US sites, night and day);
* clouds, Crawford & Duchon (1999) eq. 20: :math:`\varepsilon = c + (1 - c)\,\varepsilon_{clr}`
  with the cloud fraction :math:`c` (clouds radiate as black bodies at the air temperature);
  by day :math:`c = 1 - k_t`, :math:`k_t` the ratio of measured to clear-sky global irradiance
  (Crawford & Duchon's definition), interpolated linearly across the night;
* :math:`T_{sky} = \varepsilon^{1/4}\,T_a` (Kelvin), the temperature of a black sky emitting the
  same downward long-wave radiation :math:`\varepsilon\sigma T_a^4`.

References
----------
.. [1] P. Berdahl and M. Martin, "Emissivity of clear skies," *Solar Energy*, vol. 32, no. 5,
   pp. 663--664, 1984.
.. [2] T. M. Crawford and C. E. Duchon, "An improved parameterization for estimating effective
   atmospheric emissivity for use in calculating daytime downwelling longwave radiation,"
   *J. Appl. Meteorol.*, vol. 38, pp. 474--480, 1999.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin import psychro

__all__ = ["clear_sky_emissivity", "sky_temperature_c", "cloud_fraction"]

_T0_K = 273.15
#: clear-sky GHI [W/m2] below which the clear-sky index is not used for the cloud fraction
_MIN_CS_W_M2 = 50.0


def clear_sky_emissivity(dewpoint_c: ArrayLike) -> NDArray[np.float64]:
    """Clear-sky effective emissivity [-] from the dew point [degC]; Berdahl & Martin (1984)."""
    td = np.asarray(dewpoint_c, dtype=np.float64) / 100.0
    return np.clip(0.711 + 0.56 * td + 0.73 * td * td, 0.0, 1.0)


def sky_temperature_c(t_air_c: ArrayLike, rh_pct: ArrayLike, cloud_frac: ArrayLike = 0.0) -> NDArray[np.float64]:
    """Apparent sky temperature [degC] from air temperature [degC], RH [%] and cloud fraction [-].

    ``cloud_frac`` 0 (default) is a clear sky, the coldest sky for the given air; see the module
    docstring for the formulas and sources.
    """
    t = np.asarray(t_air_c, dtype=np.float64)
    rh = np.clip(np.asarray(rh_pct, dtype=np.float64), 1.0, 100.0)
    c = np.clip(np.asarray(cloud_frac, dtype=np.float64), 0.0, 1.0)
    eps = c + (1.0 - c) * clear_sky_emissivity(psychro.dew_point_c(t, rh))
    return eps ** 0.25 * (t + _T0_K) - _T0_K


def cloud_fraction(ghi_w_m2: ArrayLike, ghi_clear_w_m2: ArrayLike) -> NDArray[np.float64]:
    """Cloud fraction [-] per sample: ``1 - GHI/GHI_clear`` (clipped to [0, 1]) where the clear-sky
    GHI is at least 50 W/m2, interpolated linearly (by sample index) across night and twilight;
    0 (clear) when no sample is in daylight. Crawford & Duchon (1999)."""
    g = np.asarray(ghi_w_m2, dtype=np.float64)
    cs = np.asarray(ghi_clear_w_m2, dtype=np.float64)
    day = cs >= _MIN_CS_W_M2
    if not day.any():
        return np.zeros(g.shape)
    idx = np.arange(g.size)
    c_day = 1.0 - np.clip(g[day] / cs[day], 0.0, 1.0)
    return np.interp(idx, idx[day], c_day)
