"""The single-scatter haze estimator (issue 14 part 3): slant columns against closed forms, the tables against the
exact integrals, the kernel against the NumPy reference of the same integral, and the config's model key.

The check against Mitsuba's volumetric path tracer at two optical depths is `bench/haze.py` (too slow for a unit
test: the path tracer needs thousands of samples per pixel); its numbers are in the README.
"""

import math

import numpy as np
import pytest
from helpers import setup_from

from marsopnav.renderer.config_schema import ConfigError
from marsopnav.scenes import haze_single_scatter as hs
from marsopnav.scenes.atmosphere import DustHaze
from marsopnav.scenes.spectra import solar_irradiance_1au, spectral_response

R_KM = 3389.5


def test_vertical_column_is_the_optical_depth_and_slant_columns_follow_the_sphere():
    shell = hs.shell_of(DustHaze(optical_depth=0.7), R_KM)
    assert hs.optical_depth_to_space(shell, 0.0, 1.0) == pytest.approx(0.7, rel=1e-12)
    # Plane-parallel tau / mu is the flat limit: the sphere's slant column is shorter by about (1 - mu^2) H / (R mu^2)
    # (first order in H / R), 0.8 % at mu = 0.5 for the shell's effective height near 10 km.
    slant = float(hs.optical_depth_to_space(shell, 0.0, 0.5))
    assert 0.99 * 1.4 < slant < 1.4
    # Down through the planet: blocked; from the top straight down: the whole column again.
    assert np.isinf(hs.optical_depth_to_space(shell, 0.0, -0.01))
    assert hs.optical_depth_to_space(shell, 1000.0, -1.0) == np.inf
    assert hs.optical_depth_to_space(shell, shell.top_km, 1.0) == pytest.approx(0.0, abs=1e-12)


def test_homogeneous_shell_chords_are_exact():
    # One layer: the horizontal column at the ground is sigma times the chord to the top, sqrt((R + H)^2 - R^2).
    haze = DustHaze(optical_depth=0.4, layers=1, top_km=50.0)
    shell = hs.shell_of(haze, R_KM)
    chord = math.sqrt((R_KM + 50.0) ** 2 - R_KM**2)
    assert hs.optical_depth_to_space(shell, 0.0, 0.0) == pytest.approx(0.4 / 50.0 * chord, rel=1e-9)


def test_grazing_column_of_a_fine_exponential_shell_is_chapmans():
    # Many thin layers approach the exponential profile, whose horizontal column at the ground is
    # tau sqrt(pi x / 2) (1 + 1 / (8 x)), x = R / H (Chapman 1931 grazing incidence). 1 %: 64 layers of 1.25 km
    # (each holding its exact optical depth) shift the grazing column by about a tenth of a layer's thickness over
    # the scale height, 0.5 %.
    haze = DustHaze(optical_depth=0.5, scale_height_km=11.6, top_km=80.0, layers=64)
    shell = hs.shell_of(haze, R_KM)
    x = R_KM / 11.6
    chapman = math.sqrt(math.pi * x / 2.0) * (1.0 + 1.0 / (8.0 * x))
    assert hs.optical_depth_to_space(shell, 0.0, 0.0) / 0.5 == pytest.approx(chapman, rel=0.01)


@pytest.fixture(scope="module")
def tables():
    return hs.haze_tables(DustHaze(optical_depth=0.6), R_KM, 0.2)


def test_transmittance_table_interpolates_the_exact_column(tables):
    rng = np.random.default_rng(1)
    h = rng.uniform(0.0, 60.0, 4000)
    mu = rng.uniform(hs.MU_MIN, 1.0, 4000)
    exact = np.exp(-hs.optical_depth_to_space(tables.shell, h, mu))
    # The grid (0.25 km by 0.001 in mu) against the column's curvature: 2e-3 absolute for 99 % of the points. A
    # downward path whose tangent point grazes a layer boundary has a chord with a square-root kink there, and the
    # path that just misses the planet steps down to 0 between two grid points: there, within 0.02.
    err = np.abs(tables.transmittance(h, mu) - exact)
    assert np.mean(err < 2e-3) > 0.99
    assert err.max() < 0.02


def _limb_rays(n: int, heights_km, sun):
    """Rays from 20,000 km along -x whose tangent points lie at ``heights_km`` above the sphere on +y."""
    heights_km = np.asarray(heights_km, dtype=float)
    o = np.stack([np.full(n, 20000.0), R_KM + heights_km, np.zeros(n)], axis=1)
    d = np.tile([-1.0, 0.0, 0.0], (n, 1))
    return o, d, np.asarray(sun, dtype=float)


def test_thin_haze_single_scattering_is_phase_times_column():
    # Optically thin: the limb's radiance is omega P(theta) / (4 pi) times the tangent column (Sun overhead the
    # tangent point, theta = 90 deg), 1 %: the attenuation exp(-tau) of a 1e-4 column and the midpoint rule.
    haze = DustHaze(optical_depth=1e-4, single_scattering_albedo=0.9, asymmetry=0.6)
    tab = hs.haze_tables(haze, R_KM, 0.0)
    o, d, sun = _limb_rays(3, [2.0, 10.0, 30.0], [0.0, 1.0, 0.0])
    got = hs.haze_radiance(tab, o, d, sun, n_nodes=4000, exact=True, multiple=False)
    column = 2.0 * hs.optical_depth_to_space(hs.shell_of(haze, R_KM), np.array([2.0, 10.0, 30.0]), 0.0)
    want = 0.9 * hs.henyey_greenstein(0.0, 0.6) / (4 * math.pi) * column
    np.testing.assert_allclose(got, want, rtol=0.01)


def test_table_and_exact_columns_give_the_same_haze(tables):
    o, d, sun = _limb_rays(5, [0.5, 5.0, 12.0, 25.0, 45.0], [0.3, 0.9, 0.3])
    sun = sun / np.linalg.norm(sun)
    tab = hs.haze_radiance(tables, o, d, sun, n_nodes=2000)
    exact = hs.haze_radiance(tables, o, d, sun, n_nodes=2000, exact=True)
    np.testing.assert_allclose(tab, exact, rtol=0.01)


def test_no_rays_give_no_radiances(tables):
    """haze_radiance batches its rays: an empty set is an empty result, not a failed concatenation."""
    none = np.zeros((0, 3))
    assert hs.haze_radiance(tables, none, none, np.array([0.0, 0.0, 1.0])).shape == (0,)


def test_multiple_scattering_and_sky_light_are_physical(tables):
    # The diffuse sky irradiance at an overhead Sun lies between 0 and the light the haze removes from the beam,
    # 1 - exp(-tau), and grows with the Sun's height; higher orders are positive and vanish far into the night.
    removed = 1.0 - math.exp(-0.6)
    assert 0.0 < tables.sky(1.0) < removed
    assert np.all(np.diff(tables.sky(np.linspace(0.0, 1.0, 11))) > 0)
    # Psi itself may be negative where the forward lobe's correction takes back what the delta scaling keeps in the
    # beam (the bright horizon), but the light a ray gathers may not: rays tangent at 0-60 km and through the disk,
    # the Sun overhead, at the terminator and in the twilight.
    rng = np.random.default_rng(7)
    o, d, _ = _limb_rays(400, rng.uniform(-800.0, 60.0, 400), [0.0, 1.0, 0.0])
    for sun in ([0.0, 1.0, 0.0], [0.6, 0.0, 0.8], [0.0, -0.1, 0.995]):
        assert np.all(hs.haze_radiance(tables, o, d, np.asarray(sun) / np.linalg.norm(sun), n_nodes=200) >= 0.0)
    up = (1.0, 1.0)  # the diffuse source towards the zenith
    assert tables.multiple(0.0, hs.MU_MIN, *up) < 1e-3 * tables.multiple(0.0, 1.0, *up)


def test_the_forward_lobe_correction_leaves_a_uniform_field_alone():
    # The delta scaling's lobe P - (1 - f) P' holds the fraction f of the scattering; normalised over the quadrature
    # it sums to f for every view, so that the correction [sum w L - f L(-v)] / (1 - f) of a uniform field is 0.
    shell = hs.shell_of(DustHaze(optical_depth=0.6), R_KM, 0.65**2)
    quad, wdir = hs._directions(12, 16, full_circle=True)
    views, _ = hs._directions(5, 7, full_circle=True)
    rows = hs.forward_lobe_weights(shell, views, quad, wdir)
    np.testing.assert_allclose(rows.sum(axis=1), shell.forward_fraction, rtol=1e-12)
    # It is the forward peak: positive towards the view, negative behind (where P' exceeds (1 - f) P).
    forward = -(views @ quad.T)
    assert np.all(rows[forward > 0.95] > 0) and np.all(rows[forward < -0.5] < 0)


def test_the_sky_lit_ground_pass_is_the_difference_of_two_full_tables():
    # haze_tables builds the step of the ground-sky fixed point from the ground lit by the sky alone
    # (sun_terms=False); the diffuse source is linear in the ground's light, so it must equal the difference of the
    # tables with and without that light (a small grid: the identity holds on any).
    shell = hs.shell_of(DustHaze(optical_depth=0.6), R_KM, 0.65**2)
    trans = hs.transmittance_table(shell, n_h=61, n_mu=301)
    grid = {"n_h": 5, "n_mu": 9, "n_v": 9, "n_phi": 3, "n_dir_mu": 8, "n_dir_phi": 12, "n_steps": 16}

    def sky(mu0):
        return 0.2 * np.clip(np.asarray(mu0) + 0.25, 0.0, None)

    bare = hs.diffuse_source_table(shell, trans, 0.3, **grid).values
    lit = hs.diffuse_source_table(shell, trans, 0.3, sky_irradiance=sky, **grid).values
    step = hs.diffuse_source_table(shell, trans, 0.3, sky_irradiance=sky, sun_terms=False, **grid).values
    assert np.max(np.abs(step)) > 1e-3 * np.max(np.abs(bare))
    np.testing.assert_allclose(bare + step, lit, rtol=1e-10, atol=1e-12 * np.max(np.abs(lit)))


def _render(variant, haze: dict, res: int, fov: float, spp: int, look_at=None, sun=(1.0, 0.0, 0.0), law="lambert"):
    scene = {
        "albedo_map": "none",
        "reflectance_spectrum": "flat",
        "albedo": 0.3,
        "photometry": law,
        "radii_km": [R_KM, R_KM, R_KM],
        "sun_direction": list(sun),
        "sun_distance_au": 1.0,
    }
    if haze:
        scene["atmosphere"] = haze
    camera = {
        "orbit": None,
        "position_km": [20000.0, 0.0, 0.0],
        "look_at_km": look_at or [0.0, 0.0, 0.0],
        "up": [0.0, 0.0, 1.0],
        "resolution_px": [res, res],
        "fov_deg": fov,
        "spectral_response": "flat:500:600",
    }
    _, setup = setup_from({"scene": scene, "camera": camera, "render": {"variant": variant, "spp": spp}})
    return setup, setup.render()


def _llvm(fast_variant):
    if fast_variant != "llvm_ad_spectral":
        pytest.skip("the convex kernel needs a JIT variant (LLVM)")
    return fast_variant


def test_absorbing_haze_in_the_kernel_dims_the_surface_by_both_slant_paths(fast_variant):
    variant = _llvm(fast_variant)
    tau = 0.3
    args = dict(res=33, fov=5.0, spp=64)
    _, clear = _render(variant, {}, **args)
    _, hazy = _render(
        variant, {"optical_depth": tau, "single_scattering_albedo": 0.0, "model": "single-scatter"}, **args
    )
    # Sun behind the camera, near-vertical paths: exp(-2 tau) at the sub-solar point, 0.5 %: the paths lean by up
    # to 2.5 deg over the 9 x 9 central pixels (0.2 % in 1 / mu) and the sphere's slant column.
    ratio = hazy.radiance_w_per_m2_sr[12:21, 12:21].mean() / clear.radiance_w_per_m2_sr[12:21, 12:21].mean()
    assert ratio == pytest.approx(math.exp(-2 * tau), rel=0.005)


def test_kernel_haze_beyond_the_limb_matches_the_numpy_integral(fast_variant):
    variant = _llvm(fast_variant)
    # Zoomed on the limb at +y (1.3 km per pixel, 1 deg over 48 px): the pixels beyond the limb see the haze alone.
    limb = [R_KM**2 / 20000.0, R_KM * math.sqrt(1 - (R_KM / 20000.0) ** 2), 0.0]
    sun = np.array([0.2, 0.9, 0.3])
    sun /= np.linalg.norm(sun)
    haze = {"optical_depth": 0.6, "model": "single-scatter"}
    setup, frame = _render(variant, haze, res=48, fov=0.2, spp=64, look_at=limb, sun=tuple(sun))
    img = frame.radiance_w_per_m2_sr.astype(np.float64)
    e_band = float(np.sum(spectral_response("flat:500:600") * solar_irradiance_1au()))
    intr = setup.intrinsics
    dcm_bc = setup.dcm_bn @ setup.pose.dcm_cn.T
    o_b = setup.dcm_bn @ setup.pose.position_km
    sun_b = setup.dcm_bn @ sun
    tab = hs.haze_tables(DustHaze(optical_depth=0.6, model="single-scatter"), R_KM, 0.3)
    ys, xs = np.mgrid[0:48, 0:48]
    dc = np.stack([(xs - intr.cx_px) / intr.fx_px, (ys - intr.cy_px) / intr.fy_px, np.ones_like(xs, float)], -1)
    d_b = dc.reshape(-1, 3) @ dcm_bc.T
    d_b /= np.linalg.norm(d_b, axis=1, keepdims=True)
    _, _, ground = hs.ray_segments(tab.shell, np.tile(o_b, (len(d_b), 1)), d_b)
    want = hs.haze_radiance(tab, np.tile(o_b, (len(d_b), 1)), d_b, sun_b, n_nodes=1000).reshape(48, 48)
    sky = (~ground.reshape(48, 48)) & (want > 0.05 * want.max())
    assert sky.sum() > 200
    # 3 % per pixel: a pixel is the mean over its square (the haze's scale height is 9 pixels, so the mean and the
    # centre value differ by ~1e-3), the kernel's 8 nodes x 64 samples stratified along the ray (~1 %), the
    # kernel's radial heights over the ellipsoid code path; the sum over the sky region to 1 %.
    got = img / e_band
    np.testing.assert_allclose(got[sky], want[sky], rtol=0.03)
    assert got[sky].sum() == pytest.approx(want[sky].sum(), rel=0.01)
    # Beyond the shell nothing is lit.
    assert np.all(img[~sky & (want == 0) & ~ground.reshape(48, 48)] == 0.0)


def test_model_key_is_checked_and_the_mitsuba_method_refuses_the_estimator():
    with pytest.raises(Exception, match="scene.atmosphere.model"):
        setup_from({"scene": {"atmosphere": {"model": "two-stream"}}})
    with pytest.raises(ConfigError, match="single-scatter"):
        setup_from({"scene": {"atmosphere": {"model": "single-scatter"}}, "render": {"method": "mitsuba"}})
    # Above hs.TOP_MAX_KM the tables' lowest cosine no longer reaches the planet's shadow: refused, key named.
    with pytest.raises(Exception, match="top_km"):
        setup_from({"scene": {"atmosphere": {"model": "single-scatter", "top_km": 200.0}}})
    setup_from({"scene": {"atmosphere": {"model": "volumetric", "top_km": 200.0}}})  # the path tracer takes it
    # The path tracer's bounce limit means nothing to the estimator: refused rather than ignored, key named.
    with pytest.raises(Exception, match="max_depth"):
        setup_from({"scene": {"atmosphere": {"model": "single-scatter", "max_depth": 4}}})
    setup_from({"scene": {"atmosphere": {"model": "volumetric", "max_depth": 4}}})


def test_hemispherical_albedo_of_lambert_is_its_albedo():
    from marsopnav.scenes.phase_curve import hemispherical_albedo
    from marsopnav.scenes.photometry import Lambert

    np.testing.assert_allclose(hemispherical_albedo(Lambert(), 0.3, np.array([0.05, 0.5, 1.0])), 0.3, rtol=1e-9)


def test_hazy_phase_curve_integral_matches_the_kernel(fast_variant):
    # The NumPy disk integration the surface-law refit uses (phase_curve.disk_integrated_reflectance with haze)
    # against the kernel's render of the same scene, through renderer.disk_photometry at phase 60 deg. 1.5 %: the
    # kernel's pixels (the 60 km shell is under a pixel wide at the photometry's range) and 64 samples, the
    # integral's quadrature (the haze term converges to 0.5 %, test above), the night-side sky light it leaves out.
    variant = _llvm(fast_variant)
    from marsopnav.config import RenderImageConfig, build_setup
    from marsopnav.renderer.disk_photometry import render_disk_reflectance
    from marsopnav.scenes.phase_curve import bond_albedo, disk_integrated_reflectance
    from marsopnav.scenes.photometry import Hapke

    w = 0.66
    haze = {"optical_depth": 0.5, "model": "single-scatter"}
    base = {
        "scene": {
            "albedo_map": "none",
            "reflectance_spectrum": "flat",
            "albedo": w,
            "radii_km": [R_KM, R_KM, R_KM],
            "atmosphere": haze,
        },
        "render": {"variant": variant},
    }
    rendered = render_disk_reflectance(
        base, [60.0], "V", 96, 64, lambda d: build_setup(RenderImageConfig.model_validate(d))
    )[0].p_phi
    tables = hs.haze_tables(DustHaze(**haze), R_KM, bond_albedo(Hapke(), w))
    assert rendered == pytest.approx(float(disk_integrated_reflectance(Hapke(), 60.0, w, 64, tables)), rel=0.015)


def test_the_with_haze_surface_keeps_mallamas_curve_through_its_haze():
    # The "with haze" set (phase_curve.MARS_HAPKE_UNDER_HAZE under MARS_HAZE_OPTICAL_DEPTH) meets issue 4's aims
    # seen through the haze (the NumPy integral the refit used, n = 32 as in the fit), better than the clear law
    # seen through the same haze at high phase.
    from marsopnav.scenes import phase_curve as pc
    from marsopnav.scenes.constants import MARS_RADII_KM

    radius = float(np.prod(MARS_RADII_KM)) ** (1 / 3)
    haze = DustHaze(optical_depth=pc.MARS_HAZE_OPTICAL_DEPTH, model="single-scatter")
    tables = hs.haze_tables(haze, radius, pc.bond_albedo(pc.Hapke(), pc.MARS_HAPKE_W_V))
    law, w = pc.MARS_HAPKE_UNDER_HAZE, pc.MARS_HAPKE_UNDER_HAZE_W_BY_BAND["V"]
    refit = pc.phase_curve_residuals(law, w, n=32, haze=tables)
    assert refit.meets_aims()
    clear = pc.phase_curve_residuals(pc.Hapke(), pc.MARS_HAPKE_W_V, n=32, haze=tables)
    assert refit.rms_50_120_mag < clear.rms_50_120_mag - 0.01
    assert pc.geometric_albedo(law, w, 32, tables) == pytest.approx(0.170, rel=0.01)


def test_pixel_classes_grow_to_the_shell_and_keep_the_night_side():
    from marsopnav.renderer.convex_kernel import classify_pixels

    # A 12 x 12 pixel frame (13 x 13 corners): the planet covers the corners within 3 of the centre, the shell
    # those within 4.5; no corner is lit (night side). Without haze the interior pixels away from the edge are
    # dropped (the centre's four); with it, none is.
    jj, ii = np.mgrid[0:13, 0:13]
    r = np.hypot(ii - 6.0, jj - 6.0)
    hit, shell = r <= 3.0, r <= 4.5
    dark = np.zeros_like(hit)
    centre = {5 * 12 + 5, 5 * 12 + 6, 6 * 12 + 5, 6 * 12 + 6}
    interior, edge = classify_pixels(hit, dark)
    assert not centre & set(interior) and len(edge) > 0
    inner, edge_h = classify_pixels(hit, dark, None, shell)
    np.testing.assert_array_equal(edge_h, edge)
    all4 = hit[:-1, :-1] & hit[:-1, 1:] & hit[1:, :-1] & hit[1:, 1:]
    assert set(np.flatnonzero(all4)) <= set(inner) and centre <= set(inner)
    any_shell = shell[:-1, :-1] | shell[:-1, 1:] | shell[1:, :-1] | shell[1:, 1:]
    assert set(np.flatnonzero(any_shell)) - set(edge) <= set(inner)


def test_auto_method_picks_the_kernel_for_the_estimator_only():
    from marsopnav.renderer.mitsuba_scene import MethodUnavailable, resolve_method

    assert resolve_method("auto", "llvm_ad_spectral", True, False, "single-scatter") == "convex"
    assert resolve_method("auto", "llvm_ad_spectral", True, False, "volumetric") == "mitsuba"
    for variant, dem in (("scalar_spectral", False), ("llvm_ad_spectral", True)):
        with pytest.raises(MethodUnavailable, match="single-scatter"):
            resolve_method("auto", variant, True, dem, "single-scatter")


def test_a_camera_inside_the_shell_sees_only_the_path_to_it(fast_variant):
    # Kernel, camera 10 km above the sub-solar point looking down through an absorbing homogeneous 30 km layer
    # (omega 0: no haze light, no sky): the ground is dimmed by the Sun's whole column and the camera's 10 km of it,
    # exp(-tau) exp(-tau / 3), not by the column to space twice. 0.5 %: the pixels' paths lean by under 1 deg.
    variant = _llvm(fast_variant)
    tau = 0.3
    base = {
        "albedo_map": "none",
        "reflectance_spectrum": "flat",
        "albedo": 0.3,
        "photometry": "lambert",
        "radii_km": [R_KM, R_KM, R_KM],
        "sun_direction": [1.0, 0.0, 0.0],
        "sun_distance_au": 1.0,
    }
    camera = {
        "orbit": None,
        "position_km": [R_KM + 10.0, 0.0, 0.0],
        "look_at_km": [0.0, 0.0, 0.0],
        "up": [0.0, 0.0, 1.0],
        "resolution_px": [16, 16],
        "fov_deg": 2.0,
        "spectral_response": "flat:500:600",
    }
    render = {"variant": variant, "spp": 16}
    haze = {"optical_depth": tau, "single_scattering_albedo": 0.0, "layers": 1, "top_km": 30.0}
    frames = []
    for atmosphere in (None, {**haze, "model": "single-scatter"}):
        scene = dict(base) if atmosphere is None else {**base, "atmosphere": atmosphere}
        _, setup = setup_from({"scene": scene, "camera": camera, "render": render})
        frames.append(setup.render().radiance_w_per_m2_sr.astype(np.float64))
    ratio = frames[1].mean() / frames[0].mean()
    assert ratio == pytest.approx(math.exp(-tau - tau / 3.0), rel=0.005)


def test_looking_up_from_inside_the_shell_integrates_from_the_camera():
    # NumPy, camera 10 km up in a homogeneous 30 km layer, looking at the zenith Sun (g = 0: no delta scaling;
    # single scattering): L = omega / (4 pi) sigma s exp(-sigma s) over the s = 20 km above the camera (every point
    # sees the Sun through the rest of the layer and the camera through the part below it). 0.5 %: the midpoint rule.
    haze = DustHaze(optical_depth=0.9, single_scattering_albedo=0.8, asymmetry=0.0, layers=1, top_km=30.0)
    tables = hs.HazeTables(hs.shell_of(haze, R_KM), None, None, None, None, 0.0)
    o, d = np.array([[0.0, 0.0, R_KM + 10.0]]), np.array([[0.0, 0.0, 1.0]])
    got = hs.haze_radiance(tables, o, d, np.array([0.0, 0.0, 1.0]), n_nodes=400, exact=True, multiple=False)
    sigma_s = 0.9 / 30.0 * 20.0
    assert float(got[0]) == pytest.approx(0.8 / (4 * math.pi) * sigma_s * math.exp(-sigma_s), rel=0.005)


def test_the_night_side_gets_no_sky_light_and_no_diffuse_source(tables, fast_variant):
    # Deeper in the night than the tables' first Sun cosine (MU_MIN = -0.25) both the sky irradiance and the diffuse
    # source are 0 in NumPy and in the kernel, not the edge values a clamped look-up would spread over the whole
    # night side (3.7e-5 of noon for the sky, up to 0.6 % of the source's maximum high up). Sun cosine -0.6.
    variant = _llvm(fast_variant)
    h = np.array([0.0, 20.0, 55.0])
    mu_s, mu_v, cos_phi = np.full(3, -0.6), np.array([1.0, 0.3, -0.2]), np.array([1.0, 0.5, -0.7])
    assert tables.sky(-0.6) == 0.0 and tables.sky(hs.MU_MIN) > 0.0
    np.testing.assert_array_equal(tables.multiple(h, mu_s, mu_v, cos_phi), 0.0)
    assert np.all(tables.multiple(h, np.full(3, hs.MU_MIN), mu_v, cos_phi) > 0.0)
    from marsopnav.renderer.render import get_scene

    scene = {"radii_km": [R_KM] * 3, "atmosphere": {"optical_depth": 0.6, "model": "single-scatter"}}
    camera = {"resolution_px": [8, 8]}
    _, setup = setup_from({"scene": scene, "camera": camera, "render": {"variant": variant, "spp": 1}})
    kernel = get_scene(setup.inputs, 40.0).kernel
    mi = kernel.mi
    psi = kernel._lookup_diffuse(kernel._haze["Psi"], mi.Float(h), mi.Float(mu_s), mi.Float(mu_v), mi.Float(cos_phi))
    np.testing.assert_array_equal(np.asarray(psi), 0.0)
    edge = kernel._lookup_diffuse(
        kernel._haze["Psi"], mi.Float(h), mi.Float(np.full(3, hs.MU_MIN)), mi.Float(mu_v), mi.Float(cos_phi)
    )
    assert np.all(np.asarray(edge) > 0.0)
    np.testing.assert_array_equal(np.asarray(kernel._lookup_sky(mi.Float([-0.6, -0.3]))), 0.0)
    assert float(np.asarray(kernel._lookup_sky(mi.Float([hs.MU_MIN + 1e-4])))[0]) > 0.0


def test_kernel_looking_up_from_inside_the_shell_matches_the_numpy_integral(fast_variant):
    # Kernel, camera 10 km up in the default shell looking 30 deg above the horizon (the path behind the camera meets
    # the ground: the kernel's other branch of the camera path, T(c, d) / T(y, d)), Sun 40 deg high to the side: every
    # pixel sees sky only. Against haze_radiance's NumPy integral per pixel centre: 3 % per pixel and 1 % in the sum,
    # as for the limb test above (8 nodes x 64 stratified samples per pixel, the pixel's mean against its centre).
    variant = _llvm(fast_variant)
    elev = math.radians(30.0)
    cam = np.array([R_KM + 10.0, 0.0, 0.0])
    look = cam + 100.0 * np.array([math.sin(elev), math.cos(elev), 0.0])
    sun = np.array([math.sin(math.radians(40.0)), 0.0, math.cos(math.radians(40.0))])
    scene = {
        "albedo_map": "none",
        "reflectance_spectrum": "flat",
        "albedo": 0.3,
        "photometry": "lambert",
        "radii_km": [R_KM] * 3,
        "sun_direction": [float(x) for x in sun],
        "sun_distance_au": 1.0,
        "atmosphere": {"optical_depth": 0.6, "model": "single-scatter"},
    }
    camera = {
        "orbit": None,
        "position_km": [float(x) for x in cam],
        "look_at_km": [float(x) for x in look],
        "up": [1.0, 0.0, 0.0],
        "resolution_px": [16, 16],
        "fov_deg": 10.0,
        "spectral_response": "flat:500:600",
    }
    _, setup = setup_from({"scene": scene, "camera": camera, "render": {"variant": variant, "spp": 64}})
    got = setup.render().radiance_w_per_m2_sr.astype(np.float64)
    e_band = float(np.sum(spectral_response("flat:500:600") * solar_irradiance_1au()))
    intr = setup.intrinsics
    dcm_bc = setup.dcm_bn @ setup.pose.dcm_cn.T
    o_b, sun_b = setup.dcm_bn @ setup.pose.position_km, setup.dcm_bn @ sun
    tab = hs.haze_tables(DustHaze(optical_depth=0.6, model="single-scatter"), R_KM, 0.3)
    ys, xs = np.mgrid[0:16, 0:16]
    dc = np.stack([(xs - intr.cx_px) / intr.fx_px, (ys - intr.cy_px) / intr.fy_px, np.ones_like(xs, float)], -1)
    d_b = dc.reshape(-1, 3) @ dcm_bc.T
    d_b /= np.linalg.norm(d_b, axis=1, keepdims=True)
    o = np.tile(o_b, (len(d_b), 1))
    _, _, ground = hs.ray_segments(tab.shell, o, d_b)
    assert not ground.any()
    r_o = np.linalg.norm(o_b)
    assert hs.hits_ground(tab.shell, r_o - R_KM, -(d_b @ o_b) / r_o).all()
    want = hs.haze_radiance(tab, o, d_b, sun_b, n_nodes=1000).reshape(16, 16)
    np.testing.assert_allclose(got / e_band, want, rtol=0.03)
    assert (got / e_band).sum() == pytest.approx(want.sum(), rel=0.01)
