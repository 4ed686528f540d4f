"""Numerically integrated spacecraft truth about Mars: point mass, zonal harmonics J2 (J3) and third bodies.

Frame N (ICRF axes, Mars-centred, see :mod:`marsopnav.scenes.frames`); km, km/s, s of TDB after an epoch.

Accelerations (Vallado, *Fundamentals of Astrodynamics and Applications*, 4th ed., sections 8.6-8.7; Montenbruck
and Gill, *Satellite Orbits*, section 3.2):

* point mass: ``a = -mu r / |r|^3``;
* zonal term ``n`` of the potential ``V_n = -mu J_n R^n P_n(s) / r^(n + 1)``, ``s = (r . k) / |r|`` with ``k`` Mars'
  north pole (frame N): ``a_n = mu J_n R^n / r^(n + 2) [((n + 1) P_n(s) + s P_n'(s)) r_hat - P_n'(s) k]``; for
  ``n = 2`` this is the textbook ``-(3/2) mu J2 R^2 / r^4 [(1 - 5 s^2) r_hat + 2 s k]``;
* third body ``b`` at ``d`` from Mars (direct minus indirect term): ``a = mu_b ((d - r) / |d - r|^3 - d / |d|^3)``.

Third-body positions relative to Mars come from the ephemeris the scene uses (JPL DE421 through
:mod:`marsopnav.scenes.ephemeris`: Sun = NAIF 10, Earth = 3 + 399, Jupiter barycentre = 5, minus Mars = 4 + 499).
Mars' pole is the IAU 2015 pole (:mod:`marsopnav.scenes.orientation`) at the start epoch, held fixed: it moves by
about 1e-5 deg a day, far below what a day's arc can feel.

Gravitational parameters: Mars from NAIF gm_de440 (the paper's Table 3 rounds it to 4.28284e4); Earth 0.3986e6 and
Jupiter 1.26686e8 km^3/s^2 from the paper's Table 3; the Sun 1.32712440018e11 km^3/s^2 (DE440; the paper's Table 3
prints "0.327124e11", a dropped leading digit: Basilisk, which ran the paper, uses 1.32712440018e11).
Integration: scipy's DOP853 (Hairer, Norsett and Wanner's 8th-order Dormand-Prince pair), ``rtol = 1e-12``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .constants import MARS_EQUATORIAL_RADIUS_KM, MARS_GM_KM3_PER_S2, MARS_J2, SECONDS_PER_DAY
from .ephemeris import EphemerisError, Epoch, _de421
from .orientation import dcm_body_from_inertial

#: Mars J3 (unnormalised, reference radius 3396.19 km): about 3.15e-5 (GMM-3 / MRO120 family, REFERENCE section 8).
MARS_J3: float = 3.15e-5
#: Third-body gravitational parameters, km^3/s^2 (see the module docstring for their sources).
THIRD_BODY_GM_KM3_PER_S2: dict[str, float] = {"sun": 1.32712440018e11, "earth": 0.3986e6, "jupiter": 1.26686e8}
#: DE421 segment chains (centre, target) from the solar-system barycentre to each body.
_DE421_CHAINS: dict[str, tuple[tuple[int, int], ...]] = {
    "sun": ((0, 10),),
    "earth": ((0, 3), (3, 399)),
    "jupiter": ((0, 5),),
    "mars": ((0, 4), (4, 499)),
}
DYNAMICS = ("kepler", "full")


class DynamicsError(ValueError):
    """A force model or integration request the integrator cannot serve."""


@dataclass(frozen=True)
class ForceModel:
    """What the truth integrator includes. ``j2``/``j3`` are unnormalised zonal coefficients (0 switches them off)."""

    mu_km3_per_s2: float = MARS_GM_KM3_PER_S2
    j2: float = MARS_J2
    j3: float = 0.0
    reference_radius_km: float = MARS_EQUATORIAL_RADIUS_KM
    third_bodies: tuple[str, ...] = ("sun", "earth", "jupiter")
    rtol: float = 1e-12
    atol: float = 1e-12

    def check(self) -> None:
        """Raise :class:`DynamicsError` naming the field that is impossible."""
        if not self.mu_km3_per_s2 > 0:
            raise DynamicsError(f"mu_km3_per_s2 = {self.mu_km3_per_s2} must be positive")
        if not self.reference_radius_km > 0:
            raise DynamicsError(f"reference_radius_km = {self.reference_radius_km} must be positive")
        unknown = sorted(set(self.third_bodies) - set(THIRD_BODY_GM_KM3_PER_S2))
        if unknown:
            raise DynamicsError(f"unknown third bodies {unknown}; expected some of {sorted(THIRD_BODY_GM_KM3_PER_S2)}")
        if not (0 < self.rtol < 1e-3 and self.atol > 0):
            raise DynamicsError(f"tolerances rtol = {self.rtol}, atol = {self.atol} must be in (0, 1e-3) and > 0")


def force_model(name: str) -> ForceModel:
    """The truth model of ``job.dynamics``: ``kepler`` (point mass only) or ``full`` (J2 and Sun, Earth, Jupiter)."""
    if name == "kepler":
        return ForceModel(j2=0.0, third_bodies=())
    if name == "full":
        return ForceModel()
    raise DynamicsError(f"unknown dynamics {name!r}; expected one of {', '.join(DYNAMICS)}")


def _legendre(n: int, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Legendre polynomial ``P_n(s)`` and its derivative for n = 2, 3."""
    if n == 2:
        return 0.5 * (3.0 * s * s - 1.0), 3.0 * s
    if n == 3:
        return 0.5 * (5.0 * s**3 - 3.0 * s), 0.5 * (15.0 * s * s - 3.0)
    raise DynamicsError(f"zonal degree {n} is not implemented (2 and 3 are)")


def point_mass_acceleration(r_km: np.ndarray, mu_km3_per_s2: float) -> np.ndarray:
    """``-mu r / |r|^3``, km/s^2; ``r_km`` of shape ``(..., 3)``."""
    r = np.asarray(r_km, dtype=float)
    rn = np.linalg.norm(r, axis=-1, keepdims=True)
    return -mu_km3_per_s2 * r / rn**3


def zonal_acceleration(
    r_km: np.ndarray, pole_unit: np.ndarray, mu_km3_per_s2: float, radius_km: float, coefficients: dict[int, float]
) -> np.ndarray:
    """Acceleration of the zonal terms ``{n: J_n}`` (module docstring), km/s^2, ``r_km`` of shape ``(..., 3)``."""
    r = np.asarray(r_km, dtype=float)
    k = np.asarray(pole_unit, dtype=float)
    rn = np.linalg.norm(r, axis=-1, keepdims=True)
    r_hat = r / rn
    s = r_hat @ k
    out = np.zeros_like(r)
    for n, jn in coefficients.items():
        if jn == 0.0:
            continue
        p, dp = _legendre(n, s)
        scale = mu_km3_per_s2 * jn * radius_km**n / rn[..., 0] ** (n + 2)
        out += scale[..., None] * (((n + 1) * p + s * dp)[..., None] * r_hat - dp[..., None] * k)
    return out


def third_body_acceleration(r_km: np.ndarray, body_km: np.ndarray, mu_body_km3_per_s2: float) -> np.ndarray:
    """Perturbing acceleration of a body at ``body_km`` from Mars on a spacecraft at ``r_km`` (both frame N), km/s^2."""
    d = np.asarray(body_km, dtype=float)
    rel = d - np.asarray(r_km, dtype=float)
    return mu_body_km3_per_s2 * (rel / np.linalg.norm(rel, axis=-1, keepdims=True) ** 3 - d / np.linalg.norm(d) ** 3)


def body_positions_from_mars_km(epoch: Epoch, t_s: float, bodies: tuple[str, ...]) -> np.ndarray:
    """DE421 geometric positions of ``bodies`` relative to Mars' centre, ``t_s`` seconds of TDB after ``epoch``,
    ``(len(bodies), 3)`` km, ICRF axes."""
    spk = _de421()
    jd1, jd2 = epoch.tdb_jd1, epoch.tdb_jd2 + t_s / SECONDS_PER_DAY
    if not 2414864.5 <= jd1 + jd2 <= 2471184.5:
        raise EphemerisError(f"epoch {epoch.utc_iso} + {t_s} s lies outside DE421's span (1900-2050)")

    def position(name: str) -> np.ndarray:
        return sum(spk[c, t].compute(jd1, jd2) for c, t in _DE421_CHAINS[name])

    mars = position("mars")
    return np.array([position(b) - mars for b in bodies], dtype=float).reshape(len(bodies), 3)


def mars_pole_inertial(epoch: Epoch) -> np.ndarray:
    """Unit vector of Mars' IAU 2015 north pole in frame N at ``epoch``."""
    return dcm_body_from_inertial(epoch.days_tdb_since_j2000)[2].copy()


def acceleration(t_s: float, r_km: np.ndarray, model: ForceModel, epoch: Epoch, pole_unit: np.ndarray) -> np.ndarray:
    """Total acceleration (km/s^2, frame N) on a spacecraft at ``r_km`` ``t_s`` seconds after ``epoch``."""
    a = point_mass_acceleration(r_km, model.mu_km3_per_s2)
    a = a + zonal_acceleration(
        r_km, pole_unit, model.mu_km3_per_s2, model.reference_radius_km, {2: model.j2, 3: model.j3}
    )
    if model.third_bodies:
        bodies = body_positions_from_mars_km(epoch, t_s, model.third_bodies)
        for name, d in zip(model.third_bodies, bodies):
            a = a + third_body_acceleration(r_km, d, THIRD_BODY_GM_KM3_PER_S2[name])
    return a


def integrate(
    r0_km: np.ndarray,
    v0_km_per_s: np.ndarray,
    epoch: Epoch,
    times_s,
    model: ForceModel,
    pole_unit: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (km) and velocities (km/s), each ``(len(times_s), 3)`` frame N, at ``times_s`` (s after ``epoch``,
    non-decreasing, from 0) of the trajectory that starts at ``(r0_km, v0_km_per_s)`` at ``epoch``.

    ``pole_unit`` (frame N) defaults to Mars' IAU pole at ``epoch``. Dense output of DOP853 gives the states
    between steps (its interpolant is of the method's order), so the result does not depend on the sampling.
    """
    from scipy.integrate import solve_ivp

    model.check()
    t = np.asarray(times_s, dtype=float).ravel()
    if t.size == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    if np.any(np.diff(t) < 0) or t[0] < 0:
        raise DynamicsError("times_s must be non-decreasing and start at or after 0")
    k = mars_pole_inertial(epoch) if pole_unit is None else np.asarray(pole_unit, dtype=float)
    y0 = np.concatenate([np.asarray(r0_km, dtype=float), np.asarray(v0_km_per_s, dtype=float)])
    if t[-1] == 0.0:
        return np.tile(y0[:3], (t.size, 1)), np.tile(y0[3:], (t.size, 1))

    def rhs(time_s, y):
        return np.concatenate([y[3:], acceleration(time_s, y[:3], model, epoch, k)])

    sol = solve_ivp(rhs, (0.0, float(t[-1])), y0, method="DOP853", rtol=model.rtol, atol=model.atol, dense_output=True)
    if not sol.success:
        raise DynamicsError(f"the truth integration failed: {sol.message}")
    y = sol.sol(t).T
    y[t == 0.0] = y0
    return y[:, :3], y[:, 3:]


@functools.lru_cache(maxsize=8)
def episode_trajectory(
    r0_km: tuple[float, float, float],
    v0_km_per_s: tuple[float, float, float],
    epoch_utc: str,
    n_images: int,
    cadence_s: float,
    dynamics: str,
) -> tuple[np.ndarray, np.ndarray]:
    """States at ``index * cadence_s`` for ``index < n_images`` of an episode, ``(n_images, 3)`` each (cached).

    One integration per episode, always over the whole episode: any sample of it, planned in any process or
    order, reads the same numbers.
    """
    from .ephemeris import parse_utc

    r, v = integrate(
        np.array(r0_km),
        np.array(v0_km_per_s),
        parse_utc(epoch_utc),
        np.arange(n_images) * float(cadence_s),
        force_model(dynamics),
    )
    r.setflags(write=False)
    v.setflags(write=False)
    return r, v
