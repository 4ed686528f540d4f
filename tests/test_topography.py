"""MOLA MEGDR topography: file format, orientation, sampling, mesh displacement, and the real 4 px/deg product.

The real-data checks run only where ``../shared/data/mars/megt90n000cb.img`` exists (it is optional for users).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from marsopnav.scenes import topography as topo
from marsopnav.scenes.constants import MARS_MEAN_RADIUS_KM, MARS_RADII_KM
from marsopnav.scenes.shape import ellipsoid_mesh, unit_icosphere

MEGDR_4PPD = Path(__file__).resolve().parents[2] / "shared" / "data" / "mars" / "megt90n000cb.img"


def _write(path: Path, dem: np.ndarray) -> Path:
    dem.astype(">i2").tofile(path)
    return path


def _angle_deg(lon_deg, lat_deg, lon0_deg, lat0_deg):
    la, lo, la0, lo0 = (np.radians(x) for x in (lat_deg, lon_deg, lat0_deg, lon0_deg))
    c = np.sin(la) * np.sin(la0) + np.cos(la) * np.cos(la0) * np.cos(lo - lo0)
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def test_big_endian_bytes(tmp_path):
    path = tmp_path / "tiny.img"
    path.write_bytes(struct.pack(">hh", 1000, -2000))
    dem = topo.read_megdr(path)
    assert dem.shape == (1, 2) and dem.dtype == np.int16
    assert dem.tolist() == [[1000, -2000]]


def test_round_trip_and_orientation(tmp_path):
    # A mountain centred on the texel covering 100-100.5 E, 30-30.5 N (2 px/deg): row 0 is 90 N and column 0
    # starts at 0 E, so that texel is row (90 - 30.5) * 2 = 119, column 100 * 2 = 200.
    dem = topo.synthetic_dem(width_px=720, lon_deg=100.25, lat_deg=30.25, height_m=20_000, sigma_deg=3.0)
    read = topo.read_megdr(_write(tmp_path / "dem.img", dem), width_px=720)
    np.testing.assert_array_equal(read, dem)
    assert np.unravel_index(np.argmax(read), read.shape) == (119, 200)
    assert topo.height_at(read, 100.25, 30.25) == pytest.approx(20_000, abs=0.5)  # a texel centre: exact
    # Longitude wraps; the mountain is absent from the mirrored places a flipped axis would put it.
    for lon in (100.25 + 360.0, 100.25 - 360.0):
        assert topo.height_at(read, lon, 30.25) == pytest.approx(20_000, abs=0.5)
    for lon, lat in ((259.75, 30.25), (100.25, -30.25), (-100.25, 30.25)):
        assert topo.height_at(read, lon, lat) < 1.0


def test_bilinear_is_exact_for_a_latitude_ramp():
    rows = 90
    dem = np.repeat((100 * np.arange(rows, dtype=np.int16))[:, None], 2 * rows, axis=1)
    ppd = 2 * rows / 360.0
    lat = np.array([80.0, 33.3, 0.0, -45.7, -85.0])
    expected = 100 * ((90.0 - lat) * ppd - 0.5)
    np.testing.assert_allclose(
        topo.height_at(dem, np.array([0.1, 359.9, 180.0, 12.0, 271.0]), lat), expected, atol=1e-9
    )


def test_bad_files_are_named(tmp_path):
    missing = tmp_path / "missing.img"
    with pytest.raises(topo.TopographyError, match="missing.img does not exist"):
        topo.read_megdr(missing)
    odd = tmp_path / "odd.img"
    odd.write_bytes(b"\0" * 1001)
    with pytest.raises(topo.TopographyError, match="odd.img: 1001 bytes"):
        topo.read_megdr(odd)
    wrong = tmp_path / "wrong.img"
    wrong.write_bytes(b"\0" * 1000)  # 500 values: not 2 r^2 for any r
    with pytest.raises(topo.TopographyError, match="wrong.img: 500 int16 values is not a global 2:1 raster"):
        topo.read_megdr(wrong)
    good = _write(tmp_path / "good.img", np.zeros((4, 8), np.int16))
    with pytest.raises(topo.TopographyError, match="width_px = 16, but its size gives 8 x 4"):
        topo.read_megdr(good, width_px=16)


def test_areoid_spheroid():
    # First-order flattening of the rotating equipotential, 3/2 J2 + q/2 (see topography's docstring).
    assert topo.MARS_AREOID_FLATTENING == pytest.approx(5.24e-3, abs=0.01e-3)
    assert topo.areoid_radius_km(0.0) == pytest.approx(3396.0)
    assert topo.areoid_radius_km(90.0) == pytest.approx(3396.0 * (1 - topo.MARS_AREOID_FLATTENING))
    assert topo.areoid_radius_km(-90.0, flattening=0.0) == pytest.approx(3396.0)


def test_displace_vertices_follows_the_dem():
    dem = topo.synthetic_dem(width_px=360, lon_deg=100.0, lat_deg=30.0, height_m=20_000, sigma_deg=5.0)
    verts, _, _ = ellipsoid_mesh(4, MARS_RADII_KM)
    out = topo.displace_vertices(verts, dem)
    u_in = verts / np.linalg.norm(verts, axis=1, keepdims=True)
    u_out = out / np.linalg.norm(out, axis=1, keepdims=True)
    np.testing.assert_allclose(u_out, u_in, atol=1e-12)  # radial only
    lon = np.degrees(np.arctan2(u_in[:, 1], u_in[:, 0]))
    lat = np.degrees(np.arcsin(u_in[:, 2]))
    r = np.linalg.norm(out, axis=1)
    np.testing.assert_allclose(r, topo.areoid_radius_km(lat) + 1e-3 * topo.height_at(dem, lon, lat), rtol=1e-14)
    near = _angle_deg(lon, lat, 100.0, 30.0) < 1.0
    far = _angle_deg(lon, lat, 100.0, 30.0) > 40.0
    assert np.all(r[near] - topo.areoid_radius_km(lat[near]) > 19.0)  # the 20 km mountain, within 1 deg of its top
    np.testing.assert_allclose(r[far], topo.areoid_radius_km(lat[far]), atol=1e-9)
    # The radius product's convention: a 3396 km sphere plus the value.
    flat = topo.displace_vertices(verts, dem, areoid_flattening=0.0)
    np.testing.assert_allclose(np.linalg.norm(flat, axis=1)[far], 3396.0, atol=1e-9)
    with pytest.raises(TypeError):
        topo.displace_vertices(verts, dem, MARS_RADII_KM)  # keyword-only: a stray positional radius is refused


def test_mesh_vertex_normals_of_a_sphere_are_radial():
    # Area-weighted face normals tilt where the icosphere's neighbourhoods are irregular, by a fraction of the edge
    # angle (level 5: edges ~2 deg, measured 0.17 deg); 0.25 deg bounds it.
    v, f = unit_icosphere(5)
    n = topo.mesh_vertex_normals(3396.0 * v, f)
    assert np.max(np.degrees(np.arccos(np.clip(np.sum(n * v, axis=1), -1, 1)))) < 0.25


@pytest.fixture
def megdr_4ppd():
    if not MEGDR_4PPD.exists():
        pytest.skip(f"{MEGDR_4PPD} is absent (optional MOLA data)")
    return topo.read_megdr(MEGDR_4PPD)


def _texel_grid(dem):
    rows, cols = dem.shape
    lat = 90.0 - (np.arange(rows) + 0.5) * 180.0 / rows
    lon = (np.arange(cols) + 0.5) * 360.0 / cols
    return np.meshgrid(lon, lat)


def test_megdr_olympus_mons_and_hellas(megdr_4ppd):
    dem = megdr_4ppd
    assert dem.shape == (720, 1440)
    lon, lat = _texel_grid(dem)
    # Olympus Mons, centred near 226.2 E 18.65 N: MOLA's summit is about 21.2 km above the areoid; 15 km texels
    # average it down a little. Highest texel within 2 deg (measured 21.13 km, 1.4 deg from the centre).
    top = dem[_angle_deg(lon, lat, 226.2, 18.65) < 2.0].max()
    assert 21_000 <= top <= 22_000
    # Hellas, near 70 E 42 S: floor below -7 km (measured: deepest texel within 5 deg -7.20 km; the basin's
    # deepest, -8.07 km, lies further north-west).
    assert dem[_angle_deg(lon, lat, 70.0, -42.0) < 5.0].min() < -7_000
    assert topo.height_at(dem, 70.0, -42.0) < -5_000


def test_megdr_radii_with_the_areoid_spheroid(megdr_4ppd):
    # Area-weighted mean radius against the IAU mean radius, and the north pole against the IAU polar radius
    # (which MOLA set). Tolerances 0.5 and 1 km: the areoid's unmodelled undulations (see topography's docstring).
    # A 3396 km sphere as areoid fails both, by about 6 and 17 km.
    dem = megdr_4ppd
    lon, lat = _texel_grid(dem)
    r = topo.surface_radius_km(dem, lon, lat)
    weight = np.cos(np.radians(lat))
    assert np.sum(r * weight) / np.sum(weight) == pytest.approx(MARS_MEAN_RADIUS_KM, abs=0.5)
    assert r[:2].mean() == pytest.approx(MARS_RADII_KM[2], abs=1.0)
