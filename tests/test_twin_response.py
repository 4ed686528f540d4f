"""The twin's camera fit with a non-linear sensor (issue 14): a frame captured through the ``vmc`` sensor with a known
response curve and exposure, and the twin's :func:`refine_camera` recovering them; the veiling glare's energy."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from marsopnav.fidelity.realframe import demosaic
from marsopnav.fidelity.twin import exposure_for_amplitude, refine_camera, twin_psf
from marsopnav.renderer.camera import Intrinsics
from marsopnav.renderer.config_schema import OpticsConfig
from marsopnav.renderer.optics import OpticsError, apply_psf, veiling_glare
from marsopnav.renderer.sensor import bayer_mosaic, expose, load_preset, sensor_params_from_dict
from marsopnav.scenes.errors import UserInputError

SIZE = 96
INTR = Intrinsics(SIZE, SIZE, 200.0, 200.0, (SIZE - 1) / 2, (SIZE - 1) / 2, 0.01)
OPTICS = OpticsConfig(
    psf="core-halo", psf_sigma_px=1.5, halo_fraction=0.2, halo_scale_px=8.0, halo_radius_px=20, veiling_glare=0.03
)


def _scene() -> np.ndarray:
    """A lit disk ``(H, W, 3)`` (e-/s): Lambert shading with the Sun off to +x, a mottled albedo, red-brown colour
    (R / G / B rates 2.1 / 1 / 0.4, like Mars through generic dyes): the brightness spans 0 to the disk's peak."""
    yy, xx = np.mgrid[:SIZE, :SIZE]
    x, y = (xx - 47.5) / 36.0, (yy - 47.5) / 36.0
    z = np.sqrt(np.clip(1.0 - x * x - y * y, 0.0, None))
    sun = np.array([0.6, 0.0, 0.8])
    mu0 = np.where(z > 0, np.clip(x * sun[0] + z * sun[2], 0.0, None), 0.0)
    albedo = 1.0 + 0.15 * np.sin(7 * x) * np.cos(5 * y)
    grey = 4.0e6 * mu0 * albedo
    return np.stack([2.1 * grey, grey, 0.4 * grey], axis=2)


def _vmc() -> dict:
    """The ``vmc`` sensor preset with round white-balance gains of its kind (R 0.5, B 2.3), so that the test does not
    follow each refit of the preset's gains (the fit's spurious vignetting moves with the noise's realisation)."""
    return {**load_preset("vmc"), "white_balance_rgb": [0.5, 1.0, 2.3]}


def _capture(rates: np.ndarray, gamma: float, exposure_s: float, psf):
    """The frame the ``vmc`` sensor records of ``rates`` through ``psf`` (kernel, then veil): demosaiced grey DN."""
    params = sensor_params_from_dict({**_vmc(), "response_gamma": gamma, "exposure_s": exposure_s})
    blurred = [veiling_glare(apply_psf(rates[:, :, k], psf.kernel(1.5)), psf.veiling_glare) for k in range(3)]
    dn, _ = expose(bayer_mosaic(np.stack(blurred)), params, np.random.default_rng(3), cfa="rggb")
    return demosaic(dn).mean(axis=0), params


@pytest.mark.parametrize("gamma", [1.0, 1.6])
def test_refine_camera_recovers_exposure_and_gamma_of_a_non_linear_sensor(gamma):
    # The frame: the vmc sensor (8 bits, 42 e-/DN, full well 20,000 e-, read noise, fixed patterns, its white
    # balance) at a known exposure chosen to put the disk's peak near 200 DN, with response_gamma = gamma.
    psf = twin_psf(OPTICS, None)
    rates = _scene()
    params0 = sensor_params_from_dict(_vmc())
    wb = np.asarray(params0.white_balance_rgb)
    peak = float(np.percentile((rates * wb).max(axis=2), 99.5))
    # exposure at which the peak maps to ~200 DN through FW (t x / FW)^gamma / K
    exposure = params0.full_well_e / peak * (200.0 * params0.gain_e_per_dn / params0.full_well_e) ** (1.0 / gamma)
    frame, params = _capture(rates, gamma, exposure, psf)
    weight = np.ones_like(frame)
    black = float(params.black_offset_dn)
    # gamma held at the truth: the exposure from the fitted amplitude. 1 %: the 8-bit rounding and the noise average
    # out over ~3,000 disk pixels (the amplitude's statistical error is ~0.05 %); what is left is the bilinear
    # demosaic at the limb against the model's smooth channels (measured: under 0.5 %).
    held = refine_camera(rates * wb, frame, INTR, weight, black, psf, 1.5, gamma=gamma)
    assert held.exposure_s(params.full_well_e, params.gain_e_per_dn) == pytest.approx(exposure, rel=0.01)
    # gamma free, from a linear start: the frame's dynamic range (the terminator's fall to 0, the limb's peak) fixes
    # the curve. 0.03 in gamma and 3 % in exposure (the two trade along the valley of the amplitude's scale: an error
    # d gamma moves the exposure by about ln(peak / FW) d gamma / gamma; measured errors are far smaller).
    free = refine_camera(rates * wb, frame, INTR, weight, black, psf, 1.5, gamma=1.0, fit_gamma=True)
    assert free.gamma == pytest.approx(gamma, abs=0.03)
    assert free.exposure_s(params.full_well_e, params.gain_e_per_dn) == pytest.approx(exposure, rel=0.03)
    assert free.vignetting < 0.02 and free.rms_dn < 1.5
    # A linear fit of a gamma-1.6 frame misses the exposure: the reason the twin's fit must know the curve.
    if gamma != 1.0:
        linear = refine_camera(rates * wb, frame, INTR, weight, black, psf, 1.5, gamma=1.0)
        assert abs(linear.exposure_s(params.full_well_e, params.gain_e_per_dn) / exposure - 1.0) > 0.2


def test_exposure_for_amplitude_inverts_the_response_curve():
    # amplitude (x / scale)^gamma = FW (t x / FW)^gamma / K for every x, at the returned t.
    fw, k, scale = 20000.0, 42.0, 3.0e6
    for gamma in (1.0, 1.6, 0.7):
        t = exposure_for_amplitude(180.0, scale, gamma, fw, k)
        x = np.array([0.1, 0.5, 1.0]) * scale
        np.testing.assert_allclose(fw * (t * x / fw) ** gamma / k, 180.0 * (x / scale) ** gamma, rtol=1e-12)


def test_refine_camera_rejects_a_frame_without_pixels_or_black_level():
    psf = twin_psf(OPTICS, None)
    rates, frame = _scene(), np.zeros((SIZE, SIZE))
    with pytest.raises(UserInputError, match="no pixel has weight"):
        refine_camera(rates, frame, INTR, np.zeros_like(frame), 0.0, psf, 1.5)
    with pytest.raises(UserInputError, match="black level"):
        refine_camera(rates, frame, INTR, np.ones_like(frame), float("nan"), psf, 1.5)


def test_veiling_glare_conserves_energy_and_lifts_a_black_spot():
    # ISO 9358's setting: a uniform bright field with a small black spot; the spot reads f of the field (the veiling
    # glare index), the frame's total is unchanged (float32 sums: 1e-6).
    field = np.ones((64, 64), np.float32)
    field[30:34, 30:34] = 0.0
    out = veiling_glare(field, 0.04)
    assert float(out.sum()) == pytest.approx(float(field.sum()), rel=1e-6)
    assert float(out[31, 31]) / float(out[5, 5]) == pytest.approx(0.04 * field.mean() / (0.96 + 0.04 * field.mean()))
    assert veiling_glare(field, 0.0) is not None and np.array_equal(veiling_glare(field, 0.0), field)
    with pytest.raises(OpticsError, match="optics.veiling_glare"):
        veiling_glare(field, 1.0)
    # The twin's PSF applies the veil after the kernel, as the capture does.
    psf = twin_psf(OPTICS, None)
    img = np.zeros((48, 48))
    img[20:28, 20:28] = 1.0
    np.testing.assert_allclose(psf.blur(img, 1.5), veiling_glare(apply_psf(img, psf.kernel(1.5)), 0.03), atol=2e-6)
    assert dataclasses.replace(psf, veiling_glare=0.0).blur(img, 1.5)[0, 0] < 1e-6
