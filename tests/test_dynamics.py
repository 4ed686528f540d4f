"""The truth integrator against independent checks: the Kepler limit, energy, the J2 nodal regression rate and the
potential's gradient."""

from __future__ import annotations

import numpy as np
import pytest

from marsopnav.scenes.constants import MARS_EQUATORIAL_RADIUS_KM, MARS_GM_KM3_PER_S2, MARS_J2
from marsopnav.scenes.dynamics import (
    MARS_J3,
    DynamicsError,
    ForceModel,
    body_positions_from_mars_km,
    force_model,
    integrate,
    zonal_acceleration,
)
from marsopnav.scenes.ephemeris import parse_utc, sun_position_from_mars_km
from marsopnav.scenes.orbits import OrbitalElements, elements_from_state, propagate_kepler, state_from_elements

EPOCH = parse_utc("2019-12-12T18:00:00")
MU = MARS_GM_KM3_PER_S2
R = MARS_EQUATORIAL_RADIUS_KM


def test_kepler_limit_matches_the_analytic_orbit_and_keeps_energy():
    """Perturbations off, one full period of the paper's orbit: DOP853 at rtol 1e-12 drifts by ~1e-12 per step on a
    state of ~1e4 km, so 1e-5 km over the period (a few hundred steps) is a loose but telling bound (the Kepler
    solver itself converges to 1e-14 rad)."""
    el = OrbitalElements(18000.0, 0.6, 10.0, 25.0, 190.0, 80.0)
    r0, v0 = state_from_elements(el)
    period_s = 2 * np.pi * np.sqrt(el.a_km**3 / MU)
    t = np.linspace(0.0, period_s, 41)
    r, v = integrate(r0, v0, EPOCH, t, force_model("kepler"))
    rk, vk = propagate_kepler(el, t)
    assert np.max(np.linalg.norm(r - rk, axis=1)) < 1e-5
    assert np.max(np.linalg.norm(v - vk, axis=1)) < 1e-8
    energy = 0.5 * np.sum(v * v, axis=1) - MU / np.linalg.norm(r, axis=1)
    assert np.max(np.abs(energy / energy[0] - 1)) < 1e-10


def test_j2_nodal_regression_rate():
    """dOmega/dt = -1.5 n J2 (R / p)^2 cos i (first order; REFERENCE section 8). The osculating node oscillates by
    ~J2 (R/a)^2 and the mean elements differ from the osculating ones at O(J2), so the fitted rate over 12 orbits
    agrees to ~0.5 %: 2 % is the tolerance."""
    el = OrbitalElements(4500.0, 0.01, 50.0, 30.0, 0.0, 0.0)
    r0, v0 = state_from_elements(el)
    n = np.sqrt(MU / el.a_km**3)
    t = np.linspace(0.0, 12 * 2 * np.pi / n, 600)
    model = ForceModel(j2=MARS_J2, third_bodies=())
    r, v = integrate(r0, v0, EPOCH, t, model, pole_unit=np.array([0.0, 0.0, 1.0]))
    raan = np.unwrap(np.radians([elements_from_state(a, b).raan_deg for a, b in zip(r, v)]))
    rate = np.polyfit(t, raan, 1)[0]
    p = el.a_km * (1 - el.e**2)
    expected = -1.5 * n * MARS_J2 * (R / p) ** 2 * np.cos(np.radians(el.i_deg))
    assert rate == pytest.approx(expected, rel=0.02)


def test_zonal_acceleration_is_the_gradient_of_the_potential():
    """a = grad V with V_n = -mu J_n R^n P_n(s) / r^(n+1); central differences with h = 1e-3 km err by ~h^2 V''' ~
    1e-18 km/s^2, far below the 1e-6 relative tolerance (a sign or factor error shows at order 1)."""
    pole = np.array([0.3, -0.2, 0.9])
    pole /= np.linalg.norm(pole)

    def potential(x):
        rn = np.linalg.norm(x)
        s = x @ pole / rn
        v2 = MARS_J2 * R**2 * 0.5 * (3 * s * s - 1) / rn**3
        v3 = MARS_J3 * R**3 * 0.5 * (5 * s**3 - 3 * s) / rn**4
        return -MU * (v2 + v3)

    x = np.array([4100.0, -2200.0, 3000.0])
    h = 1e-3
    grad = np.array([(potential(x + h * e) - potential(x - h * e)) / (2 * h) for e in np.eye(3)])
    a = zonal_acceleration(x, pole, MU, R, {2: MARS_J2, 3: MARS_J3})
    assert np.allclose(a, grad, rtol=1e-6, atol=0)


def test_full_model_uses_the_scene_ephemeris_and_moves_the_orbit():
    """The Sun from the dynamics' DE421 chain equals the scene's own Sun (same kernel: to 1e-6 km), and the full model
    moves the paper's orbit by kilometres over 10 h (J2 dominates: ~1e-6 km/s^2 at 1e4 km), while a run is exactly
    reproducible."""
    sun = body_positions_from_mars_km(EPOCH, 0.0, ("sun",))[0]
    assert np.allclose(sun, sun_position_from_mars_km(EPOCH), atol=1e-6)
    el = OrbitalElements(18000.0, 0.6, 10.0, 25.0, 190.0, 80.0)
    r0, v0 = state_from_elements(el)
    t = np.arange(0, 601, 100) * 60.0
    r_full, _ = integrate(r0, v0, EPOCH, t, force_model("full"))
    r_again, _ = integrate(r0, v0, EPOCH, t, force_model("full"))
    r_kep, _ = propagate_kepler(el, t)
    moved = np.linalg.norm(r_full[-1] - r_kep[-1])
    assert 1.0 < moved < 100.0
    assert np.array_equal(r_full, r_again)


def test_bad_dynamics_inputs():
    with pytest.raises(DynamicsError, match="unknown dynamics"):
        force_model("n-body")
    with pytest.raises(DynamicsError, match="third bodies"):
        ForceModel(third_bodies=("venus",)).check()
    with pytest.raises(DynamicsError, match="non-decreasing"):
        integrate(np.array([1e4, 0, 0]), np.array([0, 2.0, 0]), EPOCH, [10.0, 0.0], force_model("kepler"))
