"""Physical constants used by the zone physics kernel, each with its unit and source.

The psychrometric coefficients are imported from :mod:`twin.psychro` so that the jitted helpers in
:mod:`twin.physics.kernel` use exactly the same numbers as the vectorised edge functions.

References
----------
.. [1] R. G. Allen, L. S. Pereira, D. Raes, and M. Smith, "Crop evapotranspiration: Guidelines for
   computing crop water requirements," FAO Irrigation and Drainage Paper 56, FAO, Rome, 1998.
.. [2] ASHRAE, *ASHRAE Handbook---Fundamentals (SI)*, ch. 1 "Psychrometrics", Atlanta, 2017.
.. [3] K. J. McCree, "Test of current definitions of photosynthetically active radiation against
   leaf photosynthesis data," *Agric. Meteorol.*, vol. 10, pp. 443--453, 1972.
.. [4] CODATA 2018 recommended values (molar gas constant); IUPAC 2013 standard atomic weights.
"""

from __future__ import annotations

from twin.psychro import (
    EPSILON_MW_RATIO,
    MAGNUS_A_KPA,
    MAGNUS_B,
    MAGNUS_C_C,
    T_ZERO_CELSIUS_K,
)

__all__ = [
    "MAGNUS_A_PA",
    "MAGNUS_B",
    "MAGNUS_C_C",
    "EPSILON_MW_RATIO",
    "T_ZERO_CELSIUS_K",
    "R_UNIVERSAL_J_MOL_K",
    "M_DRY_AIR_KG_MOL",
    "M_CO2_KG_MOL",
    "R_DRY_AIR_J_KG_K",
    "CP_DRY_AIR_J_KG_K",
    "LATENT_HEAT_J_KG",
    "RHO_WATER_KG_M3",
    "T_REF_AIR_K",
    "PAR_FRACTION_SOLAR",
    "PAR_UMOL_PER_J_SOLAR",
]

#: Magnus prefactor in pascal [Pa]; 0.61094 kPa, Alduchov & Eskridge 1996 (paper eq. 1).
MAGNUS_A_PA: float = MAGNUS_A_KPA * 1000.0
#: Molar gas constant [J/(mol K)]; CODATA 2018 [4].
R_UNIVERSAL_J_MOL_K: float = 8.314462618
#: Molar mass of dry air [kg/mol]; ASHRAE 2017 ch. 1 [2] (28.966 g/mol).
M_DRY_AIR_KG_MOL: float = 0.028966
#: Molar mass of CO2 [kg/mol]; IUPAC standard atomic weights [4] (44.009 g/mol).
M_CO2_KG_MOL: float = 0.044009
#: Specific gas constant of dry air [J/(kg K)]; R/M_da, ASHRAE 2017 ch. 1 [2] (287.042).
R_DRY_AIR_J_KG_K: float = R_UNIVERSAL_J_MOL_K / M_DRY_AIR_KG_MOL
#: Specific heat of dry air at constant pressure [J/(kg K)]; ASHRAE 2017 ch. 1 eq. 32 [2].
CP_DRY_AIR_J_KG_K: float = 1006.0
#: Latent heat of vaporisation of water at about 20 degC [J/kg]; FAO-56 [1] p. 31 (2.45 MJ/kg).
LATENT_HEAT_J_KG: float = 2.45e6
#: Density of liquid water [kg/m3]; 998 kg/m3 at 20 degC (IAPWS), rounded as in FAO-56 [1].
RHO_WATER_KG_M3: float = 1000.0
#: Reference air temperature fixing the dry-air mass and molar density of a zone [K] (20 degC).
#: The model holds each zone's dry-air mass constant (see docs/physics.md, known limits).
T_REF_AIR_K: float = 293.15
#: Fraction of global solar irradiance in the PAR band (400-700 nm) [-]; McCree 1972 [3] (0.45-0.50).
PAR_FRACTION_SOLAR: float = 0.45
#: Photon content of solar PAR [umol/J]; McCree 1972 [3] (4.57 umol/J for daylight).
PAR_UMOL_PER_J_SOLAR: float = 4.57
