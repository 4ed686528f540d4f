"""An image measurement of Mars and its conversion to the spacecraft's position with a covariance.

Frames and pixels follow :mod:`marsopnav.scenes.frames`: ``r_cam_km`` is Mars' centre seen from the camera, in
frame C (km); the spacecraft position in frame N is ``r_N = -[CN]^T r_C`` with ``[CN]`` the attitude the star
tracker reports. Pixel centres sit at integer coordinates and the principal point at ``(cx, cy)`` (default
``((W - 1) / 2, (H - 1) / 2)``).

CAD circle -> position (the pixel-line relation of Basilisk's ``pixelLineConverter``, spherical Mars of radius R):
the direction to the centre is ``d = u / |u|``, ``u = ((x - cx) / fx, (y - cy) / fy, 1)``; the apparent radius
``rho`` px gives ``t = rho / fx = tan(theta)`` (theta the angular radius) and the range
``|r| = R / sin(atan t) = R sqrt(1 + t^2) / t``. The covariance is propagated through the exact Jacobian
(Basilisk maps each axis by one scalar instead):
``dr/dx = |r| (I - d d^T) / |u| e_x / fx``, ``dr/dy = |r| (I - d d^T) / |u| e_y / fy``,
``dr/drho = -R / (t^2 sqrt(1 + t^2)) d / fx``.
Attitude knowledge noise (a small rotation error ``dtheta`` of standard deviation ``sigma`` per axis) adds
``[r_C x] sigma^2 [r_C x]^T`` in frame C before the rotation to frame N.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from marsopnav.scenes.constants import MARS_EQUATORIAL_RADIUS_KM
from marsopnav.scenes.frames import skew


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics in px (frame C, pixel centres at integers): ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    width_px: int
    height_px: int

    @property
    def k(self) -> np.ndarray:
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(..., 2)`` of frame-C points ``(..., 3)`` with ``Z > 0``."""
        p = np.asarray(p_cam, dtype=float)
        return np.stack(
            [self.fx_px * p[..., 0] / p[..., 2] + self.cx_px, self.fy_px * p[..., 1] / p[..., 2] + self.cy_px], axis=-1
        )


@dataclass
class Measurement:
    """One image's measurement: Mars' centre in frame C with its covariance, and the CAD circle it implies.

    ``circle_px`` is ``(center_x_px, center_y_px, radius_px)`` in Basilisk's CAD definition.
    """

    method: str
    r_cam_km: np.ndarray
    cov_cam_km2: np.ndarray
    circle_px: np.ndarray
    info: dict = field(default_factory=dict)


def circle_to_position(
    circle_px, cov_circle_px2, camera: CameraModel, radius_km: float = MARS_EQUATORIAL_RADIUS_KM
) -> tuple[np.ndarray, np.ndarray]:
    """Mars' centre in frame C (km, ``(3,)``) and its covariance (km^2, ``(3, 3)``) from a CAD circle.

    ``circle_px = (x, y, rho)`` and its ``(3, 3)`` covariance in px^2. Equations: module docstring.
    """
    r, cov, _ = circle_to_position_jacobian(circle_px, cov_circle_px2, camera, radius_km)
    return r, cov


def circle_to_position_jacobian(
    circle_px, cov_circle_px2, camera: CameraModel, radius_km: float = MARS_EQUATORIAL_RADIUS_KM
):
    """:func:`circle_to_position` and its Jacobian ``d r / d (x, y, rho)`` (km per px, ``(3, 3)``)."""
    x, y, rho = (float(v) for v in circle_px)
    if not rho > 0:
        raise ValueError(f"the circle's radius must be positive, got {rho} px")
    u = np.array([(x - camera.cx_px) / camera.fx_px, (y - camera.cy_px) / camera.fy_px, 1.0])
    un = np.linalg.norm(u)
    d = u / un
    t = rho / camera.fx_px
    range_km = radius_km * np.sqrt(1.0 + t * t) / t
    proj = (np.eye(3) - np.outer(d, d)) / un
    jac = np.column_stack(
        [
            range_km * proj[:, 0] / camera.fx_px,
            range_km * proj[:, 1] / camera.fy_px,
            -radius_km / (t * t * np.sqrt(1.0 + t * t)) * d / camera.fx_px,
        ]
    )
    cov = jac @ np.asarray(cov_circle_px2, dtype=float) @ jac.T
    return range_km * d, 0.5 * (cov + cov.T), jac


def basilisk_pixel_line_covariance(
    circle_px, circle_variance_px2: float, camera: CameraModel, radius_km: float = MARS_EQUATORIAL_RADIUS_KM
) -> np.ndarray:
    """The frame-C covariance (km^2) Basilisk's ``pixelLineConverter`` gives a circle with per-axis variance
    ``circle_variance_px2`` (its ``houghCircles`` uncertainty): ``M U M`` with ``U = variance I`` and the diagonal
    map ``M = diag(|r| X, |r| Y, d|r|/drho)``, ``X = 1 / fx``, ``Y = 1 / fy``,
    ``d|r|/drho = R (X / sqrt(1 + (rho X)^2) - sqrt(1 + (rho X)^2) / (X rho^2))``: each pixel axis mapped onto one
    camera axis (the range onto the boresight), not along the line of sight as :func:`circle_to_position` does."""
    rho = float(circle_px[2])
    x, y = 1.0 / camera.fx_px, 1.0 / camera.fy_px
    range_km = radius_km / np.sin(np.arctan(x * rho))
    root = np.sqrt(1.0 + (rho * x) ** 2)
    m = np.diag([range_km * x, range_km * y, radius_km * (x / root - root / (x * rho * rho))])
    return m @ (float(circle_variance_px2) * np.eye(3)) @ m


def position_to_circle(
    r_cam_km: np.ndarray, camera: CameraModel, radius_km: float = MARS_EQUATORIAL_RADIUS_KM
) -> np.ndarray:
    """The CAD circle ``(x, y, rho)`` px of Mars' centre at ``r_cam_km`` (frame C): the inverse of
    :func:`circle_to_position` (``rho = fx tan(asin(R / |r|))``, as :mod:`marsopnav.renderer.labels` defines it)."""
    r = np.asarray(r_cam_km, dtype=float)
    xy = camera.project(r)
    rho = camera.fx_px * np.tan(np.arcsin(min(radius_km / np.linalg.norm(r), 1.0)))
    return np.array([xy[0], xy[1], rho])


def to_inertial(
    r_cam_km: np.ndarray, cov_cam_km2: np.ndarray, dcm_cn: np.ndarray, attitude_sigma_rad: float
) -> tuple[np.ndarray, np.ndarray]:
    """Spacecraft position in frame N (km) and its covariance (km^2) from Mars' centre in frame C.

    ``r_N = -[CN]^T r_C``; ``P_N = [CN]^T (P_C + [r_C x] sigma^2 [r_C x]^T) [CN]`` (module docstring).
    """
    c = np.asarray(dcm_cn, dtype=float)
    r = np.asarray(r_cam_km, dtype=float)
    rx = skew(r)
    cov_c = np.asarray(cov_cam_km2, dtype=float) + attitude_sigma_rad**2 * rx @ rx.T
    cov_n = c.T @ cov_c @ c
    return -c.T @ r, 0.5 * (cov_n + cov_n.T)
