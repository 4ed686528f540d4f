"""The haze's Monte-Carlo reference (scenes/haze_monte_carlo.py) against closed forms and energy conservation, and
the single-scatter estimator against it: energy conservation of the estimator's sky light (a non-absorbing haze
over a white ground reflects all the light) and the disk-integrated flux at two optical depths.

bench/haze.py makes the full comparison (the renders' flux and limb profile against the Monte-Carlo reference and
Mitsuba's volumetric path tracer); these are its small, fast cases.
"""

import dataclasses
import math

import numpy as np
import pytest

from marsopnav.scenes import haze_monte_carlo as mc
from marsopnav.scenes import haze_single_scatter as hs
from marsopnav.scenes.atmosphere import DustHaze
from marsopnav.scenes.photometry import Hapke, Lambert

R_KM = 3389.5
#: A sphere large enough to be a plane-parallel slab over the few hundred kilometres light spreads through the haze.
FLAT_R_KM = 1.0e6
SLAB = {"layers": 1, "top_km": 30.0}


def test_free_flight_through_a_homogeneous_shell_is_exact():
    # A vertical ray from above into one homogeneous 30 km layer: tau* is reached tau* / sigma past the top; a target
    # beyond the column ends on the ground.
    shell = hs.shell_of(DustHaze(optical_depth=0.6, **SLAB), R_KM)
    sigma = 0.6 / 30.0
    o = np.array([[0.0, 0.0, R_KM + 100.0]] * 2)
    d = np.array([[0.0, 0.0, -1.0]] * 2)
    t, t_ground = mc.free_flight(shell, o, d, np.array([0.3, 0.7]))
    assert t[0] == pytest.approx(70.0 + 0.3 / sigma, rel=1e-12)
    assert np.isinf(t[1]) and t_ground[1] == pytest.approx(100.0, rel=1e-12)


def test_the_estimators_slant_column_matches_the_monte_carlos_layer_crossings():
    # The estimator's optical_depth_to_space (differences of chords through the layers' spheres) against the Monte
    # Carlo's own column (its free-flight pieces between the layer crossings, each with its midpoint's layer), which
    # the reference's Sun transmittance uses: random heights (inside the eight-layer default shell and above it) and
    # cosines, and paths within 1e-7 of the ground's tangent on either side. 1e-9: both are closed forms in double
    # precision (near the tangent the chords are square roots of small differences).
    shell = hs.shell_of(DustHaze(optical_depth=0.9), R_KM)
    rng = np.random.default_rng(7)
    h = rng.uniform(0.01, shell.top_km + 20.0, 4000)
    mu = rng.uniform(-1.0, 1.0, 4000)
    h_t = rng.uniform(0.01, shell.top_km, 400)
    grazing = -np.sqrt(1.0 - (R_KM / (R_KM + h_t)) ** 2)
    h = np.concatenate([h, h_t, h_t])
    mu = np.concatenate([mu, grazing + 1e-7, grazing - 1e-7])
    o = np.stack([np.zeros_like(h), np.zeros_like(h), R_KM + h], axis=1)
    d = np.stack([np.sqrt(1.0 - mu**2), np.zeros_like(mu), mu], axis=1)
    mine = mc.optical_depth_along(shell, o, d)
    theirs = hs.optical_depth_to_space(shell, h, mu)
    np.testing.assert_array_equal(np.isinf(mine), np.isinf(theirs))
    assert np.isinf(mine[-400:]).all() and np.isfinite(mine[-800:-400]).all()
    ok = np.isfinite(mine)
    np.testing.assert_allclose(mine[ok], theirs[ok], rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="forward_fraction"):
        mc.trace(hs.shell_of(DustHaze(), R_KM, 0.4), Lambert(), np.zeros(1), o[:1], d[:1], d[0], rng)


def _down_from_top(shell, n, rng):
    """Cosine-weighted directions looking down from just above the shell's top at the pole (upward flux = pi mean L)."""
    o = np.tile([0.0, 0.0, shell.radius_km + shell.top_km + 1e-6], (n, 1))
    d = -mc._around(np.tile([0.0, 0.0, 1.0], (n, 1)), np.sqrt(rng.random(n)), 2 * np.pi * rng.random(n))
    return o, d


def test_monte_carlo_single_scattering_is_the_exact_integral():
    # The first order of the Monte-Carlo paths over a black ground is the single-scattering integral, here by the
    # estimator's NumPy quadrature with the exact columns and no delta scaling. Sun at 60 deg, looking straight down
    # at the pole: 3 standard errors of the 40,000 paths (about 1 %) plus the quadrature's 0.2 %.
    haze = DustHaze(optical_depth=0.3, **SLAB)
    shell = hs.shell_of(haze, R_KM)
    rng = np.random.default_rng(3)
    n = 40000
    o = np.tile([0.0, 0.0, R_KM + 100.0], (n, 1))
    d = np.tile([0.0, 0.0, -1.0], (n, 1))
    sun = np.array([math.sin(math.radians(60.0)), 0.0, math.cos(math.radians(60.0))])
    tally = mc.trace(shell, Lambert(), np.zeros(n), o, d, sun, rng, max_events=1)
    exact = hs.HazeTables(shell, None, None, None, None, 0.0)
    want = float(hs.haze_radiance(exact, o[:1], d[:1], sun, n_nodes=2000, exact=True, multiple=False)[0])
    se = tally.radiance.std() / math.sqrt(n)
    assert tally.by_order[1, 0] == pytest.approx(want, abs=3 * se + 0.002 * want)


def test_monte_carlo_conserves_energy_over_a_white_ground():
    # A non-absorbing slab over a white Lambert ground reflects all the light: upward flux = mu0 (Sun overhead).
    # 1 %: three standard errors of 120,000 paths (measured 0.29 %; 0.58 % at 30,000) and the sphere's curvature
    # (0.1 % at this radius). Measured 99.93 % (0.44 CPU s).
    haze = DustHaze(optical_depth=0.9, single_scattering_albedo=1.0, **SLAB)
    shell = hs.shell_of(haze, FLAT_R_KM)
    rng = np.random.default_rng(4)
    o, d = _down_from_top(shell, 120000, rng)
    tally = mc.trace(shell, Lambert(), np.ones(len(o)), o, d, np.array([0.0, 0.0, 1.0]), rng, max_events=200)
    assert math.pi * tally.total() == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("mu0", [1.0, 0.5])
def test_the_estimator_reflects_all_the_light_of_a_conservative_haze_over_a_white_ground(mu0):
    # The energy check that the sky irradiance lacked: over a white Lambert ground a non-absorbing haze (omega 1)
    # sends up all the light that comes in, mu0 per unit irradiance. The estimator's upward flux at the top, the
    # surface term [mu0 T(mu0) + E_sky(mu0)] T(mu) / pi plus the haze's own light, integrated over the downward
    # view directions (Gauss-Legendre in mu, 24 azimuths). 2 %: the estimator measured 99.0 % / 100.2 % at mu0 1 / 0.5
    # (98.6 / 98.9 % before the higher orders were carried along each direction), the Monte-Carlo reference 99.9 %
    # (0.3 % noise, the test above): its isotropic higher-order source and the isotropic sky on the ground.
    haze = DustHaze(optical_depth=0.9, single_scattering_albedo=1.0, **SLAB)
    tables = hs.haze_tables(haze, FLAT_R_KM, 1.0)
    x, w = np.polynomial.legendre.leggauss(16)
    mu, w_mu = 0.5 * (x + 1.0), 0.5 * w
    phi = (np.arange(24) + 0.5) * 2 * np.pi / 24
    m, p = np.meshgrid(mu, phi, indexing="ij")
    weights = (w_mu[:, None] * np.full(24, 2 * np.pi / 24)).ravel()
    s = np.sqrt(1.0 - m**2)
    d = -np.stack([s * np.cos(p), s * np.sin(p), m], axis=-1).reshape(-1, 3)
    o = np.tile([0.0, 0.0, FLAT_R_KM + 30.0 + 1e-6], (len(d), 1))
    sun = np.array([math.sqrt(1.0 - mu0**2), 0.0, mu0])
    surface = (mu0 * tables.transmittance(0.0, mu0) + tables.sky(mu0)) / math.pi * tables.transmittance(0.0, m.ravel())
    radiance = surface + hs.haze_radiance(tables, o, d, sun, n_nodes=200)
    assert float(np.sum(radiance * m.ravel() * weights)) == pytest.approx(mu0, rel=0.02)


def _disk_reflectance_mc(shell, law, albedo, alpha_deg, n, seed):
    """``p Phi(alpha)`` of the sphere seen from infinity (rays parallel to -x over the shell's disk), Monte Carlo."""
    rng = np.random.default_rng(seed)
    outer = shell.radius_km + shell.top_km
    rho, psi = outer * np.sqrt(rng.random(n)), 2 * np.pi * rng.random(n)
    o = np.stack([np.full(n, 10 * shell.radius_km), rho * np.cos(psi), rho * np.sin(psi)], axis=1)
    d = np.tile([-1.0, 0.0, 0.0], (n, 1))
    a = math.radians(alpha_deg)
    tally = mc.trace(shell, law, np.full(n, albedo), o, d, np.array([math.cos(a), math.sin(a), 0.0]), rng)
    scale = math.pi * outer**2 / shell.radius_km**2
    return scale * tally.total(), scale * tally.radiance.std() / math.sqrt(n)


@pytest.mark.parametrize("tau", [0.3, 0.9])
def test_the_estimators_disk_flux_matches_the_monte_carlo_reference(tau):
    # Phase 60 deg (bench/haze.py's geometry, seen from infinity), the default Hapke law at its V albedo: the
    # estimator's NumPy disk integral (phase_curve.disk_integrated_reflectance with the haze, which the kernel
    # renders to 0.4 %) against the Monte-Carlo reference, over a black ground (the haze alone: Psi's direction-resolved
    # second order) and over the surface. Issue 14's flux tolerance, 2 %, plus two standard errors of the reference's
    # 640,000 paths per case (the noise is in the paths, not the disk positions: 60,000 paths gave 1.8 / 1.4 % black,
    # 0.7 / 1.0 % with the surface), so the bound is 2.4-3.1 %. The same case in bench/haze.py --diagnostics (400,000
    # paths, other seeds): black ground -0.6 / -1.5 % (tau 0.3 / 0.9; se 0.7 / 0.5 %), with the surface -0.8 / -0.6 %
    # (se 0.3 / 0.4 %); the reference costs 9.4 CPU s.
    from marsopnav.scenes.phase_curve import bond_albedo, disk_integrated_reflectance
    from marsopnav.scenes.reflectance import mars_albedo_v

    law = Hapke()
    w = mars_albedo_v(law)
    haze = DustHaze(optical_depth=tau, **SLAB)
    shell = hs.shell_of(haze, R_KM)
    dark, dark_se = _disk_reflectance_mc(shell, Lambert(), 0.0, 60.0, 640000, 1)
    est_dark = float(hs.haze_disk_reflectance(hs.haze_tables(haze, R_KM, 0.0), 60.0)[0])
    assert est_dark == pytest.approx(dark, rel=0.02 + 2 * dark_se / dark)
    full, full_se = _disk_reflectance_mc(shell, law, w, 60.0, 640000, 2)
    est = float(disk_integrated_reflectance(law, 60.0, w, 48, hs.haze_tables(haze, R_KM, bond_albedo(law, w))))
    assert est == pytest.approx(full, rel=0.02 + 2 * full_se / full)
    # The airless sphere, through the same tracer: the law's own disk integral (the Monte Carlo's geometry and BRDF).
    airless = dataclasses.replace(shell, extinction_per_km=0.0 * shell.extinction_per_km)
    bare, bare_se = _disk_reflectance_mc(airless, law, w, 60.0, 20000, 3)
    assert bare == pytest.approx(float(disk_integrated_reflectance(law, 60.0, w)), abs=3 * bare_se + 1e-4)
