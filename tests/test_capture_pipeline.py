"""The render -> optics -> sensor chain: colour filter array channels, the Bayer mosaic, Basilisk's colour mode."""

import numpy as np
import pytest
from helpers import setup_from

from marsopnav.renderer.sensor import bayer_masks
from marsopnav.scenes.spectra import GRID_NM, generic_cfa_transmissions, solar_irradiance_1au, spectral_response

#: Monte-Carlo noise of 64-spp channel ratios at one pixel, and the electron image's spectral weights.
RATIO_REL = 0.01


def _cfa_setup(variant, sensor=None, spectrum="flat"):
    over = {
        "scene": {
            "albedo_map": "none",
            "reflectance_spectrum": spectrum,
            "photometry": "lambert",
            "albedo": 0.3,
            "sun_direction": [1.0, 0.0, 0.0],
            "sun_distance_au": 1.5,
        },
        "camera": {"orbit": None, "position_km": [20000.0, 0.0, 0.0], "resolution_px": [33, 33], "cfa": "rggb"},
        "render": {"variant": variant, "spp": 64},
    }
    if sensor is not None:
        over["sensor"] = sensor
    return setup_from(over)[1]


def test_cfa_channels_follow_their_responses(fast_variant):
    setup = _cfa_setup(fast_variant)
    res = setup.render()
    assert res.electrons_per_s.shape == (33, 33, 3)
    # Grey Lambert surface at the sub-solar point: electrons_k ~ integral E(lambda) R_k(lambda) lambda d(lambda).
    resp = generic_cfa_transmissions() * spectral_response("default")
    expected = (resp * solar_irradiance_1au() * GRID_NM).sum(axis=1)
    got = res.electrons_per_s[16, 16]
    assert got[0] / got[2] == pytest.approx(expected[0] / expected[2], rel=RATIO_REL)
    assert got[1] / got[2] == pytest.approx(expected[1] / expected[2], rel=RATIO_REL)


def test_bayer_mosaic_reaches_the_sensor(fast_variant):
    setup = _cfa_setup(
        fast_variant,
        sensor={
            "read_noise_e": 1.0,
            "dsnu_e": 0.0,
            "prnu_fraction": 0.0,
            "hot_pixel_fraction": 0.0,
            "dead_pixel_fraction": 0.0,
            "cosmic_ray_flux_per_cm2_s": 0.0,
        },
        spectrum="mars",
    )
    res = setup.render()
    shot = setup.capture(res, np.random.default_rng(1))
    assert shot.image.shape == (33, 33) and shot.image.dtype == np.uint16 and shot.columns["cfa"] == "rggb"
    masks = bayer_masks((33, 33))
    disk = res.electrons_per_s.sum(axis=2) > 0.5 * res.electrons_per_s.sum(axis=2).max()
    black = setup.sensor.black_offset_dn
    signal = shot.image.astype(float) - black
    r = signal[masks[0] & disk].mean()
    b = signal[masks[2] & disk].mean()
    er = res.electrons_per_s[:, :, 0][masks[0] & disk].mean()
    eb = res.electrons_per_s[:, :, 2][masks[2] & disk].mean()
    assert r / b == pytest.approx(er / eb, rel=0.03)  # shot noise on ~100 pixels
    assert r / b > 2.0  # Mars is red


def test_basilisk_mode_keeps_colour(fast_variant):
    setup = _cfa_setup(fast_variant, sensor={"preset": "paper-basilisk"}, spectrum="mars")
    shot = setup.capture(setup.render(), np.random.default_rng(0))
    assert shot.image.shape == (33, 33, 3) and shot.image.dtype == np.uint8
    lit = shot.image.sum(axis=2) > 200
    assert shot.image[lit, 0].mean() > shot.image[lit, 2].mean()  # RGB order, red brighter


def test_mono_capture_black_level_and_dark_signal(fast_variant):
    # Looking away from Mars (a bright disk exposed 0.5 s would bloom over the whole frame).
    over = {
        "camera": {
            "resolution_px": [48, 48],
            "orbit": None,
            "position_km": [20000.0, 0.0, 0.0],
            "look_at_km": [20000.0, 0.0, 10000.0],
            "up": [1.0, 0.0, 0.0],
        },
        "render": {"variant": fast_variant, "spp": 4},
        "sensor": {
            "exposure_s": 0.5,
            "dark_current_e_per_s": 200.0,
            "temperature_c": 25.0,
            "dark_ref_temperature_c": 25.0,
            "hot_pixel_fraction": 0.0,
            "cosmic_ray_flux_per_cm2_s": 0.0,
        },
    }
    _, setup = setup_from(over)
    res = setup.render()
    shot = setup.capture(res, np.random.default_rng(3))
    sky = res.electrons_per_s == 0
    assert sky.all()
    s = setup.sensor
    # Dark sky reads the black offset plus the dark charge (100 e- here) over the gain.
    expected = s.black_offset_dn + 200.0 * 0.5 / s.gain_e_per_dn
    assert shot.image[sky].mean() == pytest.approx(expected, abs=1.0)
    assert shot.columns["exposure_s"] == 0.5 and not shot.columns["sensor_auto_exposure"]
