"""Mars topography from MOLA MEGDR rasters: reading, sampling and displacing the shape mesh.

Conventions (MOLA Mission Experiment Gridded Data Records, Smith et al. 2003, PDS MGS-M-MOLA-5-MEGDR-L3-V1.0):

* A global raster of big-endian int16 heights in metres, ``ppd`` pixels per degree, ``360 ppd`` columns by
  ``180 ppd`` rows (1440 x 720 at 4 px/deg; 16, 32, 64 px/deg products exist), no header.
* Row 0 is the northernmost: row ``i`` covers planetocentric latitude ``90 - [i, i + 1] / ppd`` deg; column ``j``
  covers east longitude ``[j, j + 1] / ppd`` deg (column 0 starts at 0 E). Values are at texel centres.
* The topography product (``megt*``) is height above the areoid, the equipotential whose mean equatorial radius is
  3396 km; the radius product (``megr*``) is radius minus 3396 km.

The areoid approximation
------------------------
A surface radius needs the areoid, which the topography product does not carry. Here it is the rotating
equipotential to first order, an oblate spheroid ``r = 3396 km (1 - f sin^2 lat)`` with
``f = 3/2 J2 + q/2`` (Clairaut; ``q = omega^2 a^3 / GM``) = 5.23e-3 from Mars' J2, GM and rotation rate
(:data:`MARS_AREOID_FLATTENING`): the poles sit 17.8 km below the equator. A 3396 km sphere instead would put the
poles about 18 km too high: on the 4 px/deg MEGDR it gives a mean radius of 3395.4 km against the IAU's 3389.5,
while the spheroid gives 3389.53 km and polar radii 3376.2 km (N) and 3382.1 km (S), as MOLA measured
(Smith et al. 2001, JGR 106, 23689). The areoid's higher-degree undulations (of order a kilometre, largest over
Tharsis) are not modelled; for exact radii use the radius product with ``areoid_flattening = 0`` (radius = 3396 km +
value, exact for ``megr*``).

Heights in metres, radii and positions in km, angles in degrees, body-fixed frame B
(:mod:`marsopnav.scenes.frames`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .constants import MARS_GM_KM3_PER_S2, MARS_J2
from .errors import UserInputError

#: Reference radius of the MEGDR heights: the areoid's mean equatorial radius, km.
MARS_AREOID_RADIUS_KM = 3396.0
#: Mars' sidereal rotation rate, rad s^-1 (IAU 2015: 350.891982443297 deg per day).
MARS_ROTATION_RAD_PER_S = math.radians(350.891982443297) / 86_400.0
#: First-order flattening of the areoid, ``3/2 J2 + q/2`` with ``q = omega^2 a^3 / GM`` (see the module docstring).
MARS_AREOID_FLATTENING = 1.5 * MARS_J2 + 0.5 * (
    MARS_ROTATION_RAD_PER_S**2 * MARS_AREOID_RADIUS_KM**3 / MARS_GM_KM3_PER_S2
)


class TopographyError(UserInputError):
    """A DEM file or array the project cannot use."""


def read_megdr(path, width_px: int | None = None) -> np.ndarray:
    """A MEGDR raster as a ``(rows, cols)`` native-endian int16 array of heights in metres (see the conventions).

    The size is inferred from the file length assuming a global 2:1 raster (``cols = 2 rows``); ``width_px``, when
    given, must agree. ``TopographyError`` naming the file when it is missing, not whole int16 values, or not a
    2:1 raster.
    """
    path = Path(path)
    if not path.is_file():
        raise TopographyError(f"DEM file {path} does not exist")
    n_bytes = path.stat().st_size
    if n_bytes == 0 or n_bytes % 2:
        raise TopographyError(f"DEM file {path}: {n_bytes} bytes is not a whole number of int16 values")
    n = n_bytes // 2
    rows = math.isqrt(n // 2)
    if 2 * rows * rows != n:
        raise TopographyError(
            f"DEM file {path}: {n} int16 values is not a global 2:1 raster (cols = 2 rows, e.g. 1440 x 720 for "
            f"the 4 px/deg MEGDR)"
        )
    if width_px is not None and width_px != 2 * rows:
        raise TopographyError(f"DEM file {path}: width_px = {width_px}, but its size gives {2 * rows} x {rows}")
    return np.fromfile(path, dtype=">i2").astype(np.int16).reshape(rows, 2 * rows)


def _check_dem(dem_m: np.ndarray) -> np.ndarray:
    dem = np.asarray(dem_m)
    if dem.ndim != 2 or dem.shape[1] != 2 * dem.shape[0]:
        raise TopographyError(f"a global DEM must be a (rows, 2 rows) array, got shape {dem.shape}")
    return dem


def height_at(dem_m: np.ndarray, lon_deg, lat_deg) -> np.ndarray:
    """Height (m) at planetocentric east longitude ``lon_deg`` (any range: it wraps) and latitude ``lat_deg``.

    Bilinear between texel centres, wrapping in longitude; within half a texel of a pole the latitude is clamped
    to the first or last row's centre.
    """
    dem = _check_dem(dem_m)
    rows, cols = dem.shape
    ppd = cols / 360.0
    x = np.mod(np.asarray(lon_deg, dtype=float), 360.0) * ppd - 0.5
    y = np.clip((90.0 - np.asarray(lat_deg, dtype=float)) * ppd - 0.5, 0.0, rows - 1.0)
    x0 = np.floor(x)
    y0 = np.minimum(np.floor(y), rows - 2.0)
    tx, ty = x - x0, y - y0
    i0 = y0.astype(np.int64)
    j0 = np.mod(x0.astype(np.int64), cols)
    j1 = np.mod(j0 + 1, cols)
    h00, h01 = dem[i0, j0].astype(float), dem[i0, j1].astype(float)
    h10, h11 = dem[i0 + 1, j0].astype(float), dem[i0 + 1, j1].astype(float)
    return (1 - ty) * ((1 - tx) * h00 + tx * h01) + ty * ((1 - tx) * h10 + tx * h11)


def areoid_radius_km(
    lat_deg, equatorial_radius_km: float = MARS_AREOID_RADIUS_KM, flattening: float = MARS_AREOID_FLATTENING
) -> np.ndarray:
    """Radius of the approximate areoid at planetocentric latitude ``lat_deg``: ``a (1 - f sin^2 lat)``, km."""
    s = np.sin(np.radians(np.asarray(lat_deg, dtype=float)))
    return equatorial_radius_km * (1.0 - flattening * s * s)


def surface_radius_km(
    dem_m: np.ndarray,
    lon_deg,
    lat_deg,
    equatorial_radius_km: float = MARS_AREOID_RADIUS_KM,
    flattening: float = MARS_AREOID_FLATTENING,
) -> np.ndarray:
    """Radius of the surface, areoid plus DEM height, at (``lon_deg``, ``lat_deg``), km."""
    return areoid_radius_km(lat_deg, equatorial_radius_km, flattening) + 1e-3 * height_at(dem_m, lon_deg, lat_deg)


def displace_vertices(
    vertices_km: np.ndarray,
    dem_m: np.ndarray,
    *,
    areoid_equatorial_radius_km: float = MARS_AREOID_RADIUS_KM,
    areoid_flattening: float = MARS_AREOID_FLATTENING,
) -> np.ndarray:
    """Vertices moved along their radial directions onto the DEM's surface, ``(N, 3)`` km in frame B.

    Each vertex keeps its planetocentric longitude and latitude (so the mesh's topology and texture coordinates
    stay valid) and gets the radius :func:`surface_radius_km` (areoid plus height). The input's own radius does not
    matter: vertices on the reference ellipsoid or on a unit sphere give the same result. With
    ``areoid_flattening = 0`` the radius is ``areoid_equatorial_radius_km + h``, which is exact for the MEGDR
    radius product (see the module docstring for why the topography product needs the flattened areoid).
    """
    v = np.asarray(vertices_km, dtype=float)
    r = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(r == 0):
        raise TopographyError("displace_vertices: a vertex at the origin has no radial direction")
    u = v / r
    lon = np.degrees(np.arctan2(u[..., 1], u[..., 0]))
    lat = np.degrees(np.arcsin(np.clip(u[..., 2], -1.0, 1.0)))
    radius = surface_radius_km(dem_m, lon, lat, areoid_equatorial_radius_km, areoid_flattening)
    return u * radius[..., None]


def mesh_vertex_normals(vertices_km: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit vertex normals of a triangle mesh: the area-weighted mean of its faces' normals (outward for CCW faces).

    A displaced mesh needs these instead of the ellipsoid's normals, or the relief would not shade.
    """
    v = np.asarray(vertices_km, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 x area
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], face_n)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def synthetic_dem(
    width_px: int = 360,
    lon_deg: float = 100.0,
    lat_deg: float = 30.0,
    height_m: float = 20_000.0,
    sigma_deg: float = 5.0,
) -> np.ndarray:
    """A test DEM: a Gaussian mountain ``height_m exp(-d^2 / (2 sigma^2))`` on a flat (0 m) planet.

    ``d`` is the great-circle angle from (``lon_deg``, ``lat_deg``); the raster follows the MEGDR conventions
    (``(width_px / 2, width_px)`` int16 metres, row 0 at 90 N, column 0 at 0 E, values at texel centres).
    """
    if width_px < 4 or width_px % 2:
        raise TopographyError(f"synthetic_dem: width_px must be an even number >= 4, got {width_px}")
    if not -32768 <= height_m <= 32767:
        raise TopographyError(f"synthetic_dem: height_m = {height_m} does not fit int16 metres")
    rows = width_px // 2
    ppd = width_px / 360.0
    lat = np.radians(90.0 - (np.arange(rows) + 0.5) / ppd)[:, None]
    lon = np.radians((np.arange(width_px) + 0.5) / ppd)[None, :]
    lat0, lon0 = math.radians(lat_deg), math.radians(lon_deg)
    cos_d = np.sin(lat) * math.sin(lat0) + np.cos(lat) * math.cos(lat0) * np.cos(lon - lon0)
    d_deg = np.degrees(np.arccos(np.clip(cos_d, -1.0, 1.0)))
    return np.round(height_m * np.exp(-0.5 * (d_deg / sigma_deg) ** 2)).astype(np.int16)
