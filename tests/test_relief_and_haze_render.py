"""Topography and dust haze in the render: relief moves the limb as the labels say and casts shadows; a pure
absorbing haze attenuates the surface by exp(-tau (1/mu0 + 1/mu)); a scattering haze softens the limb."""

import numpy as np
import pytest
from helpers import setup_from
from test_render_geometry import FlatDisk

from marsopnav.scenes import photometry
from marsopnav.scenes.spectra import solar_irradiance_1au, spectral_response
from marsopnav.scenes.topography import synthetic_dem

R_KM = 3396.19


@pytest.fixture(autouse=True)
def _flat_law():
    photometry.LAWS[FlatDisk.name] = FlatDisk
    yield
    photometry.LAWS.pop(FlatDisk.name, None)


def _render(variant, position_b, sun_b, extra_scene, res=160, spp=64, fov=None, law="test_flat_disk", look_at_b=None):
    from marsopnav.scenes.ephemeris import parse_utc
    from marsopnav.scenes.orientation import dcm_body_from_inertial

    bn = dcm_body_from_inertial(parse_utc("2019-12-12T18:00:00").days_tdb_since_j2000)
    scene = {
        "albedo_map": "none",
        "reflectance_spectrum": "flat",
        "albedo": 0.5,
        "photometry": law,
        "sun_direction": (bn.T @ sun_b).tolist(),
        "sun_distance_au": 1.0,
        **extra_scene,
    }
    camera = {
        "orbit": None,
        "position_km": (bn.T @ position_b).tolist(),
        "resolution_px": [res, res],
        "spectral_response": "flat:500:600",
        "up": (bn.T @ np.array([0.0, 0.0, 1.0])).tolist(),
    }
    if fov is not None:
        camera["fov_deg"] = fov
    if look_at_b is not None:
        camera["look_at_km"] = (bn.T @ np.asarray(look_at_b, dtype=float)).tolist()
    _, setup = setup_from({"scene": scene, "camera": camera, "render": {"variant": variant, "spp": spp}})
    return setup.render()


@pytest.fixture
def mountain_dem(tmp_path):
    path = tmp_path / "mountain.img"
    synthetic_dem(360, lon_deg=0.0, lat_deg=0.0, height_m=20000, sigma_deg=3.0).astype(">i2").tofile(path)
    return path


def test_relief_moves_the_limb_as_the_label_says(fast_variant, mountain_dem):
    # The mountain (0 E, 0 N: body +x) sits on the limb seen from distance D; the Sun is behind the camera.
    d = 12000.0
    p_hat = np.array([R_KM / d, -np.sqrt(1 - (R_KM / d) ** 2), 0.0])
    pos = d * p_hat
    # Zoomed on the mountain: 20 deg across 160 px (f = 454 px), the limb runs down the middle of the image.
    view = dict(fov=20.0, look_at_b=[R_KM, 0.0, 0.0])
    flat = _render(fast_variant, pos, p_hat, {}, **view)
    relief = _render(fast_variant, pos, p_hat, {"dem": str(mountain_dem), "mesh_level": 8}, **view)
    label_out = relief.labels.extra["limb_topography_max_out_px"]
    assert label_out > 0.6  # 20 km seen from ~11,500 km with f = 454 px: about 0.8 px
    # The reference labels do not change with relief.
    assert relief.labels.ellipse == flat.labels.ellipse
    full = 0.5 * float(np.sum(spectral_response("flat:500:600") * solar_irradiance_1au())) / np.pi
    cov_flat = flat.radiance_w_per_m2_sr / full
    cov_relief = relief.radiance_w_per_m2_sr / full
    # Per row, how far the disk's edge moved outwards: the extra covered area summed across the row.
    shift_px = (cov_relief - cov_flat).sum(axis=1)
    assert shift_px.max() == pytest.approx(label_out, abs=0.3)
    # Far from the mountain the limb does not move more than the areoid-versus-ellipsoid offset.
    rows_far = np.argsort(shift_px)[: len(shift_px) // 3]
    assert np.all(np.abs(shift_px[rows_far]) < 0.3)


def test_relief_casts_shadows_near_the_terminator(fast_variant, mountain_dem):
    # Sun grazing the mountain from the east; camera above it.
    pos = np.array([12000.0, 0.0, 0.0])
    sun = np.array([np.cos(np.radians(84.0)), np.sin(np.radians(84.0)), 0.0])
    args = dict(res=128, spp=16, fov=20.0, law="lambert")
    flat = _render(fast_variant, pos, sun, {}, **args).radiance_w_per_m2_sr
    relief = _render(fast_variant, pos, sun, {"dem": str(mountain_dem), "mesh_level": 8}, **args).radiance_w_per_m2_sr
    lit_flat = flat > 0.02 * flat.max()
    shadowed = lit_flat & (relief < 0.01 * flat.max())
    assert shadowed.sum() > 10, "the mountain's shadow is missing"


def test_absorbing_haze_attenuates_by_its_optical_depth(fast_variant):
    pos = np.array([20000.0, 0.0, 0.0])
    sun = pos / np.linalg.norm(pos)
    args = dict(res=33, spp=1024, fov=5.0, law="lambert")
    clear = _render(fast_variant, pos, sun, {}, **args).radiance_w_per_m2_sr
    tau = 0.3
    hazy = _render(
        fast_variant, pos, sun, {"atmosphere": {"optical_depth": tau, "single_scattering_albedo": 0.0}}, **args
    ).radiance_w_per_m2_sr
    # Near-vertical paths in and out around the sub-solar point: exp(-2 tau). Tolerance 2 %: the ray-offset
    # correction assumes the mean offset (it varies by +-20 % over the sphere, +-1 % of tau) and MC noise ~0.5 %.
    ratio = hazy[12:21, 12:21].mean() / clear[12:21, 12:21].mean()
    assert ratio == pytest.approx(np.exp(-2 * tau), rel=0.02)


def test_scattering_haze_glows_beyond_the_limb(fast_variant):
    pos = np.array([20000.0, 0.0, 0.0])
    sun = np.array([np.cos(np.radians(30)), np.sin(np.radians(30)), 0.0])
    # Zoomed on the lit limb: 5 deg over 96 px, about 18 km per pixel there; the haze reaches 60 km.
    limb = np.array([R_KM**2 / 20000.0, np.sqrt(R_KM**2 - (R_KM**2 / 20000.0) ** 2), 0.0])
    args = dict(res=96, spp=32, law="lambert", fov=5.0, look_at_b=limb)
    clear = _render(fast_variant, pos, sun, {}, **args)
    hazy = _render(fast_variant, pos, sun, {"atmosphere": {"optical_depth": 1.0}}, **args)
    conic = clear.labels.conic
    ys, xs = np.mgrid[0:96, 0:96]
    u = np.stack([xs, ys, np.ones_like(xs)], -1).astype(float)
    val = np.einsum("...i,ij,...j->...", u, conic, u)
    grad = np.linalg.norm(2 * np.einsum("...i,ij->...j", u, conic)[..., :2], axis=-1)
    dist_px = val / grad  # signed distance to the limb, positive outside
    ring = (dist_px > 1.0) & (dist_px < 2.0)
    assert clear.radiance_w_per_m2_sr[ring].max() == 0.0
    assert hazy.radiance_w_per_m2_sr[ring].mean() > 0.0
