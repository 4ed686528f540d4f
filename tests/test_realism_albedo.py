"""The albedo map modulates the reflectance it measures (issue 14 part 1): the per-texel inversion of the law
(scenes/reflectance.py, scenes/phase_curve.py) under Lambert and Hapke, and ``scene.albedo_map_contrast``
(scenes/albedo.py), checked on the law's own BRDF and through the renderer."""

import cv2
import numpy as np
import pytest
from helpers import setup_from

from marsopnav.scenes import albedo
from marsopnav.scenes.ephemeris import parse_utc
from marsopnav.scenes.orientation import dcm_body_from_inertial
from marsopnav.scenes.phase_curve import default_mars_law
from marsopnav.scenes.photometry import Lambert
from marsopnav.scenes.reflectance import albedo_shape, map_modulation, mars_albedo_v
from marsopnav.scenes.shape import surface_point

#: Lambert is linear in its albedo: the tabulated inversion (257 nodes, linear interpolation) is exact to rounding.
LINEAR_REL = 1e-6
#: Hapke: one albedo per texel cannot follow a nonlinearity that changes with the geometry. Over random geometries
#: with phase 0-90 deg and incidence, emission up to 80 deg the reflectance ratio of a texel 0.5x or 2x the mean lies
#: within 0.92-1.05 of the map's (measured; the old inversion at zero phase alone reached 1.13 at 60 deg phase):
#: 8 % bounds it, and the median over the geometries within 2 % is the "about twice as bright" of the issue.
HAPKE_WORST_REL = 0.08
HAPKE_MEDIAN_REL = 0.02
#: Rendered ratio of two pixels at the same geometry: 16 spp noise on a 64 px disk averages out in the median of
#: ~1000 pixels to well under 1 %; 2 % (Lambert) and the Hapke bounds above (4 %) leave room for it.
RENDER_LAMBERT_REL = 0.02
RENDER_HAPKE_REL = 0.04


def _geometries(n: int = 400, seed: int = 0) -> np.ndarray:
    """(n, 3) cosines mu0, mu, cos g of random Sun and view directions above 10 deg elevation, phase <= 90 deg."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        s, v = rng.normal(size=(2, 3))
        s, v = s / np.linalg.norm(s), v / np.linalg.norm(v)
        if s[2] > 0.17 and v[2] > 0.17 and s @ v >= 0.0:
            out.append((s[2], v[2], s @ v))
    return np.array(out)


@pytest.mark.parametrize("law", [Lambert(), default_mars_law()], ids=["lambert", "hapke"])
def test_a_texel_twice_as_bright_gives_twice_the_reflectance(law):
    albedo_v = 0.3 if isinstance(law, Lambert) else mars_albedo_v(law)
    relative = np.array([0.5, 0.8, 1.0, 1.25, 2.0]).reshape(1, 5, 1)
    mod = map_modulation(law, albedo_v, albedo_shape(law, "flat"), relative)[0, :, 0].astype(np.float64)
    g = _geometries()
    base = law.brdf(g[:, 0], g[:, 1], g[:, 2], albedo_v)
    for m, k in zip(relative.ravel(), mod):
        ratio = law.brdf(g[:, 0], g[:, 1], g[:, 2], albedo_v * k) / base / m
        if isinstance(law, Lambert):
            assert np.allclose(ratio, 1.0, rtol=LINEAR_REL)
        else:
            assert np.all(np.abs(ratio - 1.0) < HAPKE_WORST_REL), (m, ratio.min(), ratio.max())
            assert abs(np.median(ratio) - 1.0) < HAPKE_MEDIAN_REL, (m, np.median(ratio))


def test_contrast_exponent_scales_log_contrast():
    rng = np.random.default_rng(2)
    m = albedo.normalize_map(np.exp(0.4 * rng.standard_normal((16, 32, 3))).astype(np.float32))
    assert albedo.stretch_contrast(m, 1.0) is m
    half = albedo.stretch_contrast(m, 0.5)
    w = albedo.latitude_weights(16)[:, None, None]
    assert np.allclose((half * w).sum(axis=(0, 1)) / (w.sum() * 32), 1.0, atol=1e-5)  # mean 1 kept
    # Ratios between texels become ratios to the power 0.5 (float32 maps: 1e-5).
    assert np.allclose(half[3, 4] / half[10, 20], np.sqrt(m[3, 4] / m[10, 20]), rtol=1e-5)
    assert np.allclose(albedo.stretch_contrast(m, 0.0), 1.0, atol=1e-6)
    with pytest.raises(albedo.AlbedoMapError, match="albedo_map_contrast"):
        albedo.stretch_contrast(m, -1.0)


def _halves_map(path, bright_east: bool) -> None:
    """A grey 64 x 32 map (8-bit sRGB): longitudes 0-180 E one value, 180-360 E another."""
    img = np.full((32, 64), 90, np.uint8)
    img[:, :32] = 160
    if not bright_east:
        img = img[:, ::-1].copy()
    cv2.imwrite(str(path), img)


def _render(map_path, law: str, contrast: float = 1.0) -> np.ndarray:
    """A 64 px view of longitude 90 E on the equator at 60 deg phase (Sun towards the east), radiance."""
    epoch = parse_utc("2019-12-12T18:00:00")
    bn = dcm_body_from_inertial(epoch.days_tdb_since_j2000)
    view_b = surface_point(90.0, 0.0)
    view_b = view_b / np.linalg.norm(view_b)
    sun_b = surface_point(150.0, 0.0)
    sun_b = sun_b / np.linalg.norm(sun_b)
    overrides = {
        "render": {"spp": 16},
        "camera": {"resolution_px": [64, 64], "orbit": None, "position_km": (bn.T @ view_b * 12000.0).tolist()},
        "scene": {
            "albedo_map": str(map_path),
            "albedo_map_contrast": contrast,
            "sun_direction": (bn.T @ sun_b).tolist(),
            "sun_distance_au": 1.5,
            "photometry": law,
        },
    }
    _, setup = setup_from(overrides)
    return setup.render().radiance_w_per_m2_sr.astype(np.float64)


@pytest.mark.parametrize("law", ["lambert", "hapke"])
def test_rendered_contrast_follows_the_map(tmp_path, law):
    """The same pixel (same geometry) under a map and its mirror: its brightness ratio is the map's texel ratio."""
    east, west = tmp_path / "east.png", tmp_path / "west.png"
    _halves_map(east, True)
    _halves_map(west, False)
    grey = albedo.to_luminance(albedo.load_albedo_map(str(east)))[..., 0]
    texel_ratio = float(grey[0, 0] / grey[0, -1])
    a, b = _render(east, law), _render(west, law)
    lit = (a > 0.2 * a.max()) & (b > 0.2 * b.max())
    assert lit.sum() > 500
    ratio = float(np.median(a[lit] / b[lit]))
    tol = RENDER_LAMBERT_REL if law == "lambert" else RENDER_HAPKE_REL
    assert ratio == pytest.approx(texel_ratio, rel=tol)
    if law == "lambert":
        soft = np.median(_render(east, law, 0.5)[lit] / _render(west, law, 0.5)[lit])
        assert soft == pytest.approx(np.sqrt(texel_ratio), rel=RENDER_LAMBERT_REL)
