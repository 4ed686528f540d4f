"""The Viking map lands where it belongs: known features at their places, checked against a forward model."""

import numpy as np
from helpers import setup_from

from marsopnav.scenes import albedo
from marsopnav.scenes.ephemeris import parse_utc
from marsopnav.scenes.orientation import dcm_body_from_inertial
from marsopnav.scenes.shape import ellipsoid_normals, planetocentric_lonlat_deg, ray_ellipsoid, surface_point

# Planetocentric east longitude and latitude, deg (USGS Gazetteer of Planetary Nomenclature).
SYRTIS_MAJOR = (69.5, 8.4)
HELLAS = (70.0, -42.4)


def test_map_is_normalized_and_features_are_where_named():
    m = albedo.load_albedo_map(str(albedo.viking_map_path()))
    assert m.shape == (1024, 2048, 3)
    w = albedo.latitude_weights(1024)[:, None]
    mean = (m * w[..., None]).sum(axis=(0, 1)) / (w.sum() * 2048)
    assert np.allclose(mean, 1.0, atol=1e-5)
    grey = albedo.to_luminance(m)[..., 0]
    syrtis = albedo.sample_map(grey[..., None], *SYRTIS_MAJOR)[0]
    hellas = albedo.sample_map(grey[..., None], *HELLAS)[0]
    # Syrtis Major is one of the darkest regions, Hellas' dust floor one of the brightest.
    assert syrtis < 0.6 and hellas > 1.2
    # A west-longitude reading would put Syrtis at 290.5 E, which is not dark.
    assert albedo.sample_map(grey[..., None], 360 - SYRTIS_MAJOR[0], SYRTIS_MAJOR[1])[0] > 0.8


def test_srgb_decoding_matches_iec_61966_2_1():
    x = np.array([0.0, 0.04045, 0.5, 1.0])
    expected = np.array([0.0, 0.04045 / 12.92, ((0.5 + 0.055) / 1.055) ** 2.4, 1.0])
    assert np.allclose(albedo.srgb_to_linear(x), expected, atol=1e-6)


def test_render_places_syrtis_and_hellas(fast_variant):
    """Look down on Syrtis Major at zero phase, with Mars' orientation at the configured epoch."""
    overrides = {"render": {"variant": fast_variant, "spp": 16}, "camera": {"resolution_px": [160, 160], "orbit": None}}
    epoch = parse_utc("2019-12-12T18:00:00")  # the default config's epoch
    bn = dcm_body_from_inertial(epoch.days_tdb_since_j2000)
    target_b = surface_point(*SYRTIS_MAJOR)
    pos_n = bn.T @ (target_b / np.linalg.norm(target_b) * 12000.0)
    overrides["camera"]["position_km"] = pos_n.tolist()
    overrides["scene"] = {
        "sun_direction": (pos_n / np.linalg.norm(pos_n)).tolist(),
        "sun_distance_au": 1.5,
        "photometry": "lambert",
    }
    cfg, setup = setup_from(overrides)
    assert np.allclose(setup.dcm_bn, bn)
    img = setup.render().radiance_w_per_m2_sr.astype(float)

    # Independent forward model: pixel-centre rays, exact ellipsoid, the map's grey albedo, Lambert at zero phase.
    intr, pose = setup.intrinsics, setup.pose
    xx, yy = np.meshgrid(np.arange(160), np.arange(160))
    d_b = intr.rays(xx, yy) @ pose.dcm_cn @ bn.T
    p_b = bn @ pose.position_km
    t = ray_ellipsoid(p_b, d_b)
    hit = np.isfinite(t)
    pts = p_b + np.where(hit, t, 0)[..., None] * d_b
    lon, lat = planetocentric_lonlat_deg(pts)
    grey = albedo.to_luminance(albedo.load_albedo_map(str(albedo.viking_map_path())))
    s_b = bn @ np.asarray(setup.sun_direction_inertial)
    model = np.where(hit, albedo.sample_map(grey, lon, lat)[..., 0] * np.clip(ellipsoid_normals(pts) @ s_b, 0, None), 0)
    mirrored = np.where(
        hit,
        albedo.sample_map(grey, 2 * SYRTIS_MAJOR[0] - lon, lat)[..., 0]
        * np.clip(ellipsoid_normals(pts) @ s_b, 0, None),
        0,
    )
    inner = hit & (np.clip(ellipsoid_normals(pts) @ s_b, 0, None) > 0.3)
    corr = np.corrcoef(img[inner], model[inner])[0, 1]
    corr_mirror = np.corrcoef(img[inner], mirrored[inner])[0, 1]
    assert corr > 0.97, corr
    assert corr_mirror < corr - 0.1, (corr, corr_mirror)  # a flipped longitude axis would be caught

    # Syrtis Major at the centre is dark; Hellas (about 51 deg south of it) is bright.
    c = 80
    assert img[c - 2 : c + 3, c - 2 : c + 3].mean() < 0.7 * np.median(img[inner])
    h_cam = pose.to_camera(bn.T @ surface_point(*HELLAS))
    hx, hy = np.round(intr.project(h_cam)).astype(int)
    assert img[hy - 1 : hy + 2, hx - 1 : hx + 2].mean() > 1.5 * img[c - 2 : c + 3, c - 2 : c + 3].mean()
