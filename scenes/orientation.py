"""Mars' orientation: the IAU 2015 rotation model with its periodic terms.

Source: Archinal et al. (2018), "Report of the IAU Working Group on Cartographic Coordinates and Rotational
Elements: 2015", Celest. Mech. Dyn. Astr. 130:22, Table 2 (Mars). Angles in degrees; ``T`` in Julian
centuries and ``d`` in days of TDB from J2000.0. The body-fixed frame B (see :mod:`marsopnav.scenes.frames`)
is related to ICRF by ``dcm_BN = R3(W) R1(90 deg - dec0) R3(90 deg + ra0)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .constants import DAYS_PER_JULIAN_CENTURY
from .frames import rot_x, rot_z

# (constant deg, rate deg per Julian century) of M11..M26.
_M = {
    11: (198.991226, 19139.4819985),
    12: (226.292679, 38280.8511281),
    13: (249.663391, 57420.7251593),
    14: (266.183510, 76560.6367950),
    15: (79.398797, 0.5042615),
    16: (122.433576, 19139.9407476),
    17: (43.058401, 38280.8753272),
    18: (57.663379, 57420.7517205),
    19: (79.476401, 76560.6495004),
    20: (166.325722, 0.5042615),
    21: (129.071773, 19140.0328244),
    22: (36.352167, 38281.0473591),
    23: (56.668646, 57420.9295360),
    24: (67.364003, 76560.2552215),
    25: (104.792680, 95700.4387578),
    26: (95.391654, 0.5042615),
}
_RA_SIN = {11: 0.000068, 12: 0.000238, 13: 0.000052, 14: 0.000009, 15: 0.419057}
_DEC_COS = {16: 0.000051, 17: 0.000141, 18: 0.000031, 19: 0.000005, 20: 1.591274}
_W_SIN = {21: 0.000145, 22: 0.000157, 23: 0.000040, 24: 0.000001, 25: 0.000001, 26: 0.584542}


@dataclass(frozen=True)
class PoleAndMeridian:
    """Mars' north-pole right ascension and declination (ICRF) and prime-meridian angle, degrees."""

    ra_deg: float
    dec_deg: float
    w_deg: float


def mars_pole_and_meridian(days_tdb_since_j2000: float) -> PoleAndMeridian:
    """IAU 2015 (alpha0, delta0, W) of Mars, periodic terms included, at ``d`` days TDB from J2000."""
    d = float(days_tdb_since_j2000)
    t = d / DAYS_PER_JULIAN_CENTURY
    m = {k: np.radians(c + r * t) for k, (c, r) in _M.items()}
    ra = 317.269202 - 0.10927547 * t + sum(a * np.sin(m[k]) for k, a in _RA_SIN.items())
    dec = 54.432516 - 0.05827105 * t + sum(a * np.cos(m[k]) for k, a in _DEC_COS.items())
    w = 176.049863 + 350.891982443297 * d + sum(a * np.sin(m[k]) for k, a in _W_SIN.items())
    return PoleAndMeridian(float(ra), float(dec), float(w % 360.0))


def dcm_body_from_inertial(days_tdb_since_j2000: float) -> np.ndarray:
    """``dcm_BN``: ICRF components to Mars body-fixed components at the given TDB epoch."""
    pm = mars_pole_and_meridian(days_tdb_since_j2000)
    return rot_z(np.radians(pm.w_deg)) @ rot_x(np.radians(90.0 - pm.dec_deg)) @ rot_z(np.radians(90.0 + pm.ra_deg))
