"""Optics (renderer/optics.py) against analytic PSFs (Gaussian; Airy, Goodman ch. 4), Brown-Conrady round trips,
the renderer's natural fall-off and the attitude-rate geometry of scenes/frames.py."""

import math

import cv2
import numpy as np
import pytest
from scipy import ndimage

from marsopnav.renderer import optics as o
from marsopnav.renderer.camera import Intrinsics
from marsopnav.renderer.labels import conic_to_ellipse

#: Kernels sum to 1 to float64 rounding.
KERNEL_SUM_ABS = 1e-12
#: Images are float32: a sum over ~1e5 pixels keeps ~1e-6 relative precision.
FLOAT32_SUM_REL = 1e-5
#: FWHM measured on a finely sampled kernel (20 px per lambda N or per sigma) by linear interpolation of the half-
#: maximum crossing: the interpolation and the pixel integration err by < 0.05 %; 0.2 % leaves a margin.
FWHM_REL = 0.002
#: The issue's limits for the distortion checks.
ROUND_TRIP_PX = 1e-6
EDGE_PX = 0.05

INTR = Intrinsics.from_fov((512, 512), (10.0, 10.0), 55.0)
#: Strong but realistic coefficients: ~14 px of barrel distortion at the corners of the paper's 55 deg camera.
COEFFS = o.BrownConrady(k1=-0.1, k2=0.02, k3=-0.003, p1=1e-3, p2=-5e-4)


def fwhm_px(kernel: np.ndarray) -> float:
    """Full width at half maximum along the central row, linear interpolation of the right half-maximum crossing."""
    r = kernel.shape[0] // 2
    row = kernel[r]
    half = row[r] / 2
    i = r
    while row[i + 1] > half:
        i += 1
    return 2.0 * (i + (row[i] - half) / (row[i] - row[i + 1]) - r)


def test_kernels_conserve_energy():
    kernels = [
        o.gaussian_psf(0.7),
        o.gaussian_psf(3.0),
        o.airy_psf(600.0, 4.0, 5.5),
        o.defocus_psf(2.3),
        o.motion_smear_kernel([37.0, -12.0], 0.1),
    ]
    for k in kernels:
        assert k.sum() == pytest.approx(1.0, abs=KERNEL_SUM_ABS)
        assert k.shape[0] % 2 == 1 and k.shape[1] % 2 == 1
    img = np.zeros((200, 200), np.float32)
    yy, xx = np.mgrid[:200, :200]
    img[(xx - 100) ** 2 + (yy - 90) ** 2 < 40**2] = 1000.0
    for k in kernels + [o.gaussian_psf(6.0)]:  # the last one (49 x 49) goes through the FFT
        out = o.apply_psf(img, k)
        assert out.shape == img.shape
        assert out.sum(dtype=np.float64) == pytest.approx(img.sum(dtype=np.float64), rel=FLOAT32_SUM_REL)


@pytest.mark.parametrize("side", [5, 15])  # direct and FFT
def test_apply_psf_is_a_zero_padded_convolution(side):
    rng = np.random.default_rng(0)
    img = rng.random((40, 50)).astype(np.float32)
    k = rng.random((side, side))
    k /= k.sum()
    ref = ndimage.convolve(img.astype(np.float64), k, mode="constant", cval=0.0)
    assert np.allclose(o.apply_psf(img, k), ref, atol=1e-5)


def test_gaussian_fwhm():
    sigma = 20.0
    # Pixel integration adds 1/12 px^2 to the variance.
    expected = 2.0 * math.sqrt(2.0 * math.log(2.0)) * math.sqrt(sigma**2 + 1 / 12)
    assert fwhm_px(o.gaussian_psf(sigma)) == pytest.approx(expected, rel=FWHM_REL)
    assert 2.0 * math.sqrt(2.0 * math.log(2.0)) == pytest.approx(2.3548, abs=1e-4)


def test_airy_fwhm_and_first_zero():
    # lambda N = 1000 nm * 10 / 0.5 um = 20 px: the FWHM of (2 J1(x)/x)^2 is 1.029 lambda N (Goodman), the first
    # dark ring at 1.22 lambda N.
    k = o.airy_psf(1000.0, 10.0, 0.5, oversample=8, radius_px=40)
    assert fwhm_px(k) / 20.0 == pytest.approx(1.029, rel=FWHM_REL)
    row = k[40, 40:]
    first_min = int(np.argmin(row[:35]))
    assert abs(first_min - o.airy_radius_px(1000.0, 10.0, 0.5)) <= 1.0
    assert row[first_min] < 1e-3 * row[0]


def test_airy_at_the_pixel_scale_is_pixel_integrated():
    # lambda N = 2.4 um on 5.5 um pixels: the core is smaller than a pixel. Point sampling would put
    # (2 J1(0)/0)^2 = 1 at the centre; the pixel integral is much flatter, and most energy stays in the pixel.
    k = o.airy_psf(600.0, 4.0, 5.5)
    assert 0.5 < k[k.shape[0] // 2, k.shape[1] // 2] < 0.95


def test_defocus_disk():
    k = o.defocus_psf(5.0, oversample=16)
    yy, xx = np.mgrid[: k.shape[0], : k.shape[1]] - k.shape[0] // 2
    # Interior pixels carry equal weight, pixels beyond the rim none.
    inner = np.hypot(xx, yy) < 5.0 - 0.75
    assert np.allclose(k[inner], k[inner].max())
    assert np.all(k[np.hypot(xx, yy) > 5.0 + 0.75] == 0)
    # Area of the disk in pixels: 1 / (weight of a full pixel) = pi r^2 (to the 1/16 px sub-sampling).
    assert 1.0 / k[inner].max() == pytest.approx(math.pi * 25.0, rel=0.01)


def test_psf_from_file(tmp_path):
    k = np.zeros((5, 5))
    k[2, 2], k[2, 3] = 3.0, 1.0
    np.save(tmp_path / "k.npy", k)
    assert np.allclose(o.psf_from_file(tmp_path / "k.npy"), k / 4.0)
    png = (k / 3.0 * 65535).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "k.png"), png)
    assert np.allclose(o.psf_from_file(tmp_path / "k.png"), png / png.sum())
    np.save(tmp_path / "even.npy", np.ones((4, 4)))
    with pytest.raises(o.OpticsError, match="even.npy"):
        o.psf_from_file(tmp_path / "even.npy")
    with pytest.raises(o.OpticsError, match="missing.npy"):
        o.psf_from_file(tmp_path / "missing.npy")
    (tmp_path / "junk.png").write_bytes(b"not an image")
    with pytest.raises(o.OpticsError, match="junk.png"):
        o.psf_from_file(tmp_path / "junk.png")


def test_natural_vignetting_is_already_in_the_render():
    # The renderer's electron rate scales as cos(theta) Omega_ij; relative to the axis that is cos^4 to the
    # accuracy of Omega ~ p^2 cos^3 / f^2 for one pixel (the pixel's finite size: ~1e-5 here).
    geom = INTR.pixel_solid_angle_sr() * INTR.cos_off_axis()
    geom /= geom.max()
    assert np.allclose(o.cos4_vignetting(INTR), geom, rtol=1e-4)
    assert np.all(o.vignetting_factor("natural", INTR) == 1.0)
    user = np.full((512, 512), 0.9, np.float32)
    assert np.all(o.vignetting_factor(user, INTR) == np.float32(0.9))
    with pytest.raises(o.OpticsError, match="optics.vignetting"):
        o.vignetting_factor("cos4-again", INTR)
    with pytest.raises(o.OpticsError, match="shape"):
        o.vignetting_factor(np.ones((3, 3)), INTR)


def test_distortion_round_trip():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-20.0, 531.0, (20000, 2))
    back = o.undistort_pixels(o.distort_pixels(pts, INTR, COEFFS), INTR, COEFFS)
    assert np.abs(back - pts).max() < ROUND_TRIP_PX
    fwd = o.distort_pixels(o.undistort_pixels(pts, INTR, COEFFS), INTR, COEFFS)
    assert np.abs(fwd - pts).max() < ROUND_TRIP_PX
    # Barrel: the corner moves towards the centre by k1 r^2 (about 14 px here).
    corner = o.distort_pixels(np.array([0.0, 0.0]), INTR, o.BrownConrady(k1=-0.1))
    assert np.hypot(*(corner - [INTR.cx_px, INTR.cy_px])) < np.hypot(INTR.cx_px, INTR.cy_px) - 10


def _disk(shape, cx, cy, r, supersample=16):
    """Anti-aliased disk (exact pixel coverage to 1/supersample^2): its 0.5 level is the true edge."""
    h, w = shape
    off = (np.arange(supersample) + 0.5) / supersample - 0.5
    xs = (np.arange(w)[:, None] + off).ravel()
    ys = (np.arange(h)[:, None] + off).ravel()
    inside = ((xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2 <= r * r).astype(np.float32)
    return inside.reshape(h, supersample, w, supersample).mean(axis=(1, 3))


def _edge_offsets(img: np.ndarray, boundary: np.ndarray) -> np.ndarray:
    """Signed offsets, px, between the edge in ``img`` and a dense closed polyline ``boundary`` ``(n, 2)``.

    Along each pixel row (column) that the boundary crosses steeply (less than 45 deg from the normal to the row),
    the edge position is the area of the profile: ``x = i0 - 1/2 + sum(v)`` over a 7-px window that starts inside
    (``v = 1``). For an image of exact pixel coverage this is the edge's position averaged over the row's height: no
    interpolation is involved.
    """
    out = []
    bx, by = boundary[:, 0], boundary[:, 1]
    nx, ny = np.roll(bx, -1), np.roll(by, -1)
    for across, along, n_across, n_along, lines in ((by, bx, ny, nx, img), (bx, by, nx, ny, img.T)):
        for j in range(int(np.ceil(across.min())) + 2, int(np.floor(across.max())) - 1):
            for k in np.flatnonzero((across - j) * (n_across - j) < 0):
                t = (j - across[k]) / (n_across[k] - across[k])
                x = along[k] + t * (n_along[k] - along[k])
                if abs(n_along[k] - along[k]) > abs(n_across[k] - across[k]):
                    continue
                i0 = int(np.floor(x)) - 3
                prof = lines[j, i0 : i0 + 8].astype(np.float64)
                xm = i0 - 0.5 + prof.sum() if prof[0] > prof[-1] else i0 + 7.5 - prof.sum()
                out.append(xm - x)
    return np.array(out)


def test_distort_image_puts_the_edge_where_distort_pixels_says():
    cx, cy, r = 300.0, 220.0, 150.0  # reaches within ~60 px of the frame edge, where distortion is strong
    ideal = _disk((512, 512), cx, cy, r, supersample=32)
    phi = np.linspace(0, 2 * np.pi, 20000, endpoint=False)
    ideal_edge = np.stack([cx + r * np.cos(phi), cy + r * np.sin(phi)], -1)
    # The method's own floor on the ideal image (coverage quantized to 1/32^2): ~0.01 px.
    assert np.abs(_edge_offsets(ideal, ideal_edge)).max() < 0.2 * EDGE_PX
    dist = o.distort_image(ideal, INTR, COEFFS, conserve_flux=False)
    offsets = _edge_offsets(dist, o.distort_pixels(ideal_edge, INTR, COEFFS))
    assert offsets.size > 500
    assert np.abs(offsets).max() < EDGE_PX


def test_distort_image_conserves_flux():
    # A disk well inside the frame keeps its total: the area ratio compensates the resampling's stretch.
    # Bilinear resampling of the anti-aliased rim errs by ~1e-3; 0.3 % leaves a margin.
    ideal = _disk((512, 512), 380.0, 150.0, 60.0, supersample=8) * 1000.0
    dist = o.distort_image(ideal, INTR, COEFFS)
    assert dist.sum(dtype=np.float64) == pytest.approx(ideal.sum(dtype=np.float64), rel=3e-3)
    plain = o.distort_image(ideal, INTR, COEFFS, conserve_flux=False)
    assert abs(plain.sum(dtype=np.float64) / ideal.sum(dtype=np.float64) - 1) > 0.01  # the stretch is visible
    assert np.array_equal(o.distort_image(ideal, INTR, o.BrownConrady()), ideal)


def test_distorted_limb_labels():
    # A circle conic of radius 100 px about (260, 250): the distorted limb points undistort onto it.
    cx, cy, r = 260.0, 250.0, 100.0
    conic = np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [-cx, -cy, cx * cx + cy * cy - r * r]])
    e = conic_to_ellipse(conic)
    assert e.semi_major_px == pytest.approx(r)
    limb = o.distort_limb(conic, INTR, COEFFS, n=64)
    assert limb.shape == (64, 2)
    back = o.undistort_pixels(limb, INTR, COEFFS)
    assert np.allclose(np.hypot(back[:, 0] - cx, back[:, 1] - cy), r, atol=ROUND_TRIP_PX)
    assert np.allclose(o.distorted_center([cx, cy], INTR, COEFFS), o.distort_pixels(np.array([cx, cy]), INTR, COEFFS))
    with pytest.raises(o.OpticsError, match=r"optics\.distortion\.k4"):
        o.BrownConrady.from_mapping({"k1": 0.1, "k4": 0.2})


def test_motion_smear_kernel_is_centred_and_sub_pixel_accurate():
    rate = np.array([30.0, 10.0])
    t = 0.1  # (3, 1) px of motion
    k = o.motion_smear_kernel(rate, t)
    r = k.shape[0] // 2
    yy, xx = np.mgrid[: k.shape[0], : k.shape[1]] - r
    # Centred on the mid-exposure position (first moment zero), spread along the motion: the second moment along it
    # is L^2 / 12 for the segment plus at most 1/4 px^2 from the bilinear splat.
    assert (k * xx).sum() == pytest.approx(0.0, abs=1e-12) and (k * yy).sum() == pytest.approx(0.0, abs=1e-12)
    d = rate * t / np.linalg.norm(rate * t)
    along = (k * (xx * d[0] + yy * d[1]) ** 2).sum()
    length = np.linalg.norm(rate * t)
    assert length**2 / 12 <= along <= length**2 / 12 + 0.25
    assert np.array_equal(o.motion_smear_kernel([0.0, 0.0], 1.0), np.ones((1, 1)))


def test_attitude_rate_to_image_rate_signs():
    # Turn the camera by a small angle about its +y axis (frame rotation M2, Schaub and Junkins) and follow a
    # direction fixed in inertial space that started on the boresight: it moves towards -x. About +x: towards +y.
    f = INTR.fx_px
    w_deg = 0.5
    ang = math.radians(w_deg) * 1e-3  # over 1 ms
    m2 = np.array([[math.cos(ang), 0, -math.sin(ang)], [0, 1, 0], [math.sin(ang), 0, math.cos(ang)]])
    m1 = np.array([[1, 0, 0], [0, math.cos(ang), math.sin(ang)], [0, -math.sin(ang), math.cos(ang)]])
    boresight = np.array([0.0, 0.0, 1.0])
    for m, omega in ((m2, [0.0, w_deg]), (m1, [w_deg, 0.0])):
        v = m @ boresight
        moved_px = f * v[:2] / v[2] / 1e-3
        assert np.allclose(o.image_rate_px_per_s(omega, f), moved_px, rtol=1e-5, atol=1e-6)
    assert o.image_rate_px_per_s([0.0, 1.0], f)[0] < 0 and o.image_rate_px_per_s([1.0, 0.0], f)[1] > 0
    with pytest.raises(o.OpticsError, match="attitude_rate"):
        o.image_rate_px_per_s([0.1, 0.2, 0.3], f)
    assert o.roll_smear_px(1.0, 0.01, INTR) == pytest.approx(math.radians(0.01) * math.hypot(256, 256))
