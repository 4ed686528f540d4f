"""The core-halo PSF (renderer/optics.py, issue 14 part 2) against its closed forms: energy normalization, the
halo's share of the energy, the Moffat and exponential encircled energies, and the FFT convolution against a direct
one."""

from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from marsopnav.renderer import optics as o
from marsopnav.renderer import setup
from marsopnav.renderer.camera import Intrinsics
from marsopnav.renderer.config_schema import OpticsConfig

#: The issue's limit for the kernel's sum (float64 sums of ~1e5 terms are exact to ~1e-13; 1e-6 is the issue's).
KERNEL_SUM_ABS = 1e-6
#: Energy in pixels whose centre lies within R against the closed-form disk integral: the pixels straddling the
#: circle are counted whole or not at all (the Gauss circle problem), an error of order h(R) R / EE(R) that is
#: below 0.4 % from R = 10 px for these profiles (measured 0.34 % worst); 0.5 % leaves a margin.
ENCIRCLED_REL = 0.005
#: float32 images through float32 FFTs: about 1e-6 of the image's largest value.
FFT_ABS = 1e-5


def _radius_grid(radius_px: int) -> np.ndarray:
    c = np.arange(-radius_px, radius_px + 1)
    return np.hypot(c[:, None], c[None, :])


def test_core_halo_sums_to_one_and_the_halo_holds_its_fraction():
    core = o.gaussian_psf(1.5)
    for f in (0.0, 0.03, 0.2):
        k = o.core_halo_psf(core, f, halo_scale_px=4.0, halo_power=3.0, halo_radius_px=60)
        assert k.shape == (121, 121)
        assert k.sum() == pytest.approx(1.0, abs=KERNEL_SUM_ABS)
        assert k.min() >= 0.0
        # The core (sigma 1.5 px, cut at 4 sigma = 6 px) is 0 beyond its corners (6 sqrt 2 = 8.5 px): all energy
        # there is the halo's, and it is f times the halo's own share beyond 9 px (closed form).
        rr = _radius_grid(60)
        outside = k[rr > 9.0].sum()
        ee = o.halo_encircled_energy
        halo_share = 1.0 - ee(9.0, 4.0, 3.0) / ee(60, 4.0, 3.0)
        assert outside == pytest.approx(f * halo_share, rel=ENCIRCLED_REL, abs=1e-15)
        # Subtracting the core's (1 - f) leaves exactly the halo's f.
        padded = np.pad(core, 60 - core.shape[0] // 2)
        assert (k - (1.0 - f) * padded).sum() == pytest.approx(f, abs=KERNEL_SUM_ABS)


@pytest.mark.parametrize(
    ("profile", "scale_px", "power"), [("power", 4.0, 3.0), ("power", 2.0, 2.5), ("exponential", 6.0, 3.0)]
)
def test_halo_encircled_energy_matches_the_closed_form(profile, scale_px, power):
    radius = 80
    h = o.halo_psf(scale_px, power, profile, radius)
    assert h.sum() == pytest.approx(1.0, abs=KERNEL_SUM_ABS)
    rr = _radius_grid(radius)
    total = o.halo_encircled_energy(radius, scale_px, power, profile)
    for r_in in (10.5, 20.5, 40.5):
        expected = o.halo_encircled_energy(r_in, scale_px, power, profile) / total
        assert h[rr <= r_in].sum() == pytest.approx(expected, rel=ENCIRCLED_REL)
    # Far out the power law falls as r^-p: the ratio of two pixels on the row follows it to the pixel integration
    # (second order in 1/r, < 0.1 % at 30 px).
    if profile == "power":
        row = h[radius, radius:]
        assert row[60] / row[30] == pytest.approx(
            ((1 + (60 / scale_px) ** 2) / (1 + (30 / scale_px) ** 2)) ** (-power / 2), rel=1e-3
        )


def test_wide_kernel_fft_equals_direct_convolution():
    rng = np.random.default_rng(1)
    img = np.zeros((48, 64), np.float32)
    img[10:30, 20:50] = rng.random((20, 30)).astype(np.float32) * 100.0
    k = o.core_halo_psf(o.gaussian_psf(1.0), 0.1, halo_scale_px=3.0, halo_power=2.5, halo_radius_px=20)
    assert max(k.shape) > o.DIRECT_MAX_SIDE_PX  # the FFT path
    ref = ndimage.convolve(img.astype(np.float64), k, mode="constant", cval=0.0)
    out = o.apply_psf(img, k)
    assert out.dtype == np.float32 and out.shape == img.shape
    assert np.allclose(out, ref, atol=FFT_ABS * float(img.max()))
    assert out.min() >= 0.0
    # An asymmetric kernel checks the orientation (convolution, not correlation) on the FFT path too.
    a = rng.random((15, 15))
    a /= a.sum()
    ref = ndimage.convolve(img.astype(np.float64), a, mode="constant", cval=0.0)
    assert np.allclose(o.apply_psf(img, a), ref, atol=FFT_ABS * float(img.max()))
    # The FFT pads each side to h + k // 2 only (the wrapped terms fall outside the output window): exact also for
    # kernels wider than the image, non-square ones included.
    for shape, kshape in (((30, 20), (61, 61)), ((17, 33), (13, 25)), ((64, 40), (101, 9))):
        small = rng.random(shape).astype(np.float32)
        k = rng.random(kshape)
        k /= k.sum()
        ref = ndimage.convolve(small.astype(np.float64), k, mode="constant", cval=0.0)
        assert np.allclose(o.apply_psf(small, k), ref, atol=FFT_ABS)


def test_core_halo_from_the_optics_table():
    intr = Intrinsics.from_fov((64, 64), (10.0, 10.0), 40.0)
    oc = OpticsConfig(psf="core-halo", psf_sigma_px=2.0, halo_fraction=0.05, halo_scale_px=3.0, halo_radius_px=40)
    k = setup._optics_setup(oc, intr, 600.0, 5.0, Path(".")).psf_kernel
    assert k.shape == (81, 81) and k.sum() == pytest.approx(1.0, abs=KERNEL_SUM_ABS)
    airy = OpticsConfig(psf="core-halo", psf_core="airy", halo_fraction=0.05, halo_radius_px=40)
    assert setup._optics_setup(airy, intr, 600.0, 5.0, Path(".")).psf_kernel.shape == (81, 81)
    with pytest.raises(ValueError, match="halo_power"):
        OpticsConfig(psf="core-halo", halo_power=2.0)
    with pytest.raises(ValueError, match="halo_fraction"):
        OpticsConfig(psf="core-halo", halo_fraction=1.0)
    with pytest.raises(o.OpticsError, match="halo_profile"):
        o.halo_psf(3.0, 3.0, "gaussian")
