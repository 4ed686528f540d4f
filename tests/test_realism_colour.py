"""White balance in the sensor chain (renderer/sensor.py, issue 14 part 4): per-channel gains on a Bayer sensor's
sites before the ADC."""

import dataclasses

import numpy as np
import pytest

from marsopnav.renderer import sensor as s
from marsopnav.renderer.camera import Intrinsics
from marsopnav.renderer.capture import PhysicalDetector

SHAPE = (64, 64)
#: Mean DN above the black offset of ~1000 sites: the same noise draws scaled by g, then rounded: the rounding error
#: of each site is within 1/2 DN, its mean over 1000 sites within ~0.02 DN; at ~400 DN that is 5e-5. 1e-3 is loose.
MEAN_REL = 1e-3


def _params(**kw) -> s.SensorParams:
    base = s.sensor_params_from_dict({"preset": "cmos-space", "exposure_s": 0.01, "blooming": False})
    return dataclasses.replace(base, **kw).validate()


def _rate() -> np.ndarray:
    rng = np.random.default_rng(3)
    return (1.5e5 * (0.8 + 0.4 * rng.random(SHAPE))).astype(np.float32)


def test_unit_gains_change_nothing():
    rate = _rate()
    plain, _ = s.expose(rate, _params(), np.random.default_rng(7), cfa="rggb")
    unit, _ = s.expose(rate, _params(white_balance_rgb=(1.0, 1.0, 1.0)), np.random.default_rng(7), cfa="rggb")
    mono, _ = s.expose(rate, _params(), np.random.default_rng(7))
    assert np.array_equal(plain, unit) and np.array_equal(plain, mono)


def test_a_gain_scales_its_channels_sites():
    rate = _rate()
    p = _params()
    gains = (1.6, 1.0, 0.7)
    ref, _ = s.expose(rate, p, np.random.default_rng(11), cfa="rggb")
    wb, _ = s.expose(rate, dataclasses.replace(p, white_balance_rgb=gains), np.random.default_rng(11), cfa="rggb")
    assert ref.max() < p.max_dn and wb.max() < p.max_dn  # below the ADC's top code: no clipping
    masks = s.bayer_masks(SHAPE)
    for k, g in enumerate(gains):
        before = ref[masks[k]].astype(np.float64).mean() - p.black_offset_dn
        after = wb[masks[k]].astype(np.float64).mean() - p.black_offset_dn
        assert after == pytest.approx(g * before, rel=MEAN_REL)
    assert np.array_equal(ref[masks[1]], wb[masks[1]])  # a gain of 1 leaves the G sites bit-identical


def test_gains_reach_the_adc_top_code_and_bad_gains_are_named():
    p = _params()
    rate = _rate()
    wb, _ = s.expose(
        rate, dataclasses.replace(p, white_balance_rgb=(40.0, 1.0, 1.0)), np.random.default_rng(0), cfa="rggb"
    )
    assert np.all(wb[s.bayer_masks(SHAPE)[0]] == p.max_dn)
    with pytest.raises(s.SensorError, match="white_balance_rgb"):
        s.expose(rate, dataclasses.replace(p, white_balance_rgb=(2.0, 1.0, 1.0)), np.random.default_rng(0))
    for bad in ((1.0, 0.0, 1.0), (1.0, 1.0), (1.0, float("nan"), 1.0), (True, 1.0, 1.0)):
        with pytest.raises(s.SensorError, match="white_balance_rgb"):
            dataclasses.replace(p, white_balance_rgb=bad).validate()
    table = {"preset": "cmos-space", "white_balance_rgb": [0.5, 1, 2.0]}
    assert s.sensor_params_from_dict(table).white_balance_rgb == (0.5, 1, 2.0)


def test_colour_capture_applies_the_gains():
    intr = Intrinsics.from_fov(SHAPE, (10.0, 10.0), 20.0)
    rgb = np.stack([_rate()] * 3, axis=2)
    p = _params()
    zero = np.zeros(3)
    ref, cols = PhysicalDetector(p).record(rgb, intr, zero, np.random.default_rng(5))
    wb, _ = PhysicalDetector(dataclasses.replace(p, white_balance_rgb=(1.0, 1.0, 0.5))).record(
        rgb, intr, zero, np.random.default_rng(5)
    )
    assert cols["cfa"] == "rggb"
    b = s.bayer_masks(SHAPE)[2]
    ratio = (wb[b].mean() - p.black_offset_dn) / (ref[b].mean() - p.black_offset_dn)
    assert ratio == pytest.approx(0.5, rel=MEAN_REL)
