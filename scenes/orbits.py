"""Two-body orbits about Mars: classical elements, Cartesian states and Kepler propagation.

Frame N (ICRF axes, Mars-centred); km, km/s, degrees. Elements are (a, e, i, RAAN, argument of periapsis,
true anomaly) about Mars' equator-independent inertial axes, as Basilisk's ``orbitalMotion`` uses them.
Equations: Vallado, *Fundamentals of Astrodynamics and Applications*, 4th ed., algorithms 9-10 (COE <-> RV)
and Kepler's equation solved by Newton iteration (algorithm 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .constants import MARS_GM_KM3_PER_S2
from .errors import UserInputError
from .frames import rot_x, rot_z


class OrbitError(UserInputError):
    """Orbital elements that describe no usable orbit."""


@dataclass(frozen=True)
class OrbitalElements:
    """Classical elements; ``a_km < 0`` with ``e > 1`` for hyperbolas."""

    a_km: float
    e: float
    i_deg: float
    raan_deg: float
    argp_deg: float
    true_anomaly_deg: float

    def check(self) -> None:
        """Raise :class:`OrbitError` naming the element when the set is impossible."""
        if self.e < 0:
            raise OrbitError(f"eccentricity e = {self.e} must be >= 0")
        if abs(self.e - 1.0) < 1e-12:
            raise OrbitError("parabolic orbits (e = 1) are not supported")
        if self.e < 1 and self.a_km <= 0:
            raise OrbitError(f"semi-major axis a_km = {self.a_km} must be positive for e < 1")
        if self.e > 1 and self.a_km >= 0:
            raise OrbitError(f"a hyperbola (e = {self.e}) needs a_km < 0, got {self.a_km}")


def state_from_elements(
    el: OrbitalElements, mu_km3_per_s2: float = MARS_GM_KM3_PER_S2
) -> tuple[np.ndarray, np.ndarray]:
    """Position (km) and velocity (km/s) in frame N from classical elements (Vallado alg. 10)."""
    el.check()
    p = el.a_km * (1.0 - el.e**2)
    nu = np.radians(el.true_anomaly_deg)
    r_pqw = p / (1.0 + el.e * np.cos(nu)) * np.array([np.cos(nu), np.sin(nu), 0.0])
    v_pqw = np.sqrt(mu_km3_per_s2 / p) * np.array([-np.sin(nu), el.e + np.cos(nu), 0.0])
    # PQW -> N: R3(-RAAN) R1(-i) R3(-argp) as frame rotations transposed.
    dcm_pqw_n = rot_z(np.radians(el.argp_deg)) @ rot_x(np.radians(el.i_deg)) @ rot_z(np.radians(el.raan_deg))
    return dcm_pqw_n.T @ r_pqw, dcm_pqw_n.T @ v_pqw


def elements_from_state(
    r_km: np.ndarray, v_km_per_s: np.ndarray, mu_km3_per_s2: float = MARS_GM_KM3_PER_S2
) -> OrbitalElements:
    """Classical elements from a Cartesian state (Vallado alg. 9); angles in [0, 360)."""
    r = np.asarray(r_km, dtype=float)
    v = np.asarray(v_km_per_s, dtype=float)
    h = np.cross(r, v)
    n = np.cross([0.0, 0.0, 1.0], h)
    rn, vn, hn, nn = np.linalg.norm(r), np.linalg.norm(v), np.linalg.norm(h), np.linalg.norm(n)
    e_vec = ((vn**2 - mu_km3_per_s2 / rn) * r - (r @ v) * v) / mu_km3_per_s2
    e = np.linalg.norm(e_vec)
    energy = vn**2 / 2 - mu_km3_per_s2 / rn
    a = -mu_km3_per_s2 / (2 * energy)
    i = np.degrees(np.arccos(np.clip(h[2] / hn, -1, 1)))
    if nn < 1e-12 * hn:  # equatorial: RAAN undefined, measure from x
        raan = 0.0
        n_hat = np.array([1.0, 0.0, 0.0])
    else:
        n_hat = n / nn
        raan = np.degrees(np.arctan2(n_hat[1], n_hat[0])) % 360.0
    q_hat = np.cross(h / hn, n_hat)
    if e < 1e-12:  # circular: argp undefined, true anomaly from the node
        argp = 0.0
        nu = np.degrees(np.arctan2(r @ q_hat, r @ n_hat)) % 360.0
    else:
        argp = np.degrees(np.arctan2(e_vec @ q_hat, e_vec @ n_hat)) % 360.0
        e_hat = e_vec / e
        nu = np.degrees(np.arctan2(np.cross(e_hat, r) @ (h / hn), e_hat @ r)) % 360.0
    return OrbitalElements(float(a), float(e), float(i), float(raan), float(argp), float(nu))


def _anomaly_from_mean(mean_anomaly: float, e: float) -> float:
    """True anomaly (rad) from mean anomaly (rad) by Newton iteration on Kepler's equation."""
    if e < 1:
        big_e = mean_anomaly if e < 0.8 else np.pi
        for _ in range(50):
            d = (big_e - e * np.sin(big_e) - mean_anomaly) / (1 - e * np.cos(big_e))
            big_e -= d
            if abs(d) < 1e-14:
                break
        return 2 * np.arctan2(np.sqrt(1 + e) * np.sin(big_e / 2), np.sqrt(1 - e) * np.cos(big_e / 2))
    big_h = np.arcsinh(mean_anomaly / e)
    for _ in range(100):
        d = (e * np.sinh(big_h) - big_h - mean_anomaly) / (e * np.cosh(big_h) - 1)
        big_h -= d
        if abs(d) < 1e-14:
            break
    return 2 * np.arctan2(np.sqrt(e + 1) * np.sinh(big_h / 2), np.sqrt(e - 1) * np.cosh(big_h / 2))


def _mean_from_true(nu: float, e: float) -> float:
    if e < 1:
        big_e = 2 * np.arctan2(np.sqrt(1 - e) * np.sin(nu / 2), np.sqrt(1 + e) * np.cos(nu / 2))
        return big_e - e * np.sin(big_e)
    big_h = 2 * np.arctanh(np.sqrt((e - 1) / (e + 1)) * np.tan(nu / 2))
    return e * np.sinh(big_h) - big_h


def propagate_kepler(
    el: OrbitalElements, dt_s: np.ndarray, mu_km3_per_s2: float = MARS_GM_KM3_PER_S2
) -> tuple[np.ndarray, np.ndarray]:
    """Two-body positions (km) and velocities (km/s), shape ``(len(dt_s), 3)``, ``dt_s`` after ``el``'s epoch."""
    el.check()
    n_rad_per_s = np.sqrt(mu_km3_per_s2 / abs(el.a_km) ** 3)
    m0 = _mean_from_true(np.radians(el.true_anomaly_deg), el.e)
    rs, vs = [], []
    for dt in np.atleast_1d(np.asarray(dt_s, dtype=float)):
        nu = _anomaly_from_mean(m0 + n_rad_per_s * dt, el.e)
        r, v = state_from_elements(
            OrbitalElements(el.a_km, el.e, el.i_deg, el.raan_deg, el.argp_deg, float(np.degrees(nu))), mu_km3_per_s2
        )
        rs.append(r)
        vs.append(v)
    return np.array(rs), np.array(vs)
