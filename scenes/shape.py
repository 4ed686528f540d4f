"""Mars' shape: the reference ellipsoid, its tessellation and exact geometric queries.

Frame B (body-fixed, see :mod:`marsopnav.scenes.frames`); lengths in km. The ellipsoid is
``(x / a)^2 + (y / b)^2 + (z / c)^2 = 1`` with the IAU 2015 radii (3396.19, 3396.19, 3376.20) km.

The render uses a triangle mesh whose vertices lie exactly on the ellipsoid: a subdivided icosahedron mapped
onto it. Chords sit inside the surface by at most the sagitta ``R theta^2 / 8`` for edges of ``theta`` radians
(level 7: edges ~0.5 deg, ~32 m; level 8: ~8 m); vertex normals are the exact ellipsoid normals.
"""

from __future__ import annotations

import functools

import numpy as np

from .constants import MARS_RADII_KM


def icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """Unit icosahedron: vertices (12, 3) and counter-clockwise (outward) faces (20, 3)."""
    t = (1.0 + 5.0**0.5) / 2.0
    v = np.array(
        [
            [-1, t, 0],
            [1, t, 0],
            [-1, -t, 0],
            [1, -t, 0],
            [0, -1, t],
            [0, 1, t],
            [0, -1, -t],
            [0, 1, -t],
            [t, 0, -1],
            [t, 0, 1],
            [-t, 0, -1],
            [-t, 0, 1],
        ],
        dtype=float,
    )
    f = np.array(
        [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ],
        dtype=np.int64,
    )
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


@functools.lru_cache(maxsize=4)
def unit_icosphere(level: int) -> tuple[np.ndarray, np.ndarray]:
    """Icosahedron subdivided ``level`` times, projected to the unit sphere.

    Returns vertices ``(10 * 4^level + 2, 3)`` float64 and faces ``(20 * 4^level, 3)`` int64 (outward CCW).
    """
    if not 0 <= level <= 9:
        raise ValueError(f"icosphere level must be in 0..9, got {level}")
    v, f = icosahedron()
    for _ in range(level):
        edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        edges_sorted = np.sort(edges, axis=1)
        unique, inverse = np.unique(edges_sorted, axis=0, return_inverse=True)
        mid = v[unique[:, 0]] + v[unique[:, 1]]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = inverse.reshape(3, -1).T + len(v)  # midpoint index of edges (01, 12, 20) per face
        v = np.concatenate([v, mid])
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        m01, m12, m20 = m[:, 0], m[:, 1], m[:, 2]
        f = np.concatenate(
            [
                np.stack([a, m01, m20], 1),
                np.stack([b, m12, m01], 1),
                np.stack([c, m20, m12], 1),
                np.stack([m01, m12, m20], 1),
            ]
        )
    return v, f


def ellipsoid_normals(points_km: np.ndarray, radii_km=MARS_RADII_KM) -> np.ndarray:
    """Outward unit normals of the ellipsoid at points on (or scaled onto) it."""
    n = np.asarray(points_km, dtype=float) / np.square(np.asarray(radii_km, dtype=float))
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def ellipsoid_mesh(level: int, radii_km=MARS_RADII_KM) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangle mesh of the ellipsoid: vertices (km), faces, exact vertex normals.

    Vertices are the unit icosphere's scaled by the radii, so they lie on the surface.
    """
    v, f = unit_icosphere(level)
    verts = v * np.asarray(radii_km, dtype=float)
    return verts, f, ellipsoid_normals(verts, radii_km)


def planetocentric_lonlat_deg(points_km: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Planetocentric east longitude in [0, 360) and latitude of body-fixed points, degrees."""
    p = np.asarray(points_km, dtype=float)
    lon = np.degrees(np.arctan2(p[..., 1], p[..., 0])) % 360.0
    lat = np.degrees(np.arctan2(p[..., 2], np.hypot(p[..., 0], p[..., 1])))
    return lon, lat


def surface_point(lon_deg: float, lat_deg: float, radii_km=MARS_RADII_KM) -> np.ndarray:
    """Body-fixed point on the ellipsoid at planetocentric (lon, lat)."""
    lon, lat = np.radians(lon_deg), np.radians(lat_deg)
    d = np.array([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])
    return d / np.sqrt(np.sum(np.square(d / np.asarray(radii_km))))


def ray_ellipsoid(origin_km: np.ndarray, direction: np.ndarray, radii_km=MARS_RADII_KM) -> np.ndarray:
    """Distance along each ray to its first hit on the ellipsoid (``inf`` where it misses).

    ``origin_km`` (3,) or (..., 3) and ``direction`` (..., 3) in the ellipsoid's frame; directions need not be
    unit vectors (the distance is in units of their length).
    """
    inv_r = 1.0 / np.asarray(radii_km, dtype=float)
    o = np.asarray(origin_km, dtype=float) * inv_r
    d = np.asarray(direction, dtype=float) * inv_r
    a = np.sum(d * d, axis=-1)
    b = np.sum(o * d, axis=-1)
    c = np.sum(o * o, axis=-1) - 1.0
    disc = b * b - a * c
    with np.errstate(invalid="ignore"):
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        t_near = (-b - sq) / a
        t_far = (-b + sq) / a
    t = np.where(t_near > 0, t_near, np.where(t_far > 0, t_far, np.inf))
    return np.where(np.isfinite(t), t, np.inf)
