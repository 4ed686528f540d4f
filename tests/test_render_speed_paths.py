"""The fast render path (issue 12) against the one it replaces and against closed forms.

``render.method = "convex"`` renders the bare ellipsoid with an analytic-ray kernel over the disk's pixels and
stratified wavelengths (:mod:`marsopnav.renderer.convex_kernel`); ``"mitsuba"`` is the Mitsuba scene with spectral
Monte Carlo over the whole film. Both evaluate the same surface BSDF, so on the same view they must agree to
within their Monte-Carlo noise. The limb geometry, the radiometry and the phase curve are tested at the new
default in tests/test_render_geometry.py, tests/test_render_radiometry.py and tests/test_phase_curve_render.py.
"""

import numpy as np
import pytest
from helpers import setup_from

from marsopnav.renderer.config_schema import ConfigError
from marsopnav.renderer.convex_kernel import classify_pixels, sobol_02_points, wavelength_tables
from marsopnav.scenes.spectra import GRID_NM, GRID_STEP_NM, solar_irradiance_1au, spectral_response

#: The interior means of the two methods at 48 spp must agree to 0.2 % (measured 0.01-0.02 %): a bias of the
#: new path larger than that would show.
MEAN_REL = 0.002
#: Interior per-pixel RMS difference between the two methods at 48 spp: the noise of both, measured 0.41 %
#: (electrons) and 0.45 % (radiance).
PIXEL_RMS_REL = 0.007


def _default_view(method, spp=48, seed=5, **render):
    return setup_from(
        {"camera": {"resolution_px": [96, 96]}, "render": {"spp": spp, "seed": seed, "method": method, **render}}
    )[1]


def _interior(img, margin=3):
    import cv2

    lit = (img > 0.05 * img.max()).astype(np.uint8)
    return cv2.erode(lit, np.ones((2 * margin + 1,) * 2, np.uint8)).astype(bool)


def test_convex_kernel_matches_mitsuba_on_the_default_view(fast_variant):
    if fast_variant != "llvm_ad_spectral":
        pytest.skip("the convex kernel runs in a JIT variant")
    old = _default_view("mitsuba").render()
    new = _default_view("convex").render()
    assert new.variant == old.variant
    mask = _interior(old.electrons_per_s)
    assert mask.sum() > 500
    for name in ("electrons_per_s", "radiance_w_per_m2_sr"):
        a, b = getattr(new, name)[mask].astype(float), getattr(old, name)[mask].astype(float)
        assert np.mean(a) / np.mean(b) == pytest.approx(1.0, abs=MEAN_REL), name
        assert np.sqrt(np.mean((a / b - 1) ** 2)) < PIXEL_RMS_REL, name
    # The total signal agrees (limb pixels included), and space more than a pixel off the disk is black in both.
    assert new.electrons_per_s.sum() / old.electrons_per_s.sum() == pytest.approx(1.0, abs=MEAN_REL)
    import cv2

    near_old = cv2.dilate((old.electrons_per_s > 0).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert np.all(new.electrons_per_s[~near_old] == 0)


def test_same_seed_same_image_and_seeds_differ(fast_variant):
    if fast_variant != "llvm_ad_spectral":
        pytest.skip("the convex kernel runs in a JIT variant")
    a = _default_view("convex", spp=4, seed=1).render().electrons_per_s
    b = _default_view("convex", spp=4, seed=1).render().electrons_per_s
    c = _default_view("convex", spp=4, seed=2).render().electrons_per_s
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_auto_picks_the_kernel_only_where_it_is_exact(fast_variant):
    if fast_variant != "llvm_ad_spectral":
        pytest.skip("auto resolves to mitsuba everywhere but llvm_ad_spectral")
    assert _default_view("auto", spp=1).inputs.spec.method == "convex"
    haze = setup_from({"scene": {"atmosphere": {"optical_depth": 0.3}}, "camera": {"resolution_px": [32, 32]}})[1]
    assert haze.inputs.spec.method == "mitsuba"
    with pytest.raises(ConfigError, match="render.method = 'convex'.*haze"):
        setup_from({"scene": {"atmosphere": {"optical_depth": 0.3}}, "render": {"method": "convex"}})


def test_scalar_variant_keeps_mitsuba():
    setup = setup_from({"camera": {"resolution_px": [16, 16]}, "render": {"variant": "scalar_spectral", "spp": 1}})[1]
    assert setup.inputs.spec.method == "mitsuba"


def test_wavelength_sampler_is_exact_and_unbiased(fast_variant):
    """The guide-table bisection finds the bin ``np.searchsorted`` finds, and the per-bin weights integrate the
    film channel exactly: sum_b p_b w_b = sum_b E_b R_b dlambda (radiance) for any response."""
    if fast_variant != "llvm_ad_spectral":
        pytest.skip("the kernel's sampler runs in a JIT variant")
    import mitsuba as mi

    from marsopnav.renderer.convex_kernel import ConvexDiskKernel
    from marsopnav.renderer.variants import activate

    activate(fast_variant)
    shape = np.interp(GRID_NM, [300, 550, 1200], [0.4, 1.0, 1.6])
    for response in (spectral_response("default"), spectral_response("flat:500:600")):
        tab = wavelength_tables(response, shape, 550.0)
        p = np.diff(tab.cdf.astype(float))
        exact = float(np.sum(solar_irradiance_1au() * response) * GRID_STEP_NM)
        assert float(np.sum(p * tab.weights[0])) == pytest.approx(exact, rel=1e-5)
        kernel = ConvexDiskKernel(mi, None, (3396.19,) * 3, 4, 4, 4, 4, response, shape, 550.0)
        u = np.random.default_rng(0).random(20000).astype(np.float32)
        lam, b = kernel.wavelengths(mi.Float(u))
        b = np.asarray(b)
        assert np.array_equal(b, np.searchsorted(tab.cdf[1:], u, side="right"))
        lam = np.asarray(lam)
        assert np.all((lam >= tab.lower_nm[b]) & (lam <= tab.lower_nm[b] + GRID_STEP_NM))
        assert np.all(response[np.searchsorted(GRID_NM + 0.5, lam)] > 0)  # never where the response is zero
        # A stratum's (index + variate) / n rounds to exactly 1.0 in float32 now and then (it made a NaN pixel in a
        # vmc-sim2real frame): the sampler must return the last bin's wavelength, finite, at and near u = 1.
        edge = np.array([1.0, np.nextafter(np.float32(1), np.float32(0)), 0.0], np.float32)
        lam_edge, b_edge = kernel.wavelengths(mi.Float(edge))
        lam_edge, b_edge = np.asarray(lam_edge), np.asarray(b_edge)
        assert np.all(np.isfinite(lam_edge))
        assert np.all(b_edge < len(tab.lower_nm))
        assert np.all((lam_edge >= tab.lower_nm[b_edge]) & (lam_edge <= tab.lower_nm[b_edge] + GRID_STEP_NM))


def test_sobol_points_are_a_net():
    """For n = 2^m every elementary box of area 1/n holds exactly one point (the (0, m, 2)-net property)."""
    for m in (2, 4, 5, 6):
        n = 1 << m
        pts = sobol_02_points(n).astype(np.float64) / 2.0**32
        for a in range(m + 1):
            ix, iy = np.floor(pts[:, 0] * 2**a).astype(int), np.floor(pts[:, 1] * 2 ** (m - a)).astype(int)
            cells = ix * 2 ** (m - a) + iy
            assert len(np.unique(cells)) == n, (m, a)


def test_pixel_classes_from_corner_hits():
    """A disk of radius 10 px lit on its right: interior pixels lie wholly inside it, every pixel it touches is
    interior or edge unless it is wholly dark, and night-side pixels far from the terminator are dropped."""
    h = w = 40
    cx = cy = 19.3
    radius = 10.0
    yy, xx = np.mgrid[0 : h + 1, 0 : w + 1] - 0.5
    hits = (xx - cx) ** 2 + (yy - cy) ** 2 < radius**2
    lit_curve = 0.02 * (yy - cy) ** 2 + cx - 1.7  # a curved terminator
    sub = (np.arange(16) + 0.5) / 16 - 0.5
    py, px = np.mgrid[0:h, 0:w]
    cover = np.zeros((h, w))
    lit_cover = np.zeros((h, w))
    for dy in sub:
        for dx in sub:
            inside = (px + dx - cx) ** 2 + (py + dy - cy) ** 2 < radius**2
            cover += inside / sub.size**2
            lit_cover += (inside & (px + dx > 0.02 * (py + dy - cy) ** 2 + cx - 1.7)) / sub.size**2
    for lit, touched in ((None, cover > 0), (hits & (xx > lit_curve), lit_cover > 0)):
        interior, edge = classify_pixels(hits, lit)
        cls = np.zeros(h * w, int)
        cls[interior], cls[edge] = 1, 2
        cls = cls.reshape(h, w)
        assert np.all(cover[cls == 1] == 1.0)
        assert np.all(cls[touched] > 0)
        assert set(edge).isdisjoint(interior)
    assert np.sum((cover == 1.0) & (cls == 0)) > 50  # the night side's core is skipped


def test_a_sub_pixel_disk_keeps_its_flux(fast_variant):
    """Mars under a pixel across (the tiny-disk box): the disk-integrated Lambert signal, as for a large disk."""
    if fast_variant != "llvm_ad_spectral":
        pytest.skip("the convex kernel runs in a JIT variant")
    r_km, albedo = 3396.19, 0.3
    distance = 2.0e6
    setup = setup_from(
        {
            "scene": {
                "albedo_map": "none",
                "reflectance_spectrum": "flat",
                "albedo": albedo,
                "radii_km": [r_km] * 3,
                "photometry": "lambert",
                "sun_direction": [1.0, 0.0, 0.0],
                "sun_distance_au": 1.0,
            },
            "camera": {
                "orbit": None,
                "position_km": [distance, 0.0, 0.0],
                "look_at_km": [0.0, 150.0, 80.0],
                "resolution_px": [32, 32],
                "fov_deg": 10.0,
                "spectral_response": "flat:500:600",
            },
            "render": {"method": "convex", "spp": 64, "limb_spp": 4096, "seed": 3},
        }
    )[1]
    img = setup.render().radiance_w_per_m2_sr
    measured = float(np.sum(img * setup.intrinsics.pixel_solid_angle_sr()))
    e_band = float(np.sum(spectral_response("flat:500:600") * solar_irradiance_1au()))
    expected = (2 * albedo / 3) * e_band * (r_km / distance) ** 2  # zero phase: Phi = 1
    # 0.5 %: the radiometry tolerance; a disk of ~0.3 px radius over a few pixels, 4096 stratified samples each
    # (measured 0.02 % off).
    assert measured == pytest.approx(expected, rel=0.005)
