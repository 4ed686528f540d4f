"""The optics between the scene and the detector: PSF, veiling glare, vignetting, Brown-Conrady distortion and motion
smear.

Pure functions on NumPy arrays (the only file reading is :func:`psf_from_file` / :func:`map_from_file`).
They act on the photo-electron *rate* image of :mod:`marsopnav.renderer.render` (e-/s per pixel), before the
sensor (:mod:`marsopnav.renderer.sensor`).

Conventions (:mod:`marsopnav.scenes.frames`): pixel ``(i, j)`` is centred at image coordinates ``(x, y) = (i, j)``,
arrays are indexed ``image[j, i]``; camera frame C has +x right, +y down, +z along the boresight. Kernels are
``(2 r + 1, 2 r + 1)`` arrays, centre pixel at ``[r, r]``, ``kernel[dj, di]`` the fraction of a point's energy that
lands ``(di - r, dj - r)`` px from it, summing to 1 (energy-conserving).

Border treatment of :func:`apply_psf`: zero padding. Flux spread beyond the frame is lost and no flux comes in from
outside it (the render knows nothing outside the field of view); for a disk inside the frame the total is conserved.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from marsopnav.scenes.errors import UserInputError

from .camera import Intrinsics

#: Kernels with both sides up to this size are applied by direct (spatial) convolution, larger ones by FFT. OpenCV's
#: ``filter2D`` itself stays in the spatial domain below 11 x 11.
DIRECT_MAX_SIDE_PX = 11


class OpticsError(UserInputError):
    """A bad optics parameter or input; the message names the key or file and the value."""


# --------------------------------------------------------------------------------------------------- PSF kernels


def _normalized(kernel: np.ndarray) -> np.ndarray:
    return (kernel / kernel.sum()).astype(np.float64)


def _subpixel_grid(radius_px: int, oversample: int) -> np.ndarray:
    """Coordinates (px, relative to the centre pixel's centre) of ``oversample`` evenly spaced sub-samples per pixel
    across ``2 radius + 1`` pixels: the midpoints of an ``oversample``-fold subdivision of each pixel."""
    n = (2 * radius_px + 1) * oversample
    return (np.arange(n) + 0.5) / oversample - (radius_px + 0.5)


def _pixel_integrate(values: np.ndarray, radius_px: int, oversample: int) -> np.ndarray:
    side = 2 * radius_px + 1
    return values.reshape(side, oversample, side, oversample).mean(axis=(1, 3))


def gaussian_psf(sigma_px: float, truncate: float = 4.0) -> np.ndarray:
    """A Gaussian PSF of standard deviation ``sigma_px`` integrated exactly over each pixel, cut at
    ``truncate`` sigmas and normalized to sum 1.

    Pixel ``k`` of the separable 1-D profile is ``Phi((k + 1/2) / sigma) - Phi((k - 1/2) / sigma)``; its FWHM is
    ``2 sqrt(2 ln 2) sigma = 2.3548 sigma`` before pixel integration (which adds 1/12 px^2 to the variance).
    """
    from scipy.special import ndtr

    if not (math.isfinite(sigma_px) and sigma_px >= 0):
        raise OpticsError(f"optics.sigma_px = {sigma_px!r}: must be a non-negative number of pixels")
    if sigma_px == 0:
        return np.ones((1, 1))
    r = max(1, int(math.ceil(truncate * sigma_px)))
    k = np.arange(-r, r + 1)
    g = ndtr((k + 0.5) / sigma_px) - ndtr((k - 0.5) / sigma_px)
    return _normalized(np.outer(g, g))


def airy_radius_px(wavelength_nm: float, f_number: float, pixel_pitch_um: float) -> float:
    """Radius of the Airy disk's first dark ring, ``1.22 lambda N``, in pixels."""
    return 1.2196698912665045 * wavelength_nm * 1e-3 * f_number / pixel_pitch_um


def airy_psf(
    wavelength_nm: float, f_number: float, pixel_pitch_um: float, oversample: int = 8, radius_px: int | None = None
) -> np.ndarray:
    """The diffraction PSF of a clear circular aperture, integrated over each pixel, normalized to sum 1.

    Fraunhofer diffraction by a circular aperture (Goodman, *Introduction to Fourier Optics*, 3rd ed., ch. 4):
    ``I(r) = (2 J1(x) / x)^2`` with ``x = pi r / (lambda N)``, ``r`` in the focal plane and ``N`` the working f-number.
    Its FWHM is ``1.029 lambda N``. Each pixel is the mean of ``oversample^2`` point samples at the midpoints of
    its sub-pixels, so the kernel is right at the pixel scale even when the core spans about a pixel. The default
    radius, ``20.4 lambda N`` (``x = 64``), keeps about 99 % of the energy (encircled energy
    ``1 - J0(x)^2 - J1(x)^2 ~ 1 - 2 / (pi x)``); the rest of the wings is dropped before normalizing.
    """
    from scipy.special import j1

    for key, v in (("wavelength_nm", wavelength_nm), ("f_number", f_number), ("pixel_pitch_um", pixel_pitch_um)):
        if not (math.isfinite(v) and v > 0):
            raise OpticsError(f"optics.{key} = {v!r}: must be positive")
    if int(oversample) < 1:
        raise OpticsError(f"optics.oversample = {oversample!r}: must be a positive integer")
    oversample = int(oversample)
    lam_n_px = wavelength_nm * 1e-3 * f_number / pixel_pitch_um
    if radius_px is None:
        radius_px = int(math.ceil(64.0 / math.pi * lam_n_px))
    radius_px = max(1, int(radius_px))
    c = _subpixel_grid(radius_px, oversample)
    x = np.pi * np.hypot(c[:, None], c[None, :]) / lam_n_px
    with np.errstate(invalid="ignore", divide="ignore"):
        amp = np.where(x > 1e-8, 2.0 * j1(x) / x, 1.0)
    return _normalized(_pixel_integrate(amp * amp, radius_px, oversample))


def defocus_psf(radius_px: float, oversample: int = 8) -> np.ndarray:
    """A defocus PSF in the geometric-optics limit: a uniform disk (the image of the pupil) of radius ``radius_px``,
    each pixel weighted by the fraction of it inside the disk (``oversample^2`` sub-samples), normalized to sum 1."""
    if not (math.isfinite(radius_px) and radius_px >= 0):
        raise OpticsError(f"optics.defocus_radius_px = {radius_px!r}: must be a non-negative number of pixels")
    if radius_px * oversample < 0.5:
        return np.ones((1, 1))
    r = int(math.ceil(radius_px + 0.5))
    c = _subpixel_grid(r, oversample)
    inside = (np.hypot(c[:, None], c[None, :]) <= radius_px).astype(np.float64)
    return _normalized(_pixel_integrate(inside, r, oversample))


#: Halo profiles of :func:`halo_psf`: surface brightness as a function of ``u = r / halo_scale_px``.
HALO_PROFILES = ("power", "exponential")


def halo_encircled_energy(radius_px, scale_px: float, power: float, profile: str = "power"):
    """Energy of the un-normalized halo profile inside radius ``radius_px`` (px^2 times the central brightness 1).

    ``"power"``: ``h(r) = (1 + (r / s)^2)^(-p / 2)`` (a Moffat profile, Moffat 1969, A&A 3, 455, with ``beta = p / 2``;
    far out it falls as ``r^-p``, the power-law wing of scattered light), whose integral over the disk is
    ``2 pi int_0^R h r dr = pi s^2 (1 - (1 + R^2 / s^2)^(1 - p / 2)) / (p / 2 - 1)`` (``p > 2``: finite energy).
    ``"exponential"``: ``h(r) = exp(-r / s)``, integral ``2 pi s^2 (1 - (1 + R / s) exp(-R / s))``.
    """
    r = np.asarray(radius_px, dtype=np.float64)
    s = float(scale_px)
    if profile == "power":
        b = 0.5 * float(power)
        return np.pi * s * s * (1.0 - (1.0 + (r / s) ** 2) ** (1.0 - b)) / (b - 1.0)
    if profile == "exponential":
        return 2.0 * np.pi * s * s * (1.0 - (1.0 + r / s) * np.exp(-r / s))
    raise OpticsError(f"optics.halo_profile = {profile!r}: expected one of {list(HALO_PROFILES)}")


def halo_psf(
    scale_px: float, power: float = 3.0, profile: str = "power", radius_px: int = 128, oversample: int = 4
) -> np.ndarray:
    """The wide halo of scattered light alone: the profile of :func:`halo_encircled_energy` cut at ``radius_px`` (a
    disk: every sub-sample farther than ``radius_px`` from the centre is 0), integrated over each pixel from
    ``oversample^2`` sub-pixel midpoints, normalized to sum 1. ``(2 radius + 1)`` square."""
    for key, v in (("halo_scale_px", scale_px), ("halo_power", power)):
        if not (math.isfinite(v) and v > 0):
            raise OpticsError(f"optics.{key} = {v!r}: must be positive")
    if profile not in HALO_PROFILES:
        raise OpticsError(f"optics.halo_profile = {profile!r}: expected one of {list(HALO_PROFILES)}")
    if profile == "power" and not power > 2.0:
        raise OpticsError(f"optics.halo_power = {power!r}: must exceed 2 (a power-law halo of finite energy)")
    if int(radius_px) < 1:
        raise OpticsError(f"optics.halo_radius_px = {radius_px!r}: must be a positive number of pixels")
    radius_px, oversample = int(radius_px), int(oversample)
    c = _subpixel_grid(radius_px, oversample)
    r = np.hypot(c[:, None], c[None, :])
    u = r / scale_px
    h = (1.0 + u * u) ** (-0.5 * power) if profile == "power" else np.exp(-u)
    return _normalized(_pixel_integrate(np.where(r <= radius_px, h, 0.0), radius_px, oversample))


def _padded(kernel: np.ndarray, radius_px: int) -> np.ndarray:
    r = kernel.shape[0] // 2
    return np.pad(kernel, radius_px - r)


def core_halo_psf(
    core: np.ndarray,
    halo_fraction: float,
    halo_scale_px: float,
    halo_power: float = 3.0,
    halo_profile: str = "power",
    halo_radius_px: int = 128,
) -> np.ndarray:
    """A PSF with a core and wide wings: ``(1 - f) core + f halo``, normalized to sum 1.

    ``core`` is a square kernel summing to 1 (:func:`gaussian_psf` or :func:`airy_psf`: the imaging PSF), the halo
    :func:`halo_psf` (stray light scattered by surface roughness, dust and ghosts, whose wings fall as a power of
    the distance: Peterson 2004, "Stray light calculation methods", in *Handbook of Optics*; a Moffat-like profile
    fits a lens's measured wing). ``f = halo_fraction`` is exactly the share of the energy in the halo, so the
    core keeps ``1 - f``. The kernel's side is that of the wider of the two.
    """
    f = float(halo_fraction)
    if not (math.isfinite(f) and 0.0 <= f < 1.0):
        raise OpticsError(f"optics.halo_fraction = {halo_fraction!r}: must be a fraction in [0, 1)")
    halo = halo_psf(halo_scale_px, halo_power, halo_profile, halo_radius_px)
    r = max(core.shape[0], halo.shape[0]) // 2
    return _normalized((1.0 - f) * _padded(np.asarray(core, np.float64), r) + f * _padded(halo, r))


def veiling_glare(image: np.ndarray, fraction: float) -> np.ndarray:
    """A uniform veil of stray light: ``(1 - f) image + f mean(image)``, ``(H, W)`` float32.

    The fraction ``f`` of the light reaching the detector that is spread evenly over it (light scattered by the
    camera's internal surfaces, baffles and the detector's window, with no memory of where it entered: Peterson
    2004, "Stray light calculation methods", in *Handbook of Optics*). Energy-normalised: the frame's total is
    conserved. ``f`` is the camera's veiling glare index of ISO 9358 (the veil's level in the image of a small black
    spot over that of a uniform bright field filling the sensor: ``f mean / ((1 - f) mean + f mean) = f``), here
    as a fraction of the light that fell within the frame (light from outside the field of view is not rendered).
    """
    f = float(fraction)
    if not (math.isfinite(f) and 0.0 <= f < 1.0):
        raise OpticsError(f"optics.veiling_glare = {fraction!r}: must be a fraction in [0, 1)")
    img = np.asarray(image, dtype=np.float32)
    if f == 0.0:
        return img
    return ((1.0 - f) * img + f * float(np.mean(img, dtype=np.float64))).astype(np.float32)


def map_from_file(path) -> np.ndarray:
    """A 2-D float64 array from a ``.npy`` file or a single-channel image (PNG/TIFF, 8/16-bit or float).

    Integer images are divided by their largest value (a transmission map then peaks at 1). Errors name the file.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise OpticsError(f"{path}: no such file")
    if path.suffix.lower() == ".npy":
        try:
            a = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise OpticsError(f"{path}: not a readable .npy array ({exc})") from exc
    else:
        a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
        if a is None:
            raise OpticsError(f"{path}: not an image OpenCV can read (use .npy, PNG or TIFF)")
    if a.ndim != 2:
        raise OpticsError(f"{path}: expected a 2-D single-channel array, got shape {a.shape}")
    if np.issubdtype(a.dtype, np.integer):
        a = a.astype(np.float64) / max(float(a.max()), 1.0)
    a = a.astype(np.float64)
    if not np.isfinite(a).all() or a.min() < 0:
        raise OpticsError(f"{path}: values must be finite and non-negative")
    return a


def psf_from_file(path) -> np.ndarray:
    """A PSF kernel from a file (see :func:`map_from_file`), normalized to sum 1.

    Its sides must be odd so that it has a centre pixel (an even kernel would shift the image by half a pixel).
    """
    k = map_from_file(path)
    if k.shape[0] % 2 == 0 or k.shape[1] % 2 == 0:
        raise OpticsError(f"{path}: PSF shape {k.shape} must have odd sides (a centre pixel)")
    if k.sum() <= 0:
        raise OpticsError(f"{path}: PSF sums to zero")
    return _normalized(k)


def apply_psf(image: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Convolve ``image`` ``(H, W)`` with ``kernel`` (odd sides, summing to 1): same shape, float32.

    Direct convolution (OpenCV ``filter2D``) when both sides are at most :data:`DIRECT_MAX_SIDE_PX`, FFT
    (``scipy.fft`` real transforms of the zero-padded image and kernel, the kernel's transform cached) otherwise;
    both zero-pad (module docstring), so the image's total is conserved except for flux spread beyond the frame.
    """
    import cv2

    kernel = np.asarray(kernel, dtype=np.float64)
    if kernel.ndim != 2 or kernel.shape[0] % 2 == 0 or kernel.shape[1] % 2 == 0:
        raise OpticsError(f"a PSF kernel needs odd sides, got shape {kernel.shape}")
    img = np.asarray(image, dtype=np.float32)
    if kernel.shape == (1, 1):
        return img * np.float32(kernel[0, 0])
    if max(kernel.shape) <= DIRECT_MAX_SIDE_PX:
        # filter2D correlates; flipping the kernel makes it a convolution (they differ for asymmetric kernels).
        return cv2.filter2D(img, -1, kernel[::-1, ::-1].astype(np.float32), borderType=cv2.BORDER_CONSTANT)
    import scipy.fft as sfft

    (h, w), (kh, kw) = img.shape, kernel.shape
    # A circular convolution of period N equals the linear one on the output window [k // 2, k // 2 + h) once
    # N >= h + k // 2 (the terms that wrap around land outside the window): up to half the usual h + k - 1 per side.
    shape = (sfft.next_fast_len(h + kh // 2, real=True), sfft.next_fast_len(w + kw // 2, real=True))
    full = sfft.irfft2(
        sfft.rfft2(img, shape) * _kernel_spectrum(kernel.astype(np.float32).tobytes(), kernel.shape, shape), shape
    )
    # FFT round-off leaves values of order 1e-7 of the peak below zero where the image is black: clip them (a
    # sensor rejects a negative electron rate).
    out = full[kh // 2 : kh // 2 + h, kw // 2 : kw // 2 + w]
    return np.maximum(out, 0.0).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _kernel_spectrum(kernel_bytes: bytes, kernel_shape: tuple[int, int], shape: tuple[int, int]) -> np.ndarray:
    """The real FFT of a float32 kernel zero-padded to ``shape``, cached: every frame of a job uses the same PSF
    (for a 257 x 257 halo on a 512 x 512 frame this halves the convolution's time)."""
    import scipy.fft as sfft

    spectrum = sfft.rfft2(np.frombuffer(kernel_bytes, np.float32).reshape(kernel_shape), shape)
    spectrum.flags.writeable = False
    return spectrum


# --------------------------------------------------------------------------------------------------- vignetting


def cos4_vignetting(intr: Intrinsics) -> np.ndarray:
    """The natural ``cos^4(theta)`` fall-off at each pixel centre, ``(H, W)`` float32, 1 on the optical axis.

    The renderer's electron rate ``A cos(theta) Omega_ij`` already contains it (``Omega_ij ~ p^2 cos^3 / f^2``), so
    this is for reference and plots; do not multiply it in again.
    """
    return (intr.cos_off_axis() ** 4).astype(np.float32)


def vignetting_factor(spec, intr: Intrinsics) -> np.ndarray:
    """The relative transmission to multiply the rendered electron rate by, ``(H, W)`` float32.

    ``"natural"``: ones, since the render already includes the natural cos^4 fall-off. An array: a user map of the
    lens's extra (mechanical / optical) vignetting, which multiplies on top of the natural fall-off.
    """
    if isinstance(spec, str):
        if spec != "natural":
            raise OpticsError(f'optics.vignetting = {spec!r}: expected "natural" or a map (array or file)')
        return np.ones((intr.height_px, intr.width_px), np.float32)
    m = np.asarray(spec, dtype=np.float32)
    if m.shape != (intr.height_px, intr.width_px):
        raise OpticsError(f"optics.vignetting map has shape {m.shape}, the image is {(intr.height_px, intr.width_px)}")
    if not np.isfinite(m).all() or m.min() < 0:
        raise OpticsError("optics.vignetting map must be finite and non-negative")
    return m


# --------------------------------------------------------------------------------------------------- distortion


@dataclass(frozen=True)
class BrownConrady:
    """Brown-Conrady distortion coefficients on normalized coordinates (OpenCV's ``k1, k2, p1, p2, k3``).

    With ``x = (u - cx) / fx``, ``y = (v - cy) / fy``, ``r^2 = x^2 + y^2`` (Brown 1966, "Decentering distortion of
    lenses", Photogramm. Eng. 32, 444; Conrady 1919, MNRAS 79, 384):
    ``x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)``,
    ``y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y``. Negative ``k1`` is barrel distortion.
    """

    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    @property
    def is_identity(self) -> bool:
        return not any((self.k1, self.k2, self.k3, self.p1, self.p2))

    @classmethod
    def from_mapping(cls, table: dict) -> BrownConrady:
        """From a table with any of the keys ``k1, k2, k3, p1, p2`` (errors name the key)."""
        names = {f.name for f in fields(cls)}
        for key, v in table.items():
            if key not in names:
                raise OpticsError(f"optics.distortion.{key}: unknown coefficient; expected one of {sorted(names)}")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise OpticsError(f"optics.distortion.{key} = {v!r}: expected a finite number")
        return cls(**{k: float(v) for k, v in table.items()})


def _radial(r2, c: BrownConrady):
    return 1.0 + r2 * (c.k1 + r2 * (c.k2 + r2 * c.k3))


def distort_normalized(xy: np.ndarray, coeffs: BrownConrady) -> np.ndarray:
    """Distorted normalized coordinates ``(..., 2)`` of ideal (pinhole) ones (:class:`BrownConrady`)."""
    xy = np.asarray(xy, dtype=np.float64)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    rad = _radial(r2, coeffs)
    xd = x * rad + 2.0 * coeffs.p1 * x * y + coeffs.p2 * (r2 + 2.0 * x * x)
    yd = y * rad + coeffs.p1 * (r2 + 2.0 * y * y) + 2.0 * coeffs.p2 * x * y
    return np.stack([xd, yd], axis=-1)


def _distortion_jacobian(x, y, c: BrownConrady):
    """``d(x_d, y_d) / d(x, y)`` as its four entries."""
    r2 = x * x + y * y
    rad = _radial(r2, c)
    drad = c.k1 + r2 * (2.0 * c.k2 + 3.0 * c.k3 * r2)  # d rad / d r^2
    a = rad + 2.0 * x * x * drad + 2.0 * c.p1 * y + 6.0 * c.p2 * x
    b = 2.0 * x * y * drad + 2.0 * c.p1 * x + 2.0 * c.p2 * y
    d = rad + 2.0 * y * y * drad + 6.0 * c.p1 * y + 2.0 * c.p2 * x
    return a, b, b, d


def undistort_normalized(xy_d: np.ndarray, coeffs: BrownConrady, tol: float = 1e-10, max_iter: int = 50) -> np.ndarray:
    """Ideal normalized coordinates ``(..., 2)`` whose distortion is ``xy_d``: Newton's method on the 2 x 2 system
    with the analytic Jacobian, from ``xy_d``, until the residual ``|distort(x) - x_d|`` is below ``tol`` (1e-10 in
    normalized units, about 5e-8 px for f = 500 px). Points where it does not converge (outside the region where the
    polynomial is invertible) are NaN."""
    xy_d = np.asarray(xy_d, dtype=np.float64)
    if coeffs.is_identity:
        return xy_d.copy()
    x, y = xy_d[..., 0].copy(), xy_d[..., 1].copy()
    xd, yd = xy_d[..., 0], xy_d[..., 1]
    for _ in range(max_iter):
        f = distort_normalized(np.stack([x, y], axis=-1), coeffs)
        rx, ry = f[..., 0] - xd, f[..., 1] - yd
        if np.all(np.hypot(rx, ry) < tol):
            break
        a, b, c, d = _distortion_jacobian(x, y, coeffs)
        det = a * d - b * c
        x = x - (d * rx - b * ry) / det
        y = y - (a * ry - c * rx) / det
    f = distort_normalized(np.stack([x, y], axis=-1), coeffs)
    bad = ~(np.hypot(f[..., 0] - xd, f[..., 1] - yd) < tol)
    out = np.stack([x, y], axis=-1)
    out[bad] = np.nan
    return out


def _to_normalized(points_px, intr: Intrinsics) -> np.ndarray:
    p = np.asarray(points_px, dtype=np.float64)
    return np.stack([(p[..., 0] - intr.cx_px) / intr.fx_px, (p[..., 1] - intr.cy_px) / intr.fy_px], axis=-1)


def _to_pixels(xy, intr: Intrinsics) -> np.ndarray:
    return np.stack([xy[..., 0] * intr.fx_px + intr.cx_px, xy[..., 1] * intr.fy_px + intr.cy_px], axis=-1)


def distort_pixels(points_px: np.ndarray, intr: Intrinsics, coeffs: BrownConrady) -> np.ndarray:
    """Where the lens puts ideal (pinhole) image points ``(..., 2)`` (``x, y`` px)."""
    return _to_pixels(distort_normalized(_to_normalized(points_px, intr), coeffs), intr)


def undistort_pixels(points_px: np.ndarray, intr: Intrinsics, coeffs: BrownConrady) -> np.ndarray:
    """Ideal (pinhole) image points ``(..., 2)`` of distorted ones (inverse of :func:`distort_pixels`)."""
    return _to_pixels(undistort_normalized(_to_normalized(points_px, intr), coeffs), intr)


@functools.lru_cache(maxsize=4)
def distortion_maps(intr: Intrinsics, coeffs: BrownConrady, supersample: int = 1):
    """For each output (distorted) sample, the ideal image position it sees and the area ratio (cached).

    Returns ``(map_x, map_y, area_ratio)``, ``(H s, W s)`` float64 read-only arrays for ``s = supersample``
    sub-samples per pixel side (midpoints of the sub-pixels): ``map`` = :func:`undistort_pixels` of the sample and
    ``area_ratio`` = ``|det d(ideal) / d(distorted)|`` = ``1 / |det J_distort|`` at the ideal point. Samples where the
    inverse does not exist are NaN with ratio 0.
    """
    s = int(supersample)
    off = (np.arange(s) + 0.5) / s - 0.5
    xs = (np.arange(intr.width_px)[:, None] + off[None, :]).ravel()
    ys = (np.arange(intr.height_px)[:, None] + off[None, :]).ravel()
    xx, yy = np.meshgrid(xs, ys)
    ideal_n = undistort_normalized(_to_normalized(np.stack([xx, yy], axis=-1), intr), coeffs)
    a, b, c, d = _distortion_jacobian(ideal_n[..., 0], ideal_n[..., 1], coeffs)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = 1.0 / np.abs(a * d - b * c)
    ideal = _to_pixels(ideal_n, intr)
    ratio[~np.isfinite(ideal).all(axis=-1) | ~np.isfinite(ratio)] = 0.0
    maps = (ideal[..., 0], ideal[..., 1], ratio)
    for m in maps:
        m.flags.writeable = False
    return maps


@functools.lru_cache(maxsize=4)
def _bilinear_weights(intr: Intrinsics, coeffs: BrownConrady, supersample: int, conserve_flux: bool):
    """Flat indices ``(4, N)`` and weights ``(4, N)`` of the bilinear lookup of :func:`distort_image` (cached).

    Computed in float64 so the lookup is exact to rounding (OpenCV's ``remap`` quantizes positions to 1/32 px).
    Neighbours outside the ideal frame get weight 0 (zero padding).
    """
    map_x, map_y, ratio = distortion_maps(intr, coeffs, supersample)
    w_px, h_px = intr.width_px, intr.height_px
    ok = np.isfinite(map_x) & np.isfinite(map_y)
    x = np.where(ok, map_x, -10.0).ravel()
    y = np.where(ok, map_y, -10.0).ravel()
    i0, j0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = x - i0, y - j0
    scale = ratio.ravel() if conserve_flux else ok.ravel().astype(np.float64)
    idx, wgt = [], []
    for di, dj, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        i, j = i0 + di, j0 + dj
        inside = (i >= 0) & (i < w_px) & (j >= 0) & (j < h_px)
        idx.append(np.where(inside, j * w_px + i, 0))
        wgt.append(np.where(inside, w * scale, 0.0))
    idx = np.array(idx, dtype=np.int32 if h_px * w_px < 2**31 else np.int64)
    wgt = np.array(wgt, dtype=np.float32)
    idx.flags.writeable = False
    wgt.flags.writeable = False
    return idx, wgt


def distort_image(
    image: np.ndarray, intr: Intrinsics, coeffs: BrownConrady, conserve_flux: bool = True, supersample: int = 1
) -> np.ndarray:
    """Resample an ideal (pinhole) render into the image the distorting lens forms, same shape, float32.

    Each output pixel looks up the ideal image at the undistorted position of its centre (or of ``supersample^2``
    sub-pixel midpoints, averaged: an approximation of area weighting) by bilinear interpolation, zero outside the
    ideal frame. With ``conserve_flux`` the value is multiplied by the local area ratio ``|det d(ideal)/d(distorted)|``:
    the electron image is a flux per pixel, and a distorted pixel collects the light of that much ideal area (so
    barrel distortion brightens the corners, as it does in real lenses). Without it the image is resampled as a
    surface brightness. The lookup tables are cached per ``(intr, coeffs, supersample, conserve_flux)``.
    """
    img = np.asarray(image, dtype=np.float32)
    if coeffs.is_identity:
        return img.copy()
    if img.shape != (intr.height_px, intr.width_px):
        raise OpticsError(f"image shape {img.shape} does not match the intrinsics {(intr.height_px, intr.width_px)}")
    s = int(supersample)
    idx, wgt = _bilinear_weights(intr, coeffs, s, bool(conserve_flux))
    out = np.einsum("kn,kn->n", np.take(img.ravel(), idx), wgt).reshape(intr.height_px * s, intr.width_px * s)
    if s > 1:
        out = out.reshape(intr.height_px, s, intr.width_px, s).mean(axis=(1, 3))
    return out


def distorted_center(center_px, intr: Intrinsics, coeffs: BrownConrady) -> np.ndarray:
    """Where the lens puts the ideal centre (e.g. the CAD centre, the projected body centre), ``(2,)`` px.

    This is the image of the centre point, not the centre of the distorted limb (which is no longer an ellipse).
    """
    return distort_pixels(np.asarray(center_px, dtype=np.float64), intr, coeffs)


def distort_limb(conic: np.ndarray, intr: Intrinsics, coeffs: BrownConrady, n: int = 360) -> np.ndarray:
    """``n`` points of the distorted limb, ``(n, 2)`` px: the ideal limb conic ``u^T C u = 0`` (pixels, as in
    :mod:`marsopnav.renderer.labels`) sampled at ``n`` equal steps of its parametric angle and each point distorted
    (distortion is a point map, so these lie exactly on the distorted limb)."""
    from .labels import conic_to_ellipse

    e = conic_to_ellipse(np.asarray(conic, dtype=np.float64))
    t = 2.0 * np.pi * np.arange(n) / n
    phi = np.radians(e.angle_deg)
    ca, sa = np.cos(phi), np.sin(phi)
    x = e.center_x_px + e.semi_major_px * np.cos(t) * ca - e.semi_minor_px * np.sin(t) * sa
    y = e.center_y_px + e.semi_major_px * np.cos(t) * sa + e.semi_minor_px * np.sin(t) * ca
    return distort_pixels(np.stack([x, y], axis=-1), intr, coeffs)


# --------------------------------------------------------------------------------------------------- motion smear


def image_rate_px_per_s(attitude_rate_deg_per_s, focal_length_px: float) -> np.ndarray:
    """Image-plane velocity ``(vx, vy)`` px/s of the scene near the boresight for a camera turning at
    ``(wx, wy)`` deg/s about its own +x and +y axes (``omega_CN`` in frame C, right-handed).

    A direction fixed in inertial space has camera components changing as ``dv/dt = -omega x v``; at the boresight
    ``v = (0, 0, 1)`` that is ``(-wy, wx, 0)``, so ``vx = -f wy``, ``vy = +f wx`` (rad/s): turning about +y (the
    boresight swings towards +x) moves the scene towards -x; turning about +x moves it towards +y (down). Off axis
    the rate grows by up to ``1 + tan^2`` of the field angle; a roll about the boresight (+z) is a rotation of the
    image, not a shift, and has no single kernel (see :func:`roll_smear_px`).
    """
    w = np.radians(np.asarray(attitude_rate_deg_per_s, dtype=np.float64))
    if w.shape != (2,):
        raise OpticsError(
            f"camera.attitude_rate_deg_per_s: expected the rates about the camera's x and y axes (2,), "
            f"got shape {w.shape}"
        )
    return np.array([-focal_length_px * w[1], focal_length_px * w[0]])


def roll_smear_px(roll_rate_deg_per_s: float, exposure_s: float, intr: Intrinsics) -> float:
    """Largest smear, px, that a roll at ``roll_rate_deg_per_s`` about the boresight causes during the exposure (at
    the frame corner farthest from the principal point): what the shift kernel of :func:`motion_smear_kernel`
    leaves out."""
    r = math.hypot(
        max(intr.cx_px + 0.5, intr.width_px - 0.5 - intr.cx_px),
        max(intr.cy_px + 0.5, intr.height_px - 0.5 - intr.cy_px),
    )
    return abs(math.radians(roll_rate_deg_per_s)) * exposure_s * r


def motion_smear_kernel(rate_px_per_s, exposure_s: float, samples_per_px: int = 16) -> np.ndarray:
    """The smear kernel of a uniform image motion ``rate_px_per_s`` ``(vx, vy)`` during ``exposure_s``.

    The exposure integrates the image over displacements ``v tau``, ``tau`` in ``[-t/2, t/2]``: the kernel is centred
    on the mid-exposure position (the one the labels describe). The segment is sampled at ``samples_per_px`` points
    per pixel of length, each splatted bilinearly onto its four neighbouring pixels, so the kernel sums to 1 and its
    centroid and second moment along the track are exact to the sampling (sub-pixel accurate).
    """
    d = np.asarray(rate_px_per_s, dtype=np.float64) * float(exposure_s)
    if d.shape != (2,) or not np.isfinite(d).all():
        raise OpticsError(f"motion smear: expected a finite (vx, vy) px/s rate, got {rate_px_per_s!r}")
    length = float(np.hypot(*d))
    if length < 1e-9:
        return np.ones((1, 1))
    r = int(math.ceil(0.5 * max(abs(d[0]), abs(d[1])))) + 1
    n = max(2, int(math.ceil(length * samples_per_px)) + 1)
    f = (np.arange(n) + 0.5) / n - 0.5
    px, py = r + f * d[0], r + f * d[1]
    i0, j0 = np.floor(px).astype(int), np.floor(py).astype(int)
    fx, fy = px - i0, py - j0
    k = np.zeros((2 * r + 1, 2 * r + 1))
    for di, dj, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(k, (j0 + dj, i0 + di), wgt / n)
    return _normalized(k)
