"""Exact truth labels of a render, computed from the geometry alone (never from the image).

Frames and pixel conventions: :mod:`marsopnav.scenes.frames`. Inputs are the camera intrinsics and pose
(frame N, km), Mars' orientation ``dcm_BN`` and radii, and the Sun's direction from Mars (frame N).

* CAD circle, as Basilisk's CNN truth defines it (spherical Mars of radius ``R = 3396.19`` km, pinhole):
  centre = projection of Mars' centre; ``radius_px = f tan(asin(R / |r|)) / pitch`` (REFERENCE section 2).
* The exact limb of the ellipsoid: the image conic of the tangent cone. With ``A`` the ellipsoid's shape matrix
  in frame C and ``r`` Mars' centre in frame C, directions ``d`` of the cone satisfy ``d^T M d = 0`` with
  ``M = A r r^T A - (r^T A r - 1) A`` (e.g. Christian 2017, "Accurate planetary limb localization", eq. 9);
  in pixels the conic is ``C = K^-T M K^-1``, scaled so its largest element is 1 in magnitude and signed so that
  ``u^T C u < 0`` inside the disk (at the projected centre).
* ``phase_deg``: angle at Mars between the directions to the Sun and to the camera.
* Mars behind the camera (its centre at ``z <= 0`` in frame C): the image-plane labels (CAD circle, ellipse,
  conic) do not exist and are all NaN (null in JSON); the tangent cone's conic would otherwise trace a ghost limb
  from the cone's other nappe. The geometric labels (range, phase, pose, Sun) stay.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from marsopnav.scenes.constants import MARS_EQUATORIAL_RADIUS_KM, MARS_RADII_KM
from marsopnav.scenes.frames import mrp_from_dcm
from marsopnav.scenes.shape import ellipsoid_normals, ray_ellipsoid

from .camera import Intrinsics, Pose

#: Points used to trace the 3-D limb curve for the lit fraction and the in-frame tests.
LIMB_SAMPLES = 4096


@dataclass(frozen=True)
class Ellipse:
    """An image ellipse: centre (px), semi-axes (px, ``a >= b``) and the angle of ``a`` from +x towards +y (deg)."""

    center_x_px: float
    center_y_px: float
    semi_major_px: float
    semi_minor_px: float
    angle_deg: float


def conic_to_ellipse(c: np.ndarray) -> Ellipse:
    """Centre, semi-axes and orientation of the ellipse ``u^T C u = 0`` (``u = (x, y, 1)``)."""
    a, b, cc = c[0, 0], c[0, 1], c[1, 1]
    d, e, f = c[0, 2], c[1, 2], c[2, 2]
    m = np.array([[a, b], [b, cc]])
    centre = np.linalg.solve(m, -np.array([d, e]))
    f0 = f + d * centre[0] + e * centre[1]  # value of the form at the centre
    evals, evecs = np.linalg.eigh(m)
    axes_sq = -f0 / evals
    if np.any(axes_sq <= 0):
        raise ValueError("the conic is not a real ellipse")
    order = np.argsort(axes_sq)[::-1]
    axes = np.sqrt(axes_sq[order])
    v = evecs[:, order[0]]
    angle = np.degrees(np.arctan2(v[1], v[0]))
    angle = (angle + 90.0) % 180.0 - 90.0
    return Ellipse(float(centre[0]), float(centre[1]), float(axes[0]), float(axes[1]), float(angle))


def limb_cone_matrix(r_cam_km: np.ndarray, shape_matrix_cam: np.ndarray) -> np.ndarray:
    """``M = A r r^T A - (r^T A r - 1) A``: camera-frame directions tangent to the ellipsoid satisfy ``d^T M d = 0``."""
    a = shape_matrix_cam
    ar = a @ r_cam_km
    return np.outer(ar, ar) - (r_cam_km @ ar - 1.0) * a


def limb_points_body(camera_body_km: np.ndarray, radii_km=MARS_RADII_KM, n: int = LIMB_SAMPLES) -> np.ndarray:
    """Points of the ellipsoid's limb seen from ``camera_body_km`` (frame B), ``(n, 3)`` km.

    In coordinates scaled to the unit sphere the limb is the circle ``q . y = 1`` with ``q = p / radii``.
    """
    radii = np.asarray(radii_km, dtype=float)
    q = np.asarray(camera_body_km, dtype=float) / radii
    q2 = q @ q
    centre = q / q2
    rad = np.sqrt(max(1.0 - 1.0 / q2, 0.0))
    qh = q / np.sqrt(q2)
    e1 = np.cross(qh, [0.0, 0.0, 1.0] if abs(qh[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(qh, e1)
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    y = centre + rad * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)
    return y * radii


@dataclass
class Labels:
    """Truth labels of one image. Keys carry their units; see :func:`compute_labels`."""

    center_x_px: float
    center_y_px: float
    radius_px: float
    ellipse: Ellipse
    conic: np.ndarray
    r_cam_km: np.ndarray
    position_km: np.ndarray
    attitude_mrp: np.ndarray
    dcm_cn: np.ndarray
    sun_direction_cam: np.ndarray
    sun_direction_inertial: np.ndarray
    sun_distance_au: float
    range_km: float
    phase_deg: float
    lit_limb_fraction: float
    lit_disk_visible: bool
    in_shadow: bool
    disk_in_frame: str
    center_in_frame: bool
    valid: bool
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready dictionary (arrays as lists, the ellipse flattened under ``ellipse_*``)."""
        d = {
            "center_x_px": self.center_x_px,
            "center_y_px": self.center_y_px,
            "radius_px": self.radius_px,
            "ellipse_center_x_px": self.ellipse.center_x_px,
            "ellipse_center_y_px": self.ellipse.center_y_px,
            "ellipse_semi_major_px": self.ellipse.semi_major_px,
            "ellipse_semi_minor_px": self.ellipse.semi_minor_px,
            "ellipse_angle_deg": self.ellipse.angle_deg,
            "conic_px": self.conic.tolist(),
            "r_cam_km": self.r_cam_km.tolist(),
            "position_km": self.position_km.tolist(),
            "attitude_mrp": self.attitude_mrp.tolist(),
            "dcm_cn": self.dcm_cn.tolist(),
            "sun_direction_cam": self.sun_direction_cam.tolist(),
            "sun_direction_inertial": self.sun_direction_inertial.tolist(),
            "sun_distance_au": self.sun_distance_au,
            "range_km": self.range_km,
            "phase_deg": self.phase_deg,
            "lit_limb_fraction": self.lit_limb_fraction,
            "lit_disk_visible": self.lit_disk_visible,
            "in_shadow": self.in_shadow,
            "disk_in_frame": self.disk_in_frame,
            "center_in_frame": self.center_in_frame,
            "valid": self.valid,
        }
        d.update(self.extra)
        return d


def _inside_frame(xy: np.ndarray, intr: Intrinsics) -> np.ndarray:
    return (
        (xy[:, 0] >= -0.5) & (xy[:, 0] <= intr.width_px - 0.5) & (xy[:, 1] >= -0.5) & (xy[:, 1] <= intr.height_px - 0.5)
    )


def compute_labels(
    intr: Intrinsics,
    pose: Pose,
    dcm_bn: np.ndarray,
    sun_direction_inertial: np.ndarray,
    sun_distance_au: float,
    radii_km=MARS_RADII_KM,
    cad_radius_km: float = MARS_EQUATORIAL_RADIUS_KM,
) -> Labels:
    """All truth labels of an image taken with ``intr`` from ``pose``, Mars oriented by ``dcm_bn``."""
    radii = np.asarray(radii_km, dtype=float)
    s_n = np.asarray(sun_direction_inertial, dtype=float)
    s_n = s_n / np.linalg.norm(s_n)
    p_n = np.asarray(pose.position_km, dtype=float)
    c_cn = pose.dcm_cn
    r_cam = -c_cn @ p_n  # Mars' centre in frame C
    range_km = float(np.linalg.norm(p_n))

    # Basilisk CAD circle (spherical Mars, centre = projected direction of the centre).
    in_front_of_camera = bool(r_cam[2] > 0)
    if in_front_of_camera:
        cx, cy = intr.project(r_cam)
        radius_px = float(intr.fx_px * np.tan(np.arcsin(min(cad_radius_km / range_km, 1.0))))
    else:
        cx, cy, radius_px = np.nan, np.nan, np.nan

    # Exact limb conic of the ellipsoid.
    c_cb = c_cn @ dcm_bn.T
    a_cam = c_cb @ np.diag(1.0 / radii**2) @ c_cb.T
    m = limb_cone_matrix(r_cam, a_cam)
    k_inv = np.linalg.inv(intr.k)
    conic = k_inv.T @ m @ k_inv
    conic = conic / np.max(np.abs(conic))
    # Sign: negative inside the disk (at the projected centre).
    ellipse = Ellipse(np.nan, np.nan, np.nan, np.nan, np.nan)
    if in_front_of_camera:
        u0 = np.array([cx, cy, 1.0])
        if u0 @ conic @ u0 > 0:
            conic = -conic
        try:
            ellipse = conic_to_ellipse(conic)
        except (ValueError, np.linalg.LinAlgError):
            pass  # a hyperbola: Mars so close that its limb is no ellipse in the image
    else:
        conic = np.full((3, 3), np.nan)

    # Limb curve, lighting and visibility in frame B.
    p_b = dcm_bn @ p_n
    s_b = dcm_bn @ s_n
    limb_b = limb_points_body(p_b, radii)
    limb_cam = (limb_b - p_b) @ c_cb.T
    in_front = limb_cam[:, 2] > 0
    xy = np.full((len(limb_b), 2), np.nan)
    xy[in_front] = intr.project(limb_cam[in_front])
    lit = ellipsoid_normals(limb_b, radii) @ s_b > 0
    seg = np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1)  # image arc length per limb sample
    seg = np.where(np.isfinite(seg), seg, 0.0)
    lit_limb_fraction = float(np.sum(seg * lit) / np.sum(seg)) if np.sum(seg) > 0 else float(np.mean(lit))

    # Sub-solar point (normal along the Sun): visible from the camera?
    q_inv = np.diag(radii**2)
    x_ss = q_inv @ s_b / np.sqrt(s_b @ q_inv @ s_b)
    subsolar_visible = bool(ellipsoid_normals(x_ss, radii) @ (p_b - x_ss) > 0)
    lit_disk_visible = bool(np.any(lit) or subsolar_visible)
    in_shadow = bool(np.isfinite(ray_ellipsoid(p_b, s_b, radii)))
    if in_shadow:
        lit_disk_visible = False

    limb_inside = in_front & _inside_frame(np.nan_to_num(xy, nan=-1e9), intr)
    if np.all(limb_inside):
        disk_in_frame = "full"
    elif np.any(limb_inside):
        disk_in_frame = "partial"
    else:
        corners = np.array(
            [
                [-0.5, -0.5],
                [intr.width_px - 0.5, -0.5],
                [-0.5, intr.height_px - 0.5],
                [intr.width_px - 0.5, intr.height_px - 0.5],
            ]
        )
        rays_c = intr.rays(corners[:, 0], corners[:, 1])
        hits = np.isfinite(ray_ellipsoid(p_b, rays_c @ c_cb, radii))
        disk_in_frame = "partial" if np.all(hits) else "none"
    center_in_frame = bool(r_cam[2] > 0 and _inside_frame(np.array([[cx, cy]]), intr)[0])
    phase_deg = float(np.degrees(np.arccos(np.clip(s_n @ (p_n / range_km), -1.0, 1.0))))
    return Labels(
        center_x_px=float(cx),
        center_y_px=float(cy),
        radius_px=radius_px,
        ellipse=ellipse,
        conic=conic,
        r_cam_km=r_cam,
        position_km=p_n,
        attitude_mrp=mrp_from_dcm(c_cn),
        dcm_cn=c_cn,
        sun_direction_cam=c_cn @ s_n,
        sun_direction_inertial=s_n,
        sun_distance_au=float(sun_distance_au),
        range_km=range_km,
        phase_deg=phase_deg,
        lit_limb_fraction=lit_limb_fraction,
        lit_disk_visible=lit_disk_visible,
        in_shadow=in_shadow,
        disk_in_frame=disk_in_frame,
        center_in_frame=center_in_frame,
        valid=bool(lit_disk_visible and disk_in_frame != "none"),
    )


def topography_limb_deviation(
    intr: Intrinsics,
    pose: Pose,
    dcm_bn: np.ndarray,
    dem_m: np.ndarray,
    radii_km=MARS_RADII_KM,
    n_limb: int = 720,
    max_angle_deg: float = 7.0,
) -> dict:
    """How far relief moves the limb from the reference ellipsoid's, in pixels (positive outwards).

    For each point ``X`` of the reference limb, surface points across the limb in the plane of the line of sight,
    ``Y(delta) = |X| (cos delta x + sin delta t)`` (``t`` along the sight line, so ``delta > 0`` lies beyond the
    limb), stick out of the tangent line of sight by ``(|X| + h(Y)) cos delta - |X|`` km, with ``h`` the DEM's
    relief above the reference ellipsoid; the limb of the real surface is the largest of these, and a pixel offset
    follows from the distance to ``X``. Reported over the limb points inside the frame: ``max_abs_px``,
    ``max_out_px``, ``max_in_px`` (most inward, negative) and ``mean_px``.
    """
    from marsopnav.scenes.shape import planetocentric_lonlat_deg
    from marsopnav.scenes.topography import surface_radius_km

    radii = np.asarray(radii_km, dtype=float)
    p_b = dcm_bn @ np.asarray(pose.position_km, dtype=float)
    limb = limb_points_body(p_b, radii, n_limb)
    c_cb = pose.dcm_cn @ dcm_bn.T
    cam = (limb - p_b) @ c_cb.T
    front = cam[:, 2] > 0
    xy = np.full((n_limb, 2), -1e9)
    xy[front] = intr.project(cam[front])
    inside = front & _inside_frame(xy, intr)
    if not np.any(inside):
        nan = float("nan")
        return {"max_abs_px": nan, "max_out_px": nan, "max_in_px": nan, "mean_px": nan}
    limb, cam = limb[inside], cam[inside]
    dist = np.linalg.norm(cam, axis=1)
    r_x = np.linalg.norm(limb, axis=1)
    x_hat = limb / r_x[:, None]
    u = (limb - p_b) / dist[:, None]
    t = u - np.sum(u * x_hat, axis=1, keepdims=True) * x_hat
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    delta = np.radians(np.linspace(-max_angle_deg, max_angle_deg, 141))
    dirs = np.cos(delta)[None, :, None] * x_hat[:, None, :] + np.sin(delta)[None, :, None] * t[:, None, :]
    lon, lat = planetocentric_lonlat_deg(dirs)
    r_ref = 1.0 / np.sqrt(np.sum(np.square(dirs / radii), axis=-1))
    relief_km = surface_radius_km(dem_m, lon, lat) - r_ref
    excess_km = (r_x[:, None] + relief_km) * np.cos(delta)[None, :] - r_x[:, None]
    dev_px = np.max(excess_km, axis=1) * intr.fx_px / dist
    return {
        "max_abs_px": float(np.max(np.abs(dev_px))),
        "max_out_px": float(np.max(dev_px)),
        "max_in_px": float(np.min(dev_px)),
        "mean_px": float(np.mean(dev_px)),
    }
