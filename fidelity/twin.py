"""The twin of a real frame: its geometry rebuilt from the image alone, rendered through the camera chain, refined.

Steps (:func:`fit_geometry`, then :func:`marsopnav.fidelity.report.make_twin`):

1. The Sun's position angle in the image from the disk's mean brightness gradient (it points from the terminator
   to the lit limb), then the lit-limb points of the navigation layer (:func:`marsopnav.nav.limb.lit_limb_points`,
   terminator rejected with that direction) and Mars' centre in frame C by its horizon method
   (:func:`marsopnav.nav.limb.horizon_position`, on a sphere of the mean radius while the attitude is unknown).
2. A coarse grid over the phase angle and the camera's azimuth about the Sun line
   (:class:`marsopnav.fidelity.forward.Geometry`), each scored by the fast model's pixel residual with gain and sky
   solved linearly: the terminator fixes the phase. Then the azimuth alone, scored by the normalised
   cross-correlation of the band-pass detail (:func:`marsopnav.fidelity.measure.band_pass`): the albedo features
   fix it, where the shading cannot.
3. Least squares on the pixels (sub-sampled frame) of the fast model over the rest of the pose (phase, Sun angle,
   azimuth), gain, sky level, PSF sigma and radial vignetting, Mars' centre held at the limb's; standard
   deviations from the Jacobian at the solution scaled by the residual rms (they assume independent pixel
   residuals, which model errors are not: read them as lower bounds). The horizon fit is then repeated on the IAU
   ellipsoid with the fitted attitude, and its centre (and covariance) is the pose's.
4. The Mitsuba render of that pose through the camera preset: its PSF core sigma set so that its lit-limb 10-90 %
   width equals the real frame's (:func:`psf_for_edge_width`; the preset's halo, :class:`TwinPsf`, is kept as it
   is, so that the twin's halo is the preset's and is measured against the real frame's), its exposure and
   vignetting refined by least squares on the full frame with the sky tied to the frame's dark level
   (:func:`refine_camera`), then captured through the sensor (Bayer mosaic, noise, 8 bits) and demosaiced by the
   same path as the real frame.

Steps 1-3 run on a fast NumPy model of the same law and map with a Gaussian PSF (:mod:`marsopnav.fidelity.forward`,
a few ms a frame at 160 px against about 1 s for a Mitsuba render): the pose is refined on it, not by rendering in
the loop. Its errors (no halo, no twilight, the Gaussian core) are the model mismatch the pose's uncertainty
carries (README, sim-to-real).

The ephemeris gives the Sun's direction (frame N) at the epoch and the IAU model Mars' orientation; only the
camera's pose is unknown.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from marsopnav.nav.limb import LimbFailure, LimbOptions, horizon_position, lit_limb_points
from marsopnav.nav.measurement import CameraModel
from marsopnav.renderer.camera import Intrinsics, Pose
from marsopnav.scenes.constants import MARS_RADII_KM
from marsopnav.scenes.errors import UserInputError

from .forward import (
    ChainModel,
    Geometry,
    Surface,
    camera_image,
    gaussian_blur,
    pose_from_geometry,
    radial_vignetting,
    reflectance_image,
)
from .limb import Circle, LimbError, fit_circle
from .measure import band_pass, good_rows, lit_mask

#: Sphere radius for the first horizon fit, km, while the attitude (and so the ellipsoid's orientation) is unknown:
#: the mean of the equatorial and polar radii.
HORIZON_RADIUS_KM = 0.5 * (MARS_RADII_KM[0] + MARS_RADII_KM[2])

#: Band of the albedo detail that places the map (Gaussian sigmas, full-resolution px), and the margin kept from
#: the lit region's edge: on the real VMC frame the finer band (4-32 px) and the unmargined disk let the shading's
#: mismatch at the limb pick the north-south mirror of the true pose (measured; the south polar cap decides).
DETAIL_BAND_PX = (6.0, 48.0)

#: Initial extra vignetting at the frame's corner (a small fall-off, not 0: see :func:`fit_geometry`).
VIGNETTING_START = 0.02
DETAIL_MARGIN_PX = 16.0


@dataclass(frozen=True)
class TwinOptions:
    """Options of :func:`fit_geometry`: ``fit_width_px`` and ``grid_width_px`` (the frame is area-averaged to about
    this width for the least squares and for the coarse grid), ``supersample`` (sub-pixel rays per side in the fast
    model), ``phase_grid_deg`` and ``azimuth_step_deg`` (coarse grid), ``azimuth_fine_step_deg`` (the detail
    search), ``max_evaluations`` (least squares), ``psf_sigma_px`` (initial, full-resolution px), ``limb`` the
    navigation layer's limb options."""

    fit_width_px: int = 160
    grid_width_px: int = 80
    supersample: int = 2
    phase_grid_deg: tuple = tuple(range(10, 160, 10))
    azimuth_step_deg: float = 15.0
    azimuth_fine_step_deg: float = 3.0
    max_evaluations: int = 40
    psf_sigma_px: float = 2.0
    limb: LimbOptions = LimbOptions()

    def __post_init__(self):
        if self.fit_width_px < 16 or self.grid_width_px < 16 or self.supersample < 1:
            raise UserInputError(f"TwinOptions: fit/grid widths >= 16 px and supersample >= 1 ({self})")
        if not 0 < self.azimuth_step_deg <= 90 or not 0 < self.azimuth_fine_step_deg <= 30 or self.max_evaluations < 5:
            raise UserInputError(f"TwinOptions: azimuth steps in (0, 90] and (0, 30], max_evaluations >= 5 ({self})")


def downsample_intrinsics(intr: Intrinsics, factor: int) -> Intrinsics:
    """Intrinsics of the frame area-averaged over ``factor x factor`` pixels (pixel centres move accordingly)."""
    if factor == 1:
        return intr
    return Intrinsics(
        intr.width_px // factor,
        intr.height_px // factor,
        intr.fx_px / factor,
        intr.fy_px / factor,
        (intr.cx_px + 0.5) / factor - 0.5,
        (intr.cy_px + 0.5) / factor - 0.5,
        intr.pixel_pitch_mm * factor,
    )


def downsample_image(image: np.ndarray, factor: int) -> np.ndarray:
    """Area average over ``factor x factor`` blocks (trailing rows and columns that do not fill a block dropped)."""
    if factor == 1:
        return np.asarray(image, dtype=np.float64)
    h, w = image.shape[0] // factor, image.shape[1] // factor
    block = np.asarray(image[: h * factor, : w * factor], dtype=np.float64)
    return block.reshape(h, factor, w, factor).mean(axis=(1, 3))


def nav_camera(intr: Intrinsics) -> CameraModel:
    """The navigation layer's pinhole model of ``intr``."""
    return CameraModel(intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px, intr.width_px, intr.height_px)


@dataclass
class FitResult:
    """What :func:`fit_geometry` found: geometry and camera chain, their standard deviations (``sigma``), the pose,
    the lit-limb points ``(N, 2)`` and their circle, Mars' centre in C from the horizon method (on the ellipsoid,
    with the fitted attitude) and its covariance, and the fast model's residual rms (DN) at the fit's size."""

    geometry: Geometry
    camera: ChainModel
    sigma: dict
    pose: Pose
    limb_points_px: np.ndarray
    circle: Circle
    r_cam_limb_km: np.ndarray
    r_cam_limb_cov_km2: np.ndarray
    residual_rms_dn: float
    grid_best: list = field(default_factory=list)
    azimuth_scan: list = field(default_factory=list)
    sun_inertial: np.ndarray | None = None


_NAMES = (
    "r_cam_x_km",
    "r_cam_y_km",
    "r_cam_z_km",
    "phase_deg",
    "sun_angle_deg",
    "azimuth_deg",
    "gain_dn",
    "sky_dn",
    "psf_sigma_px",
    "vignetting",
)


def _linear_gain_sky(model: np.ndarray, data: np.ndarray, weight: np.ndarray) -> tuple[float, float, float]:
    """Least-squares ``data ~ g model + s`` over weighted pixels: ``(g, s, rms)``."""
    w = weight.ravel()
    a = np.stack([model.ravel(), np.ones(model.size)], axis=1) * w[:, None]
    sol, *_ = np.linalg.lstsq(a, data.ravel() * w, rcond=None)
    res = a @ sol - data.ravel() * w
    return float(sol[0]), float(sol[1]), float(np.sqrt(np.sum(res**2) / max(np.sum(w**2), 1)))


def sun_angle_from_gradient(image: np.ndarray, smoothing_px: float = 2.0, margin_px: int = 10) -> float:
    """Position angle (deg, +x towards +y) of the mean brightness gradient over the lit disk's interior (``margin_px``
    inside its boundary, so that the limb's own edge does not count): the direction from the terminator to the lit
    limb, the Sun's projected direction."""
    import cv2

    img = cv2.GaussianBlur(np.asarray(image, dtype=np.float64), (0, 0), smoothing_px)
    mask = lit_mask(img, 0.15).astype(np.uint8)
    inner = cv2.erode(mask, np.ones((2 * margin_px + 1, 2 * margin_px + 1), np.uint8)).astype(bool)
    if inner.sum() < 20:
        raise LimbError("no lit disk large enough to find the Sun's direction")
    gx = cv2.Sobel(img, cv2.CV_64F, 1, 0, ksize=3)[inner]
    gy = cv2.Sobel(img, cv2.CV_64F, 0, 1, ksize=3)[inner]
    return float(np.degrees(np.arctan2(gy.sum(), gx.sum())) % 360.0)


def limb_and_centre(
    image: np.ndarray, intr: Intrinsics, sun_cam: np.ndarray, dcm_pc: np.ndarray, radii_km, options: LimbOptions
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The navigation layer's lit-limb points ``(N, 2)``, Mars' centre in frame C (km) and its covariance."""
    cam = nav_camera(intr)
    pts = lit_limb_points(image, cam, sun_cam, options)
    try:
        r_cam, cov, _ = horizon_position(pts, cam, dcm_pc, radii_km, options)
    except LimbFailure as exc:
        raise LimbError(f"no lit limb found in the frame: {exc}") from None
    return pts, r_cam, cov


def fit_geometry(
    image_dn: np.ndarray, intr: Intrinsics, surface: Surface, options: TwinOptions = TwinOptions()
) -> FitResult:
    """Fit a frame's pose and camera chain with the fast forward model (module docstring, steps 1-3).

    ``image_dn`` ``(H, W)``: the frame's intensity (the mean of its demosaiced R, G, B), DN; ``intr`` its camera;
    ``surface`` the scene at the frame's epoch (``sun_inertial`` from the ephemeris).
    """
    from scipy.optimize import least_squares

    img = np.asarray(image_dn, dtype=np.float64)
    if img.shape != (intr.height_px, intr.width_px):
        raise UserInputError(
            f"the frame is {img.shape[1]} x {img.shape[0]} px, the camera {intr.width_px} x {intr.height_px}"
        )
    rows_ok = good_rows(img)
    clean = np.where(rows_ok[:, None], img, np.median(img))
    sun_angle = sun_angle_from_gradient(clean)
    a = np.radians(sun_angle)
    sphere = (HORIZON_RADIUS_KM,) * 3
    _, r_cam, _ = limb_and_centre(clean, intr, np.array([np.cos(a), np.sin(a), 0.0]), np.eye(3), sphere, options.limb)
    weight_full = np.broadcast_to(rows_ok[:, None], img.shape).astype(np.float64)

    def level(width):
        factor = max(1, int(round(intr.width_px / width)))
        return (
            factor,
            downsample_intrinsics(intr, factor),
            downsample_image(img, factor),
            (downsample_image(weight_full, factor) > 0.999).astype(float),
        )

    # 2. Coarse grid over phase and azimuth (the Sun's position angle from the gradient).
    gf, gi, gimg, gw = level(options.grid_width_px)
    sig = options.psf_sigma_px / gf
    scores = []
    for ph in options.phase_grid_deg:
        for az in np.arange(0.0, 360.0, options.azimuth_step_deg):
            geom = Geometry(tuple(r_cam), float(ph), sun_angle, float(az))
            refl = gaussian_blur(
                reflectance_image(gi, pose_from_geometry(geom, surface.sun_inertial), surface, options.supersample), sig
            )
            g, s, rms = _linear_gain_sky(refl, gimg, gw)
            scores.append((rms, float(ph), float(az), g, s))
    scores.sort()
    _, ph0, az0, g0, s0 = scores[0]

    ff, fi, fimg, fw = level(options.fit_width_px)

    def unpack(p):
        return Geometry.from_vector(p[:6]), ChainModel(float(p[6]), float(p[7]), float(p[8]), float(p[9]))

    def model_image(p):
        geom, cam = unpack(p)
        refl = reflectance_image(fi, pose_from_geometry(geom, surface.sun_inertial), surface, options.supersample)
        return camera_image(refl, fi, dataclasses.replace(cam, psf_sigma_px=cam.psf_sigma_px / ff))

    def residual(p):
        return ((model_image(p) - fimg) * fw).ravel()

    # Vignetting only darkens (>= 0): a brighter edge of the real frame is the scene's mismatch, not the lens's.
    lower = [-np.inf] * 3 + [0.5, -np.inf, -np.inf, 0.0, -np.inf, 0.05, 0.0]
    upper = [np.inf] * 3 + [179.5, np.inf, np.inf, np.inf, np.inf, 30.0, 0.95]
    x_scale = [5, 5, 20, 1, 1, 1, max(g0, 1e-6) * 0.05, 1, 0.2, 0.05]
    # No parameter starts at exactly 0: SciPy's finite-difference step is proportional to sign(x), so a parameter at
    # 0 would never move (measured with SciPy 1.17 for the vignetting).
    p = np.array(
        [*r_cam, ph0, sun_angle, az0, max(g0, 1e-6), s0 if s0 != 0 else 0.1, options.psf_sigma_px, VIGNETTING_START]
    )

    def solve(free):
        def residual_free(q):
            full = p.copy()
            full[free] = q
            return residual(full)

        sol = least_squares(
            residual_free,
            p[free],
            bounds=([lower[k] for k in free], [upper[k] for k in free]),
            x_scale=[x_scale[k] for k in free],
            diff_step=1e-4,
            max_nfev=options.max_evaluations,
        )
        p[free] = sol.x
        return sol

    # Mars' centre stays where the limb put it: the limb is the sharpest geometric evidence, while the pixel
    # residual also answers to what the model lacks (halo, twilight), which would drag the disk by pixels.
    # 3a. The shading alone (azimuth held), so that the detail search below sees the right disk.
    solve([3, 4, 6, 7, 8, 9])
    # 2b. The azimuth from the albedo detail.
    from scipy.ndimage import binary_erosion

    lit = (fimg > p[7] + 0.3 * (np.percentile(fimg, 99) - p[7])) & (fw > 0)
    low, high = DETAIL_BAND_PX[0] / ff, DETAIL_BAND_PX[1] / ff
    real_bp = band_pass(fimg, lit, low, high)
    # Away from the limb and the frame's edge, where the shading's own mismatch would dominate the detail.
    mask = binary_erosion(lit, iterations=max(1, int(round(DETAIL_MARGIN_PX / ff))))
    if mask.sum() < 50:
        mask = lit
    scan = []
    for az in np.arange(0.0, 360.0, options.azimuth_fine_step_deg):
        q = p.copy()
        q[5] = az
        m = band_pass(model_image(q), lit, low, high)
        x, y = real_bp[mask], m[mask]
        x, y = x - x.mean(), y - y.mean()
        scan.append((float(np.sum(x * y) / np.sqrt(np.sum(x * x) * np.sum(y * y) + 1e-300)), float(az)))
    p[5] = max(scan)[1]
    # 3b. Phase, Sun angle, azimuth and the chain together.
    free = [3, 4, 5, 6, 7, 8, 9]
    sol = solve(free)
    # The horizon fit again, on the ellipsoid now that the attitude is known; its centre is the pose's.
    pose = pose_from_geometry(Geometry.from_vector(p[:6]), surface.sun_inertial)
    dcm_pc = surface.dcm_bn @ pose.dcm_cn.T
    sun_cam = pose.dcm_cn @ np.asarray(surface.sun_inertial, dtype=float)
    pts, r_limb, cov_limb = limb_and_centre(clean, intr, sun_cam, dcm_pc, surface.radii_km, options.limb)
    p[:3] = r_limb
    rms = float(np.sqrt(np.mean(residual(p) ** 2) * fw.size / float(np.sum(fw))))
    sd = np.full(len(p), np.nan)
    sd[:3] = np.sqrt(np.diag(cov_limb))
    sd[free] = np.sqrt(np.clip(np.diag(np.linalg.pinv(sol.jac.T @ sol.jac)), 0, None)) * float(
        np.sqrt(2 * sol.cost / float(np.sum(fw)))
    )
    geom, cam = unpack(p)
    pose = pose_from_geometry(geom, surface.sun_inertial)
    return FitResult(
        geom,
        cam,
        {n: float(v) for n, v in zip(_NAMES, sd)},
        pose,
        pts,
        fit_circle(pts),
        r_limb,
        cov_limb,
        rms,
        [{"rms_dn": r, "phase_deg": ph, "azimuth_deg": az} for r, ph, az, _, _ in scores[:5]],
        [{"ncc": c, "azimuth_deg": az} for c, az in scan],
        np.asarray(surface.sun_inertial, dtype=float),
    )


@dataclass(frozen=True, eq=False)
class TwinPsf:
    """The twin's PSF: the camera preset's kernel with only its core's width free (issue 10 fits the core width,
    vignetting and exposure; the halo stays the preset's, so that the twin measures it against the real frame).

    ``kind``: ``"core-halo"``, a Gaussian core of free sigma plus the preset's halo kernel ``halo_kernel`` (sum 1)
    holding ``halo_fraction`` of the energy (:func:`marsopnav.renderer.optics.core_halo_psf`); ``"gaussian"``, a
    Gaussian of free sigma (a preset with a Gaussian PSF or none); ``"fixed"``, any other kernel (an Airy core,
    defocus, a file), applied as the preset gives it with nothing fitted. ``preset_sigma_px``: the preset's core
    sigma (NaN for ``"fixed"``). Convolution by :func:`marsopnav.renderer.optics.apply_psf` (zero padding), as in
    the capture: the core-halo sum below equals the capture's single kernel to float rounding (linearity)."""

    kind: str
    preset_sigma_px: float
    halo_fraction: float = 0.0
    halo_kernel: np.ndarray | None = None
    fixed_kernel: np.ndarray | None = None
    #: ``(halo_scale_px, halo_power, halo_profile, halo_radius_px)`` of the preset's halo.
    halo_shape: tuple = ()
    #: The preset's veiling glare (:func:`marsopnav.renderer.optics.veiling_glare`), after the kernel.
    veiling_glare: float = 0.0

    def kernel(self, sigma_px: float) -> np.ndarray:
        """The full kernel at core sigma ``sigma_px`` (odd square, sum 1), as the capture applies it."""
        from marsopnav.renderer.optics import core_halo_psf, gaussian_psf

        if self.kind == "fixed":
            return self.fixed_kernel
        core = gaussian_psf(sigma_px)
        if self.kind == "gaussian":
            return core
        return core_halo_psf(core, self.halo_fraction, *self.halo_shape)

    def halo_part(self, image: np.ndarray) -> np.ndarray | None:
        """``image`` ``(H, W)`` convolved with the halo kernel alone (independent of the core sigma: computed once
        per image), None without a halo."""
        from marsopnav.renderer.optics import apply_psf

        if self.kind != "core-halo":
            return None
        return apply_psf(image, self.halo_kernel).astype(np.float64)

    def blur(self, image: np.ndarray, sigma_px: float, halo_part: np.ndarray | None = None) -> np.ndarray:
        """``image`` ``(H, W)`` through the PSF at core sigma ``sigma_px``: ``(1 - f) core * image + f halo *
        image`` (``halo_part``: the second convolution, precomputed by :meth:`halo_part`), then the veiling glare
        (``(1 - v) x + v mean(x)``), as the capture applies them."""
        from marsopnav.renderer.optics import apply_psf, gaussian_psf

        img = np.asarray(image, dtype=np.float64)
        if self.kind == "fixed":
            out = apply_psf(img, self.fixed_kernel).astype(np.float64)
        else:
            out = apply_psf(img, gaussian_psf(max(float(sigma_px), 0.0))).astype(np.float64)
            if self.kind == "core-halo":
                h = self.halo_part(img) if halo_part is None else halo_part
                out = (1.0 - self.halo_fraction) * out + self.halo_fraction * h
        v = self.veiling_glare
        return out if v == 0 else (1.0 - v) * out + v * float(out.mean())

    def describe(self, sigma_px: float) -> dict:
        """The PSF as ``twin.json`` records it."""
        out = {
            "kind": self.kind,
            "core_sigma_px": float(sigma_px),
            "preset_core_sigma_px": self.preset_sigma_px,
            "veiling_glare": self.veiling_glare,
        }
        if self.kind == "core-halo":
            scale, power, profile, radius = self.halo_shape
            out.update(
                halo_fraction=self.halo_fraction,
                halo_scale_px=scale,
                halo_power=power,
                halo_profile=profile,
                halo_radius_px=radius,
                halo_from="the camera preset (held, not fitted: the twin measures it)",
            )
        return out


def twin_psf(optics_cfg, preset_kernel: np.ndarray | None) -> TwinPsf:
    """The :class:`TwinPsf` of a render configuration's ``[optics]`` table (``optics_cfg``, the validated model)
    whose kernel the renderer built as ``preset_kernel`` (None: no PSF)."""
    from marsopnav.renderer.optics import halo_psf

    veil = float(optics_cfg.veiling_glare)
    if optics_cfg.psf == "core-halo" and optics_cfg.psf_core == "gaussian":
        shape = (
            float(optics_cfg.halo_scale_px),
            float(optics_cfg.halo_power),
            str(optics_cfg.halo_profile),
            int(optics_cfg.halo_radius_px),
        )
        sigma, f = float(optics_cfg.psf_sigma_px), float(optics_cfg.halo_fraction)
        return TwinPsf("core-halo", sigma, f, halo_psf(*shape), halo_shape=shape, veiling_glare=veil)
    if optics_cfg.psf in ("gaussian", "none") or preset_kernel is None:
        sigma = float(optics_cfg.psf_sigma_px) if optics_cfg.psf == "gaussian" else 0.0
        return TwinPsf("gaussian", sigma, veiling_glare=veil)
    return TwinPsf("fixed", float("nan"), fixed_kernel=np.asarray(preset_kernel, dtype=np.float64), veiling_glare=veil)


def rate_scale(electrons_rgb) -> float:
    """The normalisation of a render's rates in the twin's fits, ``(H, W, C)`` e-/s: the 99.5th percentile of the
    channel mean (1 for a black render), so the fitted amplitudes are of order one."""
    return float(np.percentile(np.asarray(electrons_rgb).mean(axis=2), 99.5)) or 1.0


def chain_signal(
    electrons_rgb: np.ndarray,
    psf: TwinPsf,
    sigma_px: float,
    gamma: float,
    scale: float,
    vignetting_map: np.ndarray | None = None,
    halo_parts: list | None = None,
) -> np.ndarray:
    """The noiseless camera chain's signal before its amplitude and black level, ``(C, H, W)``: per channel ``k`` of
    the rendered electron rate ``electrons_rgb`` ``(H, W, C)`` (e-/s, white balance applied),
    ``s_k = (V psf(e_k) / scale)^gamma`` with ``V`` the extra vignetting ``vignetting_map`` ``(H, W)`` (none when
    None; :func:`radial_vignetting`), ``psf`` at core sigma ``sigma_px`` (``halo_parts``: each channel's
    :meth:`TwinPsf.halo_part`, precomputed) and ``gamma`` the sensor's response curve
    (:func:`marsopnav.renderer.sensor.response_curve`). A frame in DN is then ``amplitude_dn s_k + black_dn``
    (:func:`exposure_for_amplitude` gives the exposure of an amplitude)."""
    e = np.asarray(electrons_rgb, dtype=np.float64)
    e = e[:, :, None] if e.ndim == 2 else e
    out = []
    for k in range(e.shape[2]):
        x = psf.blur(e[:, :, k], sigma_px, None if halo_parts is None else halo_parts[k]) / float(scale)
        x = np.maximum(x if vignetting_map is None else x * vignetting_map, 0.0)
        out.append(x if gamma == 1.0 else np.power(x, gamma))
    return np.stack(out)


def exposure_for_amplitude(
    amplitude_dn: float, scale: float, gamma: float, full_well_e: float, gain_e_per_dn: float
) -> float:
    """The exposure (s) at which the sensor's chain gives ``amplitude_dn (x / scale)^gamma`` DN above black for an
    electron rate ``x`` (e-/s, after the gains): the response curve ``FW (t x / FW)^gamma`` over ``gain_e_per_dn``
    (:mod:`marsopnav.renderer.sensor`, steps 8-10) equals it for ``t = (FW / scale) (amplitude g / FW)^(1 /
    gamma)``; ``gamma = 1`` is the linear ``t = amplitude g / scale``."""
    fw = float(full_well_e)
    return fw / float(scale) * (float(amplitude_dn) * float(gain_e_per_dn) / fw) ** (1.0 / float(gamma))


def psf_for_edge_width(
    electrons: np.ndarray,
    circle: Circle,
    angles_rad: np.ndarray,
    target_width_px: float,
    psf: TwinPsf,
    lo_px: float = 0.05,
    hi_px: float = 12.0,
    gamma: float = 1.0,
) -> float:
    """The PSF core sigma (px) that gives a rendered electron image ``(H, W)`` or ``(H, W, C)`` (the channels'
    mean after the response curve ``gamma``, as the demosaiced grey sees it) the lit-limb 10-90 % width
    ``target_width_px`` measured on the real frame (same scans: ``circle``, ``angles_rad``; the width is independent
    of gain and black level), the rest of ``psf`` (its halo) held. Brent's root of ``width(sigma) - target``; the
    bracket's end when the render's own edge is already wider (``lo_px``) or the target is out of reach
    (``hi_px``); the preset's sigma (NaN) for a ``"fixed"`` PSF."""
    from scipy.optimize import brentq

    from .measure import edge_spread

    if psf.kind == "fixed":
        return psf.preset_sigma_px
    e = np.asarray(electrons, dtype=np.float64)
    e = e[:, :, None] if e.ndim == 2 else e
    scale = rate_scale(e)
    halos = [psf.halo_part(e[:, :, k]) for k in range(e.shape[2])]

    def gap(sigma):
        grey = chain_signal(e, psf, sigma, gamma, scale, halo_parts=halos).mean(axis=0)
        w = edge_spread(grey, circle, angles_rad)["width_10_90_px_median"]
        return (w if np.isfinite(w) else 0.0) - target_width_px

    g_lo, g_hi = gap(lo_px), gap(hi_px)
    if g_lo >= 0:
        return lo_px
    if g_hi <= 0:
        return hi_px
    return float(brentq(gap, lo_px, hi_px, xtol=0.02))


@dataclass(frozen=True)
class CameraRefit:
    """What :func:`refine_camera` found: the chain's ``amplitude_dn`` at ``scale`` (e-/s) with response ``gamma``
    (:func:`chain_signal`), the black level (DN, held), the corner vignetting, standard deviations of the free
    parameters and the pixel residual's rms (DN)."""

    amplitude_dn: float
    scale: float
    gamma: float
    black_dn: float
    psf_sigma_px: float
    vignetting: float
    sigma: dict
    rms_dn: float

    def exposure_s(self, full_well_e: float, gain_e_per_dn: float) -> float:
        """The sensor's exposure for this amplitude (:func:`exposure_for_amplitude`)."""
        return exposure_for_amplitude(self.amplitude_dn, self.scale, self.gamma, full_well_e, gain_e_per_dn)


def refine_camera(
    electrons_rgb: np.ndarray,
    image_dn: np.ndarray,
    intr: Intrinsics,
    weight: np.ndarray,
    black_dn: float,
    psf: TwinPsf,
    psf_sigma_px: float,
    start_vignetting: float = VIGNETTING_START,
    gamma: float = 1.0,
    fit_gamma: bool = False,
) -> CameraRefit:
    """Exposure and vignetting (and, with ``fit_gamma``, the response curve's exponent) of ``image_dn ~ amplitude
    mean_k chain_signal_k + black_dn`` (:func:`chain_signal`) for a rendered electron rate ``electrons_rgb``
    ``(H, W, C)`` (e-/s, white balance applied; ``(H, W)`` for a monochrome camera) against the frame ``image_dn``
    ``(H, W)`` (the demosaiced grey, DN), by least squares on the ``weight``-ed pixels. The PSF (``psf`` at core
    sigma ``psf_sigma_px``: :func:`psf_for_edge_width`) and the black level ``black_dn`` (the camera's, from its
    preset: a camera property, not the sky's level, which the halo and veil light) are held. The amplitude is
    solved linearly at each step (variable projection), so the iteration runs over the vignetting (and gamma)
    only. A non-linear response (``gamma != 1``) makes the frame a power of the exposure: the fit is in DN, and the
    exposure follows from the amplitude by :meth:`CameraRefit.exposure_s`."""
    from scipy.optimize import least_squares

    e = np.asarray(electrons_rgb, dtype=np.float64)
    e = e[:, :, None] if e.ndim == 2 else e
    if not np.isfinite(black_dn):
        raise UserInputError(f"refine_camera: the black level must be a finite number of DN, got {black_dn!r}")
    scale = rate_scale(e)
    blurred = np.stack([psf.blur(e[:, :, k] / scale, psf_sigma_px) for k in range(e.shape[2])])
    data = np.asarray(image_dn, dtype=np.float64) - float(black_dn)
    w = np.asarray(weight, dtype=np.float64)
    if not np.sum(w > 0):
        raise UserInputError("refine_camera: no pixel has weight (every row of the frame was rejected)")
    r2 = radial_vignetting(intr, 1.0).astype(np.float64)
    r2 = 1.0 - r2  # (rho / rho_corner)^2

    def signal(q):
        v = 1.0 - q[0] * r2
        g = q[1] if fit_gamma else gamma
        return np.mean(np.power(np.maximum(blurred * v, 0.0), g), axis=0)

    def amplitude(sig):
        den = float(np.sum(w * w * sig * sig))
        return float(np.sum(w * w * sig * data)) / den if den > 0 else 0.0

    def residual(q):
        sig = signal(q)
        return ((amplitude(sig) * sig - data) * w).ravel()

    q0 = [max(start_vignetting, VIGNETTING_START)] + ([gamma] if fit_gamma else [])
    lower, upper = [0.0] + ([0.2] if fit_gamma else []), [0.95] + ([5.0] if fit_gamma else [])
    sol = least_squares(
        residual, q0, bounds=(lower, upper), x_scale=[0.05] + ([0.05] if fit_gamma else []), diff_step=1e-4
    )
    rms = float(np.sqrt(2 * sol.cost / float(np.sum(w > 0))))
    sd = np.sqrt(np.clip(np.diag(np.linalg.pinv(sol.jac.T @ sol.jac)), 0, None)) * rms
    amp = amplitude(signal(sol.x))
    sigma = {"vignetting": float(sd[0])}
    if fit_gamma:
        sigma["response_gamma"] = float(sd[1])
    return CameraRefit(
        amp,
        scale,
        float(sol.x[1]) if fit_gamma else float(gamma),
        float(black_dn),
        float(psf_sigma_px),
        float(sol.x[0]),
        sigma,
        rms,
    )
