"""Horizon-based optical navigation: sub-pixel lit-limb points, RANSAC, and Christian's non-iterative solution.

Frames and pixels: :mod:`marsopnav.scenes.frames` (frame C: +z boresight, +x right, +y down; pixel centres at
integer coordinates, ``image[row, column]``); Mars' body frame P is the IAU frame B. Lengths in km, pixels in px.

1. Limb points (:func:`lit_limb_points`). The image is smoothed with a Gaussian of ``smoothing_sigma_px``; the disk
   is the largest connected component above ``threshold_fraction`` of Otsu's threshold (Otsu alone cuts the dim
   lit limb near the terminator off a linear image) (isolated hot pixels and cosmic-ray hits fall away); its
   boundary pixels are candidates. A candidate's outward normal ``m`` is minus the image gradient; its surface
   normal at the limb is ``K^-1 (m, 0)`` made perpendicular to the line of sight, and the candidate is kept only
   where that normal faces the Sun (``n . s_C > min(sun_margin, sun_margin_fraction sin(phase))``,
   ``s_C = [CN] s_N`` from the ephemeris and the
   star tracker's attitude): the terminator, whose normals face away from the Sun, is rejected. Each point is moved
   to the sub-pixel maximum of the intensity slope along ``m`` (parabola through the three samples around the
   largest drop of a profile sampled every ``profile_step_px``).
2. Position (:func:`horizon_position`; Christian and Robinson, "Noniterative Horizon-Based Optical Navigation by
   Cholesky Factorization", JGCD 39(12), 2016; Christian, "A Tutorial on Horizon-Based Optical Navigation and
   Attitude Determination With Space Imaging Systems", IEEE Access 9, 2021, section V). With
   ``D = diag(1/a, 1/b, 1/c)`` (IAU radii) and ``B = D [PC]``, each line of sight ``x_i = K^-1 (u_i, v_i, 1)``
   becomes ``s_i = B x_i / |B x_i|``; in that space the planet is the unit sphere and every horizon ray satisfies
   ``s_i^T n = 1`` with ``n = r' / sqrt(r'^T r' - 1)``, ``r' = B r_C``. ``n`` is the (weighted) least-squares
   solution of ``H n = 1``; then ``r' = n / sqrt(n^T n - 1)`` and ``r_C = B^-1 r'`` (Mars' centre from the camera).
3. Covariance (Christian 2021, eqs. of section V.C, first order): a pixel error ``sigma`` on point ``i`` moves
   ``y_i = s_i^T n`` by ``sigma_i = sigma |(J_i^T n)_{x, y}|`` with ``J_i = (I - s_i s_i^T) B K^-1 / |B x_i|``;
   ``P_n = sigma^2 (H^T W H)^-1``, ``W = diag(1 / sigma_i^2)`` (sigma_i at 1 px);
   ``dr'/dn = (I - n n^T / (n^T n - 1)) / sqrt(n^T n - 1)``; ``P_C = B^-1 (dr'/dn) P_n (dr'/dn)^T B^-T``.
   ``sigma`` is the RMS of the fit's normalised residuals (floored at ``edge_sigma_floor_px``), multiplied by
   ``sqrt(correlation_px)`` because about that many neighbouring points share their error: the smoothing (about
   2 px) and the albedo features along the limb; the default 8 is the order that ``nav.evaluate.calibrate_limb``
   measures on rendered frames (12 on the paper's Basilisk frames).
   A limb offset common to all points (photometry near the limb, the PSF, the sensor's encoding), of standard
   deviation ``radius_bias_sigma_px``, adds the rank-one term ``b^2 dr dr^T``, ``dr`` the change of the solution when
   every inlier moves 1 px outwards: with only the lit part of the limb this is a range error and a shift of the
   centre towards the Sun, as a lit-limb bias does (the fit statistics return it as
   ``offset_sensitivity_km_per_px``; the filter's error model, :mod:`marsopnav.nav.errormodel`, carries the
   slowly varying offsets as states).
   ``edge_offset_px`` moves every point inwards by a calibrated amount: the detector's offset for one camera and
   encoding, measured on rendered frames of known truth (:func:`limb_offsets_px`, ``bench/nav.py``), never on the
   sequence being evaluated. The paper's 8-bit Basilisk frames (sRGB-encoded, noise and box blur added after the
   encoding) put the slope maximum about 0.2 px outside the limb.
4. Robustness: RANSAC (Fischler and Bolles 1981) over minimal sets of ``ransac_sample`` points, inliers within
   ``ransac_threshold_px`` of the fitted horizon; the final fit uses the largest inlier set.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import map_coordinates

from marsopnav.scenes.constants import MARS_RADII_KM

from .hough import NavOptionsError, to_gray8
from .measurement import CameraModel, Measurement, position_to_circle


@dataclass(frozen=True)
class LimbOptions:
    """Settings of the limb method (see the module docstring for what each does)."""

    smoothing_sigma_px: float = 0.7
    profile_half_length_px: float = 4.0
    profile_step_px: float = 0.25
    sun_margin: float = 0.2
    threshold_fraction: float = 0.3
    sun_margin_fraction: float = 0.5
    border_px: int = 3
    min_points: int = 20
    ransac_iterations: int = 60
    ransac_sample: int = 5
    ransac_threshold_px: float = 1.0
    edge_sigma_floor_px: float = 0.05
    correlation_px: float = 8.0
    radius_bias_sigma_px: float = 0.1
    srgb_uint8: bool = False
    edge_offset_px: float = 0.0
    seed: int = 0

    def check(self) -> LimbOptions:
        if self.radius_bias_sigma_px < 0:
            raise NavOptionsError(f"LimbOptions.radius_bias_sigma_px = {self.radius_bias_sigma_px} must be >= 0")
        for key in (
            "smoothing_sigma_px",
            "profile_half_length_px",
            "profile_step_px",
            "ransac_threshold_px",
            "edge_sigma_floor_px",
            "correlation_px",
            "threshold_fraction",
        ):
            if not getattr(self, key) > 0:
                raise NavOptionsError(f"LimbOptions.{key} = {getattr(self, key)} must be positive")
        if self.ransac_sample < 3 or self.min_points < self.ransac_sample or self.ransac_iterations < 1:
            raise NavOptionsError(
                "LimbOptions: ransac_sample >= 3, min_points >= ransac_sample, ransac_iterations >= 1"
            )
        if not -1.0 < self.sun_margin < 1.0:
            raise NavOptionsError(f"LimbOptions.sun_margin = {self.sun_margin} must lie in (-1, 1)")
        return self


class LimbFailure(Exception):
    """The image gave too few lit-limb points or no valid horizon fit (a measurement outage, not a user error)."""


def _srgb_to_linear(v: np.ndarray) -> np.ndarray:
    """Inverse of the sRGB transfer function (IEC 61966-2-1) on values in [0, 1]."""
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def _float_image(image: np.ndarray, srgb_uint8: bool) -> np.ndarray:
    """A float image ``(H, W)``, colour averaged; with ``srgb_uint8`` an 8-bit image is decoded from sRGB to linear
    intensity (right for a clean sRGB render; the paper's Basilisk frames blur after encoding, and decoding them
    moves the edge 0.7 px inwards, so it is off by default)."""
    img = np.asarray(image)
    out = img.astype(np.float64)
    if img.dtype == np.uint8 and srgb_uint8:
        out = 255.0 * _srgb_to_linear(out / 255.0)
    if out.ndim == 3:
        out = out.mean(axis=2)
    return out


def lit_limb_points(
    image: np.ndarray, camera: CameraModel, sun_direction_cam: np.ndarray, options: LimbOptions = LimbOptions()
) -> np.ndarray:
    """Sub-pixel lit-limb points ``(N, 2)`` (x, y px) of ``image`` ``(H, W)``; step 1 of the module docstring."""
    options.check()
    smooth = cv2.GaussianBlur(_float_image(image, options.srgb_uint8), (0, 0), options.smoothing_sigma_px)
    gray8 = to_gray8(smooth)
    level, _ = cv2.threshold(gray8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    mask = (gray8 > options.threshold_fraction * level).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if count < 2:
        return np.zeros((0, 2))
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    disk = (labels == biggest).astype(np.uint8)
    boundary = disk & (1 - cv2.erode(disk, np.ones((3, 3), np.uint8)))
    h, w = disk.shape
    b = options.border_px
    boundary[:b, :] = 0
    boundary[-b:, :] = 0
    boundary[:, :b] = 0
    boundary[:, -b:] = 0
    rows, cols = np.nonzero(boundary)
    if len(rows) == 0:
        return np.zeros((0, 2))
    gx = cv2.Sobel(smooth, cv2.CV_64F, 1, 0, ksize=3)[rows, cols]
    gy = cv2.Sobel(smooth, cv2.CV_64F, 0, 1, ksize=3)[rows, cols]
    gn = np.hypot(gx, gy)
    ok = gn > 0
    rows, cols, m = rows[ok], cols[ok], -np.column_stack([gx[ok], gy[ok]]) / gn[ok, None]
    # Surface normal at the limb: the image's outward direction, made perpendicular to the line of sight.
    k_inv = np.linalg.inv(camera.k)
    los = np.column_stack([cols, rows, np.ones(len(rows))]) @ k_inv.T
    los /= np.linalg.norm(los, axis=1, keepdims=True)
    e = np.column_stack([m, np.zeros(len(m))]) @ k_inv.T
    normal = e - np.sum(e * los, axis=1, keepdims=True) * los
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    s = np.asarray(sun_direction_cam, dtype=float)
    s = s / np.linalg.norm(s)
    # n . s at the limb is at most the Sun's component across the line of sight (sin(phase)): near zero phase a
    # fixed margin would keep only a short arc, so the margin shrinks with it.
    sin_phase = float(np.linalg.norm(s - (s @ los.mean(axis=0)) * los.mean(axis=0)))
    lit = normal @ s > min(options.sun_margin, options.sun_margin_fraction * sin_phase)
    rows, cols, m = rows[lit], cols[lit], m[lit]
    if len(rows) == 0:
        return np.zeros((0, 2))
    t = np.arange(-options.profile_half_length_px, options.profile_half_length_px + 1e-9, options.profile_step_px)
    xs = cols[:, None] + t[None, :] * m[:, 0:1]
    ys = rows[:, None] + t[None, :] * m[:, 1:2]
    prof = map_coordinates(smooth, [ys.ravel(), xs.ravel()], order=1, mode="nearest").reshape(xs.shape)
    slope = -np.gradient(prof, options.profile_step_px, axis=1)  # intensity drop going outwards
    k = np.argmax(slope[:, 1:-1], axis=1) + 1
    idx = np.arange(len(k))
    y0, y1, y2 = slope[idx, k - 1], slope[idx, k], slope[idx, k + 1]
    denom = y0 - 2 * y1 + y2
    frac = np.where(np.abs(denom) > 1e-12, 0.5 * (y0 - y2) / np.where(denom == 0, 1, denom), 0.0)
    frac = np.clip(frac, -0.5, 0.5)
    t_star = t[k] + frac * options.profile_step_px
    good = (k > 1) & (k < len(t) - 2) & (y1 > 0)
    t_star = t_star - options.edge_offset_px
    pts = np.column_stack([cols + t_star * m[:, 0], rows + t_star * m[:, 1]])[good]
    inside = (pts[:, 0] > b) & (pts[:, 0] < w - 1 - b) & (pts[:, 1] > b) & (pts[:, 1] < h - 1 - b)
    return pts[inside]


def _scaled_rays(points_px: np.ndarray, camera: CameraModel, b_mat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit rays ``s_i`` in the scaled space and the norms ``|B x_i|``."""
    x = np.column_stack([points_px, np.ones(len(points_px))]) @ np.linalg.inv(camera.k).T
    sp = x @ b_mat.T
    norms = np.linalg.norm(sp, axis=1)
    return sp / norms[:, None], norms


def _sigma_per_px(
    n: np.ndarray, s: np.ndarray, norms: np.ndarray, b_mat: np.ndarray, camera: CameraModel
) -> np.ndarray:
    """``sigma_i`` of ``y_i = s_i^T n`` per pixel of image noise (module docstring, step 3)."""
    v = (n[None, :] - s * (s @ n)[:, None]) / norms[:, None]
    w = v @ b_mat @ np.linalg.inv(camera.k)
    return np.hypot(w[:, 0], w[:, 1])


def _solve_n(s: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    if weights is None:
        n, *_ = np.linalg.lstsq(s, np.ones(len(s)), rcond=None)
        return n
    sw = s * np.sqrt(weights)[:, None]
    n, *_ = np.linalg.lstsq(sw, np.sqrt(weights), rcond=None)
    return n


def horizon_position(
    points_px: np.ndarray,
    camera: CameraModel,
    dcm_pc: np.ndarray,
    radii_km=MARS_RADII_KM,
    options: LimbOptions = LimbOptions(),
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Mars' centre in frame C (km), its covariance (km^2) and fit statistics from horizon points ``(N, 2)`` px.

    ``dcm_pc`` maps frame-C components to Mars' body frame (``[BN] [CN]^T``). Steps 2-4 of the module docstring.
    Raises :class:`LimbFailure` when fewer than ``options.min_points`` points support a valid fit.
    """
    options.check()
    pts = np.asarray(points_px, dtype=float).reshape(-1, 2)
    if len(pts) < options.min_points:
        raise LimbFailure(f"{len(pts)} lit-limb points, fewer than {options.min_points}")
    b_mat = np.diag(1.0 / np.asarray(radii_km, dtype=float)) @ np.asarray(dcm_pc, dtype=float)
    s, norms = _scaled_rays(pts, camera, b_mat)
    rng = np.random.default_rng(options.seed)
    best = None
    for _ in range(options.ransac_iterations):
        pick = rng.choice(len(s), options.ransac_sample, replace=False)
        n = _solve_n(s[pick])
        if not n @ n > 1.0:
            continue
        res_px = np.abs(s @ n - 1.0) / _sigma_per_px(n, s, norms, b_mat, camera)
        inliers = res_px < options.ransac_threshold_px
        if best is None or inliers.sum() > best.sum():
            best = inliers
    if best is None or best.sum() < options.min_points:
        raise LimbFailure("no horizon fit gathered enough inliers")
    inl = best
    n = _solve_n(s[inl])
    for _ in range(2):  # re-weight and re-select with the refined fit
        sig = _sigma_per_px(n, s, norms, b_mat, camera)
        res_px = (s @ n - 1.0) / sig
        inl = np.abs(res_px) < options.ransac_threshold_px
        if inl.sum() < options.min_points:
            raise LimbFailure("the refined horizon fit kept too few inliers")
        n = _solve_n(s[inl], 1.0 / sig[inl] ** 2)
    if not n @ n > 1.0:
        raise LimbFailure("the horizon fit put the camera inside Mars")
    sig = _sigma_per_px(n, s[inl], norms[inl], b_mat, camera)
    res_px = (s[inl] @ n - 1.0) / sig
    dof = max(int(inl.sum()) - 3, 1)
    edge_sigma_px = max(float(np.sqrt(np.sum(res_px**2) / dof)), options.edge_sigma_floor_px)
    hw = s[inl] / sig[:, None]
    cov_n = (edge_sigma_px**2 * options.correlation_px) * np.linalg.inv(hw.T @ hw)
    q = n @ n - 1.0
    r_scaled = n / np.sqrt(q)
    jac = (np.eye(3) - np.outer(n, n) / q) / np.sqrt(q)
    b_inv = np.linalg.inv(b_mat)
    r_cam = b_inv @ r_scaled
    cov = b_inv @ jac @ cov_n @ jac.T @ b_inv.T
    # A limb offset shared by all points: move every inlier 1 px outwards (away from the fitted centre) and refit
    # with the same weights; the change is the solution's sensitivity to the offset, km per px (frame C).
    outward = pts[inl] - camera.project(r_cam)
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    s_shift, _ = _scaled_rays(pts[inl] + outward, camera, b_mat)
    n_shift = _solve_n(s_shift, 1.0 / sig**2)
    dr = b_inv @ (n_shift / np.sqrt(n_shift @ n_shift - 1.0)) - r_cam if n_shift @ n_shift > 1.0 else np.zeros(3)
    cov = cov + options.radius_bias_sigma_px**2 * np.outer(dr, dr)
    stats = {
        "points": int(len(pts)),
        "inliers": int(inl.sum()),
        "edge_sigma_px": edge_sigma_px,
        "offset_sensitivity_km_per_px": dr.tolist(),
    }
    return r_cam, 0.5 * (cov + cov.T), stats


def limb_offsets_px(
    points_px: np.ndarray,
    camera: CameraModel,
    r_cam_true_km: np.ndarray,
    dcm_pc_true: np.ndarray,
    radii_km=MARS_RADII_KM,
) -> np.ndarray:
    """Signed distance (px, positive outwards, first order) of each point ``(N, 2)`` from the true limb of Mars at
    ``r_cam_true_km`` (frame C), with frame C -> B by ``dcm_pc_true``: ``-(s_i^T n - 1) / sigma_i`` (module
    docstring, steps 2-3; a ray that misses the ellipsoid has ``s_i^T n < 1``)."""
    b_mat = np.diag(1.0 / np.asarray(radii_km, dtype=float)) @ np.asarray(dcm_pc_true, dtype=float)
    r_scaled = b_mat @ np.asarray(r_cam_true_km, dtype=float)
    n = r_scaled / np.sqrt(r_scaled @ r_scaled - 1.0)
    s, norms = _scaled_rays(np.asarray(points_px, dtype=float).reshape(-1, 2), camera, b_mat)
    return -(s @ n - 1.0) / _sigma_per_px(n, s, norms, b_mat, camera)


def limb_measurement(
    image: np.ndarray,
    camera: CameraModel,
    dcm_cn: np.ndarray,
    dcm_bn: np.ndarray,
    sun_direction_inertial: np.ndarray,
    options: LimbOptions = LimbOptions(),
    radii_km=MARS_RADII_KM,
) -> Measurement:
    """The limb method on one image: Mars' centre in frame C with its covariance (:class:`Measurement`).

    ``dcm_cn``: the star tracker's attitude; ``dcm_bn``: Mars' IAU orientation at the image's epoch;
    ``sun_direction_inertial``: unit vector towards the Sun (frame N, from the ephemeris).
    Raises :class:`LimbFailure` when the image holds no usable lit limb.
    """
    c_cn = np.asarray(dcm_cn, dtype=float)
    sun_cam = c_cn @ np.asarray(sun_direction_inertial, dtype=float)
    pts = lit_limb_points(image, camera, sun_cam, options)
    r_cam, cov, stats = horizon_position(pts, camera, np.asarray(dcm_bn, dtype=float) @ c_cn.T, radii_km, options)
    return Measurement(
        "limb",
        r_cam,
        cov,
        position_to_circle(r_cam, camera),
        stats,
    )
