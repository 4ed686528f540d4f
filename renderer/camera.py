"""The pinhole camera: intrinsics, pose, projection and per-pixel radiometric geometry.

Conventions (frames C and N, pixel centres at integer coordinates) are those of
:mod:`marsopnav.scenes.frames`. Focal lengths ``fx``, ``fy`` are in pixels; the pixel pitch in mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics. ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` maps camera-frame directions to pixels."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    pixel_pitch_mm: float

    @property
    def focal_length_mm(self) -> float:
        """Focal length, mm."""
        return self.fx_px * self.pixel_pitch_mm

    @property
    def k(self) -> np.ndarray:
        """The 3 x 3 camera matrix."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def fov_x_deg(self) -> float:
        """Full horizontal field of view (edge to edge) for a centred principal point, degrees."""
        return float(np.degrees(2 * np.arctan(self.width_px / (2 * self.fx_px))))

    @classmethod
    def from_fov(
        cls,
        resolution_px,
        sensor_size_mm,
        fov_deg: float | None = None,
        focal_length_mm: float | None = None,
        principal_point_px=None,
    ) -> Intrinsics:
        """Intrinsics from the resolution, sensor size and either the horizontal FOV or the focal length.

        The FOV is edge to edge along x: ``f = (sensor_width / 2) / tan(fov / 2)`` (Basilisk's definition).
        Pixels must be square.
        """
        w, h = int(resolution_px[0]), int(resolution_px[1])
        pitch_x = sensor_size_mm[0] / w
        pitch_y = sensor_size_mm[1] / h
        if not np.isclose(pitch_x, pitch_y, rtol=1e-6):
            raise ValueError(f"pixels must be square: pitch {pitch_x:.6g} mm in x, {pitch_y:.6g} mm in y")
        if (fov_deg is None) == (focal_length_mm is None):
            raise ValueError("give exactly one of fov_deg and focal_length_mm")
        if focal_length_mm is None:
            focal_length_mm = 0.5 * sensor_size_mm[0] / np.tan(np.radians(fov_deg) / 2)
        f_px = focal_length_mm / pitch_x
        cx, cy = ((w - 1) / 2.0, (h - 1) / 2.0) if principal_point_px is None else principal_point_px
        return cls(w, h, float(f_px), float(f_px), float(cx), float(cy), float(pitch_x))

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(..., 2)`` of camera-frame points ``(..., 3)`` (``Z`` must be positive)."""
        p = np.asarray(p_cam, dtype=float)
        return np.stack(
            [self.fx_px * p[..., 0] / p[..., 2] + self.cx_px, self.fy_px * p[..., 1] / p[..., 2] + self.cy_px], axis=-1
        )

    def rays(self, x_px: np.ndarray, y_px: np.ndarray) -> np.ndarray:
        """Unit camera-frame directions through image points."""
        d = np.stack(
            [
                (np.asarray(x_px) - self.cx_px) / self.fx_px,
                (np.asarray(y_px) - self.cy_px) / self.fy_px,
                np.ones(np.broadcast(x_px, y_px).shape),
            ],
            axis=-1,
        )
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def pixel_solid_angle_sr(self) -> np.ndarray:
        """Exact solid angle of each pixel's square seen from the pinhole, ``(H, W)``, sr.

        For a rectangle ``[x1, x2] x [y1, y2]`` on the image plane at distance ``f`` (square pixels),
        ``Omega = F(x2, y2) - F(x1, y2) - F(x2, y1) + F(x1, y1)``
        with ``F(x, y) = atan(x y / (f sqrt(x^2 + y^2 + f^2)))``.
        """
        f = self.fx_px
        xe = np.arange(self.width_px + 1) - 0.5 - self.cx_px
        ye = np.arange(self.height_px + 1) - 0.5 - self.cy_px
        x, y = np.meshgrid(xe, ye)
        big_f = np.arctan(x * y / (f * np.sqrt(x * x + y * y + f * f)))
        return big_f[1:, 1:] - big_f[1:, :-1] - big_f[:-1, 1:] + big_f[:-1, :-1]

    def cos_off_axis(self) -> np.ndarray:
        """Cosine of the angle between each pixel centre's ray and the optical axis, ``(H, W)``."""
        x, y = np.meshgrid(np.arange(self.width_px) - self.cx_px, np.arange(self.height_px) - self.cy_px)
        return self.fx_px / np.sqrt(x * x + y * y + self.fx_px**2)


@dataclass(frozen=True)
class Pose:
    """Camera position in frame N (km) and attitude ``dcm_CN`` (N components -> C components)."""

    position_km: np.ndarray
    dcm_cn: np.ndarray

    def to_camera(self, p_inertial_km: np.ndarray) -> np.ndarray:
        """Camera-frame coordinates of inertial points."""
        return (np.asarray(p_inertial_km, dtype=float) - self.position_km) @ self.dcm_cn.T
