"""A fast CPU forward model of a Mars frame, for fitting a real frame's geometry and camera before rendering it.

It evaluates the same photometric law, albedo-parameter map and ellipsoid as the Mitsuba scene
(:mod:`marsopnav.renderer.mitsuba_scene`), but per pixel centre on a sub-sampled grid in NumPy: a ray from the
pinhole through each sub-pixel (frame C, :mod:`marsopnav.scenes.frames`), its exact hit on the IAU ellipsoid
(:func:`marsopnav.scenes.shape.ray_ellipsoid`), the law's reflectance ``r = mu0 f(mu0, mu, g; a)`` with the map's
albedo parameter at the hit's planetocentric longitude and latitude, times the pixel's etendue ``Omega cos(theta)``
(the natural fall-off, as the render has it), an extra radial vignetting ``1 - v (rho / rho_corner)^2``, a Gaussian
PSF of ``sigma_px``, a gain and the sky's level. One wavelength (V) and single scattering only: it fits geometry,
blur, fall-off and exposure; the Mitsuba twin then carries the spectrum.

The camera's pose is parametrised by what a frame shows (:class:`Geometry`): Mars' centre in frame C (km, from the
limb), the phase angle and the Sun's position angle in the image (from the lit side), and the azimuth of the
camera about the Sun-Mars line (from the albedo features). With the Sun's direction from the ephemeris these fix
position and attitude exactly (:func:`pose_from_geometry`, a TRIAD of the two directions Mars -> camera and
Mars -> Sun known in both frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marsopnav.renderer.camera import Intrinsics, Pose
from marsopnav.scenes.albedo import sample_map
from marsopnav.scenes.shape import ellipsoid_normals, planetocentric_lonlat_deg, ray_ellipsoid


@dataclass(frozen=True)
class Geometry:
    """A camera pose relative to Mars and the Sun: ``r_cam_km`` Mars' centre in frame C (km), ``phase_deg`` the
    Sun-Mars-camera angle, ``sun_angle_deg`` the position angle in the image (from +x towards +y) of the Sun's
    direction projected on the image, ``azimuth_deg`` the camera's angle about the Mars -> Sun line (frame N,
    measured from the plane containing the Sun line and the ICRF +z axis)."""

    r_cam_km: tuple[float, float, float]
    phase_deg: float
    sun_angle_deg: float
    azimuth_deg: float

    def vector(self) -> np.ndarray:
        return np.array([*self.r_cam_km, self.phase_deg, self.sun_angle_deg, self.azimuth_deg], dtype=float)

    @classmethod
    def from_vector(cls, v) -> Geometry:
        v = np.asarray(v, dtype=float)
        return cls(tuple(float(x) for x in v[:3]), float(v[3]), float(v[4]), float(v[5]))


def _perp_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing ``axis`` (unit) to a right-handed basis; the first lies in the plane of
    ``axis`` and +z (or +x when ``axis`` is along z)."""
    ref = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    e1 = ref - (ref @ axis) * axis
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def sun_in_camera(geom: Geometry) -> np.ndarray:
    """Unit Mars -> Sun direction in frame C implied by ``geom`` (angle ``phase`` from Mars -> camera, projected
    on the image at ``sun_angle``)."""
    r = np.asarray(geom.r_cam_km, dtype=float)
    u = r / np.linalg.norm(r)  # camera -> Mars
    a = np.radians(geom.sun_angle_deg)
    t = np.array([np.cos(a), np.sin(a), 0.0])
    t = t - (t @ u) * u
    t /= np.linalg.norm(t)
    ph = np.radians(geom.phase_deg)
    return np.cos(ph) * (-u) + np.sin(ph) * t


def pose_from_geometry(geom: Geometry, sun_inertial: np.ndarray) -> Pose:
    """Camera position (frame N, km) and attitude ``dcm_CN`` of ``geom`` given the Mars -> Sun unit vector in N."""
    s_n = np.asarray(sun_inertial, dtype=float)
    s_n = s_n / np.linalg.norm(s_n)
    r = np.asarray(geom.r_cam_km, dtype=float)
    rng = float(np.linalg.norm(r))
    ph, az = np.radians(geom.phase_deg), np.radians(geom.azimuth_deg)
    e1, e2 = _perp_basis(s_n)
    c_n = np.cos(ph) * s_n + np.sin(ph) * (np.cos(az) * e1 + np.sin(az) * e2)  # Mars -> camera, frame N
    c_c = -r / rng
    s_c = sun_in_camera(geom)

    def triad(a, b):
        t1 = a
        t2 = np.cross(a, b)
        t2 /= np.linalg.norm(t2)
        return np.stack([t1, t2, np.cross(t1, t2)], axis=1)

    dcm_cn = triad(c_c, s_c) @ triad(c_n, s_n).T
    return Pose(rng * c_n, dcm_cn)


def geometry_from_pose(pose: Pose, sun_inertial: np.ndarray) -> Geometry:
    """Inverse of :func:`pose_from_geometry`."""
    s_n = np.asarray(sun_inertial, dtype=float)
    s_n = s_n / np.linalg.norm(s_n)
    p = np.asarray(pose.position_km, dtype=float)
    r_cam = -pose.dcm_cn @ p
    c_n = p / np.linalg.norm(p)
    phase = np.degrees(np.arccos(np.clip(c_n @ s_n, -1, 1)))
    e1, e2 = _perp_basis(s_n)
    az = np.degrees(np.arctan2(c_n @ e2, c_n @ e1))
    s_c = pose.dcm_cn @ s_n
    u = r_cam / np.linalg.norm(r_cam)
    t = s_c - (s_c @ u) * u
    # the image direction whose perpendicular part along u is t: solve for the angle in the x-y plane
    ang = _image_angle_of(t, u)
    return Geometry(tuple(float(x) for x in r_cam), float(phase), float(ang), float(az))


def _image_angle_of(t: np.ndarray, u: np.ndarray) -> float:
    """The angle ``a`` (deg) for which ``(cos a, sin a, 0)`` made perpendicular to ``u`` points along ``t``."""
    # (cos a, sin a, 0) - ((cos a, sin a, 0) . u) u  is parallel to t  <=>  its cross product with t vanishes; the
    # map a -> direction is a bijection on the circle for |u_z| > 0, so search it on a fine grid and polish.
    a = np.radians(np.arange(0.0, 360.0, 0.5))
    v = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
    v = v - (v @ u)[:, None] * u[None, :]
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    k = int(np.argmax(v @ t))
    from scipy.optimize import minimize_scalar

    def cost(x):
        w = np.array([np.cos(x), np.sin(x), 0.0])
        w = w - (w @ u) * u
        return -(w @ t) / np.linalg.norm(w)

    res = minimize_scalar(cost, bracket=(a[k] - 0.01, a[k], a[k] + 0.01))
    return float(np.degrees(res.x) % 360.0)


@dataclass(frozen=True)
class ChainModel:
    """The fitted camera chain of the fast model: gain (DN per unit reflectance x etendue, normalised at the
    optical axis), sky level (DN), PSF sigma (px) and extra radial vignetting ``v`` at the frame's corner."""

    gain_dn: float
    sky_dn: float
    psf_sigma_px: float
    vignetting: float


def radial_vignetting(intr: Intrinsics, vignetting: float) -> np.ndarray:
    """``1 - v (rho / rho_corner)^2``, ``(H, W)``, rho the distance from the principal point (px): the extra
    fall-off of a lens beyond the natural cos^4, to second order (the leading term of any radially symmetric one)."""
    x, y = np.meshgrid(np.arange(intr.width_px) - intr.cx_px, np.arange(intr.height_px) - intr.cy_px)
    corner2 = max((intr.width_px - 1 - intr.cx_px) ** 2, intr.cx_px**2) + max(
        (intr.height_px - 1 - intr.cy_px) ** 2, intr.cy_px**2
    )
    return (1.0 - vignetting * (x * x + y * y) / corner2).astype(np.float32)


@dataclass(frozen=True)
class Surface:
    """What the fast model needs of the scene: the law, its albedo parameter at V, the relative albedo-parameter
    map ``(H, W, 1)`` (or None), the ellipsoid radii (km), ``dcm_BN`` and the Mars -> Sun unit vector (frame N)."""

    law: object
    albedo_v: float
    albedo_map: np.ndarray | None
    radii_km: tuple[float, float, float]
    dcm_bn: np.ndarray
    sun_inertial: np.ndarray


@dataclass(frozen=True)
class SubpixelHits:
    """The ``supersample^2`` sub-pixels per pixel of a frame traced to the ellipsoid (:func:`subpixel_hits`):
    sub-pixel centres ``gx``, ``gy`` ``(H n, W n)``, the ``hit`` mask, and for the hit ones (in ``hit``'s order) the
    surface point ``p_b`` (km, frame B), the outward normal ``normal_b``, the unit vector to the camera ``view_b``;
    the unit vector to the Sun ``sun_b``; the natural fall-off ``cos4`` (pixel etendue on axis 1) ``(H n, W n)``."""

    gx: np.ndarray
    gy: np.ndarray
    hit: np.ndarray
    p_b: np.ndarray
    normal_b: np.ndarray
    view_b: np.ndarray
    sun_b: np.ndarray
    cos4: np.ndarray


def subpixel_hits(intr: Intrinsics, pose: Pose, surface: Surface, supersample: int = 2) -> SubpixelHits:
    """Trace ``supersample^2`` sub-pixel rays per pixel of ``intr`` from ``pose`` to ``surface``'s ellipsoid (the
    ray trace of :func:`reflectance_image` and :func:`marsopnav.fidelity.law_fit.pixel_geometry`)."""
    n = supersample
    sub = (np.arange(n) + 0.5) / n - 0.5
    xs = (np.arange(intr.width_px)[:, None] + sub[None, :]).ravel()
    ys = (np.arange(intr.height_px)[:, None] + sub[None, :]).ravel()
    gx, gy = np.meshgrid(xs, ys)
    d_c = intr.rays(gx, gy)
    dcm_bc = surface.dcm_bn @ pose.dcm_cn.T
    d_b = d_c @ dcm_bc.T
    o_b = surface.dcm_bn @ np.asarray(pose.position_km, dtype=float)
    t = ray_ellipsoid(o_b, d_b, surface.radii_km)
    hit = np.isfinite(t)
    p = o_b + t[hit][:, None] * d_b[hit]
    nrm = ellipsoid_normals(p, surface.radii_km) if hit.any() else np.zeros((0, 3))
    s_b = surface.dcm_bn @ (np.asarray(surface.sun_inertial, dtype=float) / np.linalg.norm(surface.sun_inertial))
    cos_t = 1.0 / np.sqrt(1.0 + ((gx - intr.cx_px) / intr.fx_px) ** 2 + ((gy - intr.cy_px) / intr.fy_px) ** 2)
    return SubpixelHits(gx, gy, hit, p, nrm, -d_b[hit], s_b, cos_t**4)


def reflectance_image(intr: Intrinsics, pose: Pose, surface: Surface, supersample: int = 2) -> np.ndarray:
    """Reflectance ``r = mu0 f`` times the pixel etendue normalised on axis, ``(H, W)`` (0 off the disk), averaged
    over ``supersample^2`` sub-pixels per pixel (antialiased limb; :func:`subpixel_hits`)."""
    n = supersample
    h = subpixel_hits(intr, pose, surface, n)
    out = np.zeros(h.gx.shape)
    if h.hit.any():
        p, nrm, v, s_b = h.p_b, h.normal_b, h.view_b, h.sun_b
        mu0 = nrm @ s_b
        mu = np.sum(nrm * v, axis=1)
        cos_g = v @ s_b
        a = np.full(len(p), surface.albedo_v)
        if surface.albedo_map is not None:
            lon, lat = planetocentric_lonlat_deg(p)
            a = a * sample_map(surface.albedo_map, lon, lat)[:, 0]
        lit = mu0 > 0
        r = np.zeros(len(p))
        r[lit] = mu0[lit] * np.asarray(surface.law.brdf(mu0[lit], mu[lit], cos_g[lit], a[lit]), dtype=float)
        out[h.hit] = r
    out *= h.cos4
    return out.reshape(intr.height_px, n, intr.width_px, n).mean(axis=(1, 3))


def gaussian_blur(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur of ``(H, W)`` (reflecting borders); identity for sigma below 0.05 px."""
    if sigma_px < 0.05:
        return image
    from scipy.ndimage import gaussian_filter

    return gaussian_filter(image, sigma_px, mode="reflect", truncate=4.0)


def camera_image(reflectance: np.ndarray, intr: Intrinsics, cam: ChainModel) -> np.ndarray:
    """The fast model's frame, DN: ``gain x blur(reflectance) x vignetting + sky`` ``(H, W)``."""
    return (
        cam.gain_dn * gaussian_blur(reflectance, cam.psf_sigma_px) * radial_vignetting(intr, cam.vignetting)
        + cam.sky_dn
    )
