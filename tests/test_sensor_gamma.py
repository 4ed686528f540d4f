"""The sensor's response curve (``[sensor] response_gamma``): 1 leaves every frame bit for bit, a power law on a
flat ramp gives the power law's mean DN, bad values are named."""

import dataclasses

import numpy as np
import pytest

from marsopnav.renderer import sensor as s


def _quiet(**kw):
    """A sensor with no noise but shot noise: no read noise, dark current, fixed patterns or cosmic rays."""
    base = dict(
        exposure_s=1.0,
        read_noise_e=0.0,
        dark_current_e_per_s=0.0,
        dsnu_e=0.0,
        prnu_fraction=0.0,
        hot_pixel_fraction=0.0,
        dead_pixel_fraction=0.0,
        cosmic_ray_flux_per_cm2_s=0.0,
        full_well_e=20000.0,
        gain_e_per_dn=5.0,
        bit_depth=14,
        black_offset_dn=100,
    )
    return s.SensorParams(**{**base, **kw})


def test_gamma_one_is_bit_for_bit_the_linear_sensor(monkeypatch):
    # gamma = 1 must not enter the curve at all (a power of 1 in float arithmetic is not guaranteed to be exact), and
    # a gamma other than 1 must change the frame.
    rate = np.random.default_rng(0).uniform(0, 12000, (48, 40)).astype(np.float32)
    linear = s.SensorParams(exposure_s=0.5)
    bent, _ = s.expose(rate, dataclasses.replace(linear, response_gamma=1.2), np.random.default_rng(5))

    def must_not_run(*args, **kwargs):
        raise AssertionError("response_curve called with gamma = 1")

    monkeypatch.setattr(s, "response_curve", must_not_run)
    a, _ = s.expose(rate, linear, np.random.default_rng(5))
    b, _ = s.expose(rate, dataclasses.replace(linear, response_gamma=1.0), np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, bent)


def test_power_law_on_a_flat_ramp():
    # Ten flat 64 x 64 patches at 5-95 % of full well; the mean DN of each is black + FW (mu / FW)^gamma / K. 0.2 %:
    # shot noise on 4096 pixels of >= 1000 e- (mean error <= 0.05 %) and its convexity bias gamma (gamma - 1) / (2 mu)
    # (<= 0.02 %), plus the half-DN rounding.
    gamma, fw, k = 1.46, 20000.0, 5.0
    levels = np.linspace(0.05, 0.95, 10) * fw
    rate = np.repeat(levels, 64)[None, :].repeat(64, axis=0).astype(np.float32)
    dn, _ = s.expose(rate, _quiet(response_gamma=gamma), np.random.default_rng(1))
    means = dn.astype(float).reshape(64, 10, 64).mean(axis=(0, 2)) - 100
    np.testing.assert_allclose(means, fw * (levels / fw) ** gamma / k, rtol=2e-3)
    assert s.response_curve(np.array([-100.0, 0.0, fw]), gamma, fw).tolist() == pytest.approx(
        [-fw * (100 / fw) ** gamma, 0.0, fw]
    )


@pytest.mark.parametrize("bad", [0.0, -1.0, 7.0, float("nan"), True])
def test_bad_gamma_is_named(bad):
    with pytest.raises(s.SensorError, match="sensor.response_gamma"):
        s.SensorParams(response_gamma=bad).validate()


def test_the_key_reaches_the_sensor_from_the_config():
    from helpers import setup_from

    _, setup = setup_from({"sensor": {"response_gamma": 1.4}})
    assert setup.sensor.response_gamma == 1.4
