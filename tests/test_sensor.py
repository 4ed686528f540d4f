"""The detector model (renderer/sensor.py) against Poisson statistics, the dark-current law, the cosmic-ray flux and
the fixed-pattern rules of REFERENCE section 5."""

import dataclasses
import math

import numpy as np
import pytest

from marsopnav.renderer import sensor as s

#: Statistical checks accept five standard errors of the estimate: a false alarm rate of ~6e-7 per check.
N_SIGMA = 5.0


def ideal_counter(**kw) -> s.SensorParams:
    """A noiseless, pattern-free 16-bit counter with 1 e-/DN, so that DN = electrons exactly."""
    base = dict(
        exposure_s=1.0,
        gain_e_per_dn=1.0,
        read_noise_e=0.0,
        full_well_e=1e9,
        bit_depth=16,
        black_offset_dn=0,
        dark_current_e_per_s=0.0,
        dsnu_e=0.0,
        prnu_fraction=0.0,
        hot_pixel_fraction=0.0,
        dead_pixel_fraction=0.0,
        cosmic_ray_flux_per_cm2_s=0.0,
        blooming=False,
        temperature_c=25.0,
        dark_ref_temperature_c=25.0,
    )
    base.update(kw)
    return s.SensorParams(**base)


def assert_poisson(counts: np.ndarray, mean_e: float):
    """Sample mean and variance equal ``mean_e`` within N_SIGMA standard errors (Poisson moments: the variance of
    the sample variance is ``(mu + 2 mu^2) / n``)."""
    n = counts.size
    assert counts.mean() == pytest.approx(mean_e, abs=N_SIGMA * math.sqrt(mean_e / n))
    assert counts.var() == pytest.approx(mean_e, abs=N_SIGMA * math.sqrt((mean_e + 2 * mean_e**2) / n))


@pytest.mark.parametrize("mean_e", [5.0, 20000.0])
def test_shot_noise_is_poisson_on_the_mean(mean_e):
    # A Poisson draw *on* the mean: mean and variance both equal the mean. The known bug img += poisson(img) would
    # double the mean; a Gaussian-free counter makes the DN image the electron counts themselves.
    rate = np.full((256, 256), mean_e, np.float32)
    dn, _ = s.expose(rate, ideal_counter(), np.random.default_rng(1))
    assert_poisson(dn.astype(np.float64), mean_e)
    if mean_e == 5.0:
        # The probability of zero electrons, e^-5, within 5 binomial standard errors.
        p0 = math.exp(-5.0)
        assert np.mean(dn == 0) == pytest.approx(p0, abs=N_SIGMA * math.sqrt(p0 * (1 - p0) / dn.size))


@pytest.mark.parametrize("dark_mean_e", [1.5, 6.0])  # the scattered-total path (<= 2 e-) and numpy's sampler
def test_dark_current_is_poisson_with_its_own_mean(dark_mean_e):
    # 3 e-/s for dark_mean_e / 3 s: mean and variance are I t. A draw of I scaled by t would have variance I t^2.
    t = dark_mean_e / 3.0
    p = ideal_counter(dark_current_e_per_s=3.0, exposure_s=t)
    dn, info = s.expose(np.zeros((256, 256), np.float32), p, np.random.default_rng(2))
    assert info["dark_current_e_per_s"] == pytest.approx(3.0)
    assert_poisson(dn.astype(np.float64), dark_mean_e)


def test_mixed_image_uses_both_samplers_consistently():
    # Half the frame dark (dark current only), half lit: each half has its own Poisson statistics.
    rate = np.zeros((256, 256), np.float32)
    rate[:, 128:] = 40.0
    dn, _ = s.expose(rate, ideal_counter(dark_current_e_per_s=1.0), np.random.default_rng(3))
    assert_poisson(dn[:, :128].astype(np.float64), 1.0)
    assert_poisson(dn[:, 128:].astype(np.float64), 41.0)


def test_dark_current_doubles_every_doubling_temperature():
    p = s.SensorParams(dark_current_e_per_s=100.0, dark_ref_temperature_c=20.0, dark_doubling_c=7.0)
    assert s.dark_current_at(p, 20.0) == pytest.approx(100.0)
    assert s.dark_current_at(p, 27.0) == pytest.approx(200.0)
    assert s.dark_current_at(p, 6.0) == pytest.approx(25.0)


def test_same_seed_same_frame():
    p = s.SensorParams(exposure_s=0.01)
    rate = np.random.default_rng(0).uniform(0, 1e6, (64, 64)).astype(np.float32)
    a, ia = s.expose(rate, p, np.random.default_rng(42))
    b, ib = s.expose(rate, p, np.random.default_rng(42))
    c, _ = s.expose(rate, p, np.random.default_rng(43))
    assert np.array_equal(a, b) and ia == ib
    assert not np.array_equal(a, c)


def test_fixed_pattern_belongs_to_the_serial():
    p = s.SensorParams(hot_pixel_fraction=0.01, dead_pixel_fraction=0.01, serial=7)
    f1 = s.fixed_pattern(p, (64, 64))
    f2 = s.fixed_pattern(dataclasses.replace(p), (64, 64))
    other = s.fixed_pattern(dataclasses.replace(p, serial=8), (64, 64))
    for name in ("prnu", "dsnu_e", "hot", "dark_factor", "dead"):
        assert np.array_equal(getattr(f1, name), getattr(f2, name))
        assert not np.array_equal(getattr(f1, name), getattr(other, name))
    # Standardized maps: exactly the configured mean and rms (to float32 rounding, 1e-6 relative).
    assert f1.prnu.mean() == pytest.approx(1.0, abs=1e-6)
    assert f1.prnu.std() == pytest.approx(p.prnu_fraction, rel=1e-4)
    assert f1.dsnu_e.std() == pytest.approx(p.dsnu_e, rel=1e-4)
    assert f1.hot.sum() == round(0.01 * 64 * 64) and f1.dead.sum() == round(0.01 * 64 * 64)
    # A hot pixel's factor is log-normal with median hot_pixel_dark_factor (41 draws: loose 2x band).
    assert 0.5 * p.hot_pixel_dark_factor < np.median(f1.dark_factor[f1.hot]) < 2 * p.hot_pixel_dark_factor
    assert np.all(f1.dark_factor[~f1.hot] == 1.0)


def test_fixed_pattern_is_independent_of_the_frame_generator():
    # Hot pixels show in dark frames at the same places whatever the frame seed, and differ for another serial.
    p = s.SensorParams(
        exposure_s=1.0,
        hot_pixel_fraction=0.005,
        hot_pixel_dark_factor=1000.0,
        hot_pixel_sigma=0.0,
        dark_current_e_per_s=5.0,
        read_noise_e=2.0,
        dsnu_e=0.0,
        cosmic_ray_flux_per_cm2_s=0.0,
        serial=11,
    )
    dark = np.zeros((64, 64), np.float32)
    hot_a = s.expose(dark, p, np.random.default_rng(1))[0] > p.black_offset_dn + 500
    hot_b = s.expose(dark, p, np.random.default_rng(2))[0] > p.black_offset_dn + 500
    hot_c = s.expose(dark, dataclasses.replace(p, serial=12), np.random.default_rng(1))[0] > p.black_offset_dn + 500
    assert hot_a.sum() == round(0.005 * 64 * 64)
    assert np.array_equal(hot_a, hot_b)
    assert not np.array_equal(hot_a, hot_c)
    assert np.array_equal(hot_a, s.fixed_pattern(p, (64, 64)).hot)


def test_dead_pixels_read_the_black_offset_and_output_is_unsigned():
    p = s.SensorParams(exposure_s=0.01, dead_pixel_fraction=0.01)
    rate = np.full((64, 64), 5e5, np.float32)
    dn, info = s.expose(rate, p, np.random.default_rng(0))
    dead = s.fixed_pattern(p, dn.shape).dead
    assert dn.dtype == np.uint16 and info["dead_pixels"] == dead.sum() > 0
    assert np.all(dn[dead] == p.black_offset_dn)
    assert dn.max() <= p.max_dn


def test_adc_clips_at_bit_depth_and_full_well():
    # 8 bits with full well far above the ADC range: the ADC clips at 255; a 16-bit ADC shows the full well.
    rate = np.full((32, 32), 1e9, np.float32)
    p8 = s.SensorParams(
        exposure_s=1.0, bit_depth=8, black_offset_dn=10, gain_e_per_dn=1.0, full_well_e=10000.0, blooming=False
    )
    dn8, info8 = s.expose(rate, p8, np.random.default_rng(0))
    assert np.all(dn8[~s.fixed_pattern(p8, dn8.shape).dead] == 255) and info8["adc_saturated_pixels"] > 0
    p16 = dataclasses.replace(p8, bit_depth=16)
    dn16, info16 = s.expose(rate, p16, np.random.default_rng(0))
    live = ~s.fixed_pattern(p16, dn16.shape).dead
    assert np.all(dn16[live] == 10 + 10000) and info16["saturated_pixels"] == live.sum()


def test_read_noise_stays_two_sided_below_the_black_offset():
    # No clipping at zero before the ADC: dark frames scatter symmetrically about the offset.
    p = ideal_counter(read_noise_e=4.0, black_offset_dn=100)
    dn = s.expose(np.zeros((256, 256), np.float32), p, np.random.default_rng(5))[0].astype(np.float64)
    n = dn.size
    # Rounding a N(100, 4^2) adds 1/12 DN^2 of variance; the mean stays at 100.
    assert dn.mean() == pytest.approx(100.0, abs=N_SIGMA * 4.0 / math.sqrt(n))
    assert dn.var() == pytest.approx(16.0 + 1 / 12, rel=N_SIGMA * math.sqrt(2.0 / n))


def test_blooming_spills_along_the_column_and_conserves_charge():
    e = np.zeros((21, 5), np.float32)
    e[10, 2] = 5 * 100.0
    out, lost = s.bloom(e, 100.0)
    assert lost == 0.0 and out.sum() == pytest.approx(500.0)
    assert np.array_equal(np.flatnonzero(out[:, 2]), np.arange(8, 13)) and np.all(out[8:13, 2] == 100.0)
    assert np.all(out[:, [0, 1, 3, 4]] == 0)
    # At the column's end the charge goes the other way.
    e = np.zeros((21, 1), np.float32)
    e[0, 0] = 350.0
    out, lost = s.bloom(e, 100.0)
    assert lost == 0.0 and out[:, 0].tolist()[:5] == [100.0, 100.0, 100.0, 50.0, 0.0]
    # A column that cannot hold the charge is full, and the rest is lost.
    e = np.zeros((4, 1), np.float32)
    e[1, 0] = 1000.0
    out, lost = s.bloom(e, 100.0)
    assert np.all(out == 100.0) and lost == pytest.approx(600.0)


def test_blooming_in_expose_makes_a_column_streak():
    p = ideal_counter(full_well_e=1000.0, blooming=True)
    rate = np.zeros((41, 41), np.float32)
    rate[20, 20] = 10500.0
    dn, info = s.expose(rate, p, np.random.default_rng(0))
    col = dn[:, 20].astype(np.float64)
    # Poisson(10500) ~ +-5 sigma = 512 e-: the streak is 10 or 11 pixels long, total charge conserved.
    assert 9 <= np.count_nonzero(col == 1000) <= 11 and info["saturated_pixels"] >= 9
    assert np.count_nonzero(dn[:, :20]) == 0 and np.count_nonzero(dn[:, 21:]) == 0
    off = dataclasses.replace(p, blooming=False)
    dn_off, _ = s.expose(rate, off, np.random.default_rng(0))
    assert np.count_nonzero(dn_off) == 1 and dn_off[20, 20] == 1000


def test_cosmic_ray_count_matches_flux_area_time():
    # 100 particles cm^-2 s^-1 on 100 x 100 pixels of 10 um (0.01 cm^2) for 1 s: 1 a frame.
    p = s.SensorParams(cosmic_ray_flux_per_cm2_s=100.0, pixel_pitch_um=10.0)
    assert s.cosmic_ray_count_mean(p, (100, 100), 1.0) == pytest.approx(1.0)
    rng = np.random.default_rng(9)
    n_frames = 4000
    total = sum(s.draw_cosmic_rays(p, (100, 100), 1.0, rng).count for _ in range(n_frames))
    assert total == pytest.approx(n_frames, abs=N_SIGMA * math.sqrt(n_frames))
    # Through expose: the count is recorded in info.
    p2 = dataclasses.replace(p, exposure_s=0.5, cosmic_ray_flux_per_cm2_s=400.0)  # 2 a frame
    counts = [s.expose(np.zeros((100, 100), np.float32), p2, rng)[1]["cosmic_rays"] for _ in range(300)]
    assert np.mean(counts) == pytest.approx(2.0, abs=N_SIGMA * math.sqrt(2.0 / 300))


def test_cosmic_ray_incidence_and_energy_distributions():
    p = s.SensorParams(
        cosmic_ray_flux_per_cm2_s=1e6, pixel_pitch_um=10.0, pixel_depth_um=10.0, cosmic_ray_e_per_um=100.0
    )
    rays = s.draw_cosmic_rays(p, (100, 100), 1.0, np.random.default_rng(4))
    n = rays.count
    assert n > 5000
    # Crossing a plane from an isotropic field: cos(theta) = sqrt(U), mean 2/3, variance 1/2 - 4/9 = 1/18.
    cos_t = np.cos(rays.theta_rad)
    assert cos_t.mean() == pytest.approx(2 / 3, abs=N_SIGMA * math.sqrt(1 / 18 / n))
    # Mean deposit per um of track is the configured mean (Moyal; its variance is (pi^2 / 2) s^2, s = 0.25 mode).
    e_per_um = rays.charge_e * cos_t / p.pixel_depth_um
    mode = 100.0 / (1 + 0.25 * (0.5772156649 + math.log(2)))
    assert e_per_um.mean() == pytest.approx(100.0, abs=N_SIGMA * math.pi / math.sqrt(2) * 0.25 * mode / math.sqrt(n))
    # Heavy upper tail: the most probable value sits well below the mean.
    assert np.median(e_per_um) < 0.95 * e_per_um.mean()
    assert np.allclose(rays.length_px, p.pixel_depth_um * np.tan(rays.theta_rad) / p.pixel_pitch_um)


def test_cosmic_ray_tracks_lengthen_with_incidence():
    p = s.SensorParams(pixel_pitch_um=5.0, pixel_depth_um=10.0)
    lengths, footprints = [], []
    for theta_deg in (0.0, 30.0, 60.0, 75.0):
        theta = np.radians(theta_deg)
        rays = s.CosmicRays(
            np.array([50.0]),
            np.array([50.0]),
            np.array([theta]),
            np.array([0.0]),
            np.array([1000.0]),
            p.pixel_depth_um,
            p.pixel_pitch_um,
        )
        img = s.cosmic_ray_image(rays, (101, 101))
        lengths.append(float(rays.length_px[0]))
        footprints.append(int(np.count_nonzero(img)))
        # All the charge lands on the array (the track is inside it).
        assert img.sum() == pytest.approx(1000.0, rel=1e-5)
    assert lengths == sorted(lengths) and footprints == sorted(footprints)
    assert footprints[0] == 1
    # A track along +x of length L px covers about L + 1 pixels (depth 10 um tan 75 deg / 5 um = 7.46 px).
    assert abs(footprints[-1] - (lengths[-1] + 1)) <= 1


def test_auto_exposure_fills_the_brightest_lit_pixels():
    p = s.SensorParams(auto_exposure_fill=0.8, full_well_e=10000.0, dark_current_e_per_s=0.0, prnu_fraction=0.0)
    rate = np.zeros((100, 100), np.float32)
    rate[30:70, 30:70] = 2e5
    rate[0, 0] = 1e9  # one hot spot: outside the 99.9th percentile of the 1601 lit pixels
    t = s.auto_exposure(rate, p)
    assert t == pytest.approx(0.8 * 10000.0 / 2e5)
    dn, info = s.expose(rate, p, np.random.default_rng(0))
    assert info["auto_exposure"] and info["exposure_s"] == pytest.approx(t)
    # The disk's mean electrons are 8000: DN = offset + 8000 / gain. Shot and read noise and DSNU average over the
    # 1600 pixels to a standard error of sqrt(8000 + 13^2 + 5^2) / 40 = 2.3 e- (0.03 %): 0.2 % is ~7 of them.
    mean_dn = dn[30:70, 30:70].mean()
    assert (mean_dn - p.black_offset_dn) * p.gain_e_per_dn == pytest.approx(8000.0, rel=0.002)
    # Nothing lit: the longest allowed exposure, flagged.
    _, info = s.expose(np.zeros((16, 16), np.float32), p, np.random.default_rng(0))
    assert info["exposure_s"] == p.auto_exposure_max_s and info["auto_exposure_capped"]


def _quiet_colour_camera(**change) -> s.SensorParams:
    """An 8-bit colour camera with every noise source off, so its output is the chain's mean exactly (+- 1/2 DN)."""
    base = dict(
        bit_depth=8, black_offset_dn=10, gain_e_per_dn=40.0, full_well_e=40000.0, read_noise_e=0.0, dsnu_e=0.0,
        prnu_fraction=0.0, dark_current_e_per_s=0.0, hot_pixel_fraction=0.0, dead_pixel_fraction=0.0,
        cosmic_ray_flux_per_cm2_s=0.0, white_balance_rgb=(0.5, 1.0, 2.3), response_gamma=1.45,
        auto_exposure_reference="output", auto_exposure_fill=0.78, auto_exposure_percentile=99.0,
    )  # fmt: skip
    return s.SensorParams(**(base | change))


def test_output_referred_auto_exposure_meters_the_dn_after_gains_and_response_curve():
    """The percentile of the output DN (over all lit sites, G twice) lands on fill x the ADC range above black.

    A ramp of rates in each channel; with no noise the chain is deterministic, so the only slack is the 1/2 DN of the
    rounding and the percentile's interpolation between neighbouring sites of the ramp (0.5 DN apart here): 1 DN."""
    p = _quiet_colour_camera()
    ramp = np.linspace(1e4, 4e4, 64 * 64, dtype=np.float32).reshape(64, 64)
    rgb = np.stack([ramp * 2.0, ramp, ramp * 0.3], axis=-1)  # the R dye sees twice the G light, B a third
    mosaic = s.bayer_mosaic(np.moveaxis(rgb, 2, 0)).astype(np.float32)
    t = s.auto_exposure(rgb, p)
    assert t == pytest.approx(s.auto_exposure(mosaic, p, "rggb"), rel=0.02)  # the mosaic samples the same sites
    dn, info = s.expose(mosaic, p, np.random.default_rng(0), cfa="rggb")
    target_dn = 0.78 * (255 - 10)
    assert abs(np.percentile(dn.astype(float) - 10, 99.0) - target_dn) <= 1.0
    # The raw-well reference puts the brightest sites' rates at 78 % of the well instead, which through the gains,
    # the curve and this ADC range (255 DN is 10,200 e- of a 40,000 e- well) lands nowhere near the output target:
    # here it saturates the ADC.
    dn_well, _ = s.expose(
        mosaic, dataclasses.replace(p, auto_exposure_reference="well"), np.random.default_rng(0), cfa="rggb"
    )
    assert abs(np.percentile(dn_well.astype(float) - 10, 99.0) - target_dn) > 0.2 * target_dn


def test_output_referred_auto_exposure_meters_the_channels_that_can_reach_the_level():
    """R's gain 0.4 tops out below the level (0.95 x 245 DN x 40 e-/DN = 9,310 e- needs 23,275 e- in a 20,000 e-
    well): with G lit as well, G is metered (R plateaus at its well, as a camera metering its output sees it); with
    light in R alone, R's wells are filled to the fill fraction."""
    p = _quiet_colour_camera(
        response_gamma=1.0, auto_exposure_fill=0.95, white_balance_rgb=(0.4, 1.0, 2.3), full_well_e=20000.0
    )
    rgb = np.zeros((32, 32, 3), np.float32)
    rgb[..., 0] = 1e5
    assert s.auto_exposure(rgb, p) == pytest.approx(0.95 * p.full_well_e / 1e5)
    rgb[..., 1] = 5e4
    assert s.auto_exposure(rgb, p) == pytest.approx(0.95 * 245 * 40.0 / 5e4)
    with pytest.raises(s.SensorError, match=r"sensor\.auto_exposure_reference = 'sky'"):
        dataclasses.replace(p, auto_exposure_reference="sky").validate()
    with pytest.raises(s.SensorError, match=r"\(H, W, 3\)"):
        s.auto_exposure(np.moveaxis(rgb, 2, 0), p)


def test_output_referred_auto_exposure_ignores_a_stray_light_veil():
    """A veil of 1 % of the disk's level over the whole frame: the exposure is the same whether the disk fills a
    quarter of the frame or a hundredth of it (without the lit floor the small disk's would be metered at a lower
    percentile of its own sites and come out longer)."""
    p = _quiet_colour_camera(response_gamma=1.0, white_balance_rgb=(1.0, 1.0, 1.0))
    times = []
    for half in (32, 6):
        rate = np.full((128, 128), 1e3, np.float32)
        rate[64 - half : 64 + half, 64 - half : 64 + half] = np.linspace(5e4, 1e5, 4 * half * half).reshape(
            2 * half, 2 * half
        )
        times.append(s.auto_exposure(rate, p))
    assert times[0] == pytest.approx(times[1], rel=0.01)


@pytest.mark.parametrize(
    "change, key",
    [
        ({"gain_e_per_dn": -1.0}, "sensor.gain_e_per_dn"),
        ({"bit_depth": 40}, "sensor.bit_depth"),
        ({"full_well_e": 5.0, "read_noise_e": 10.0}, "sensor.full_well_e"),
        ({"prnu_fraction": 1.5}, "sensor.prnu_fraction"),
        ({"hot_pixel_fraction": -0.1}, "sensor.hot_pixel_fraction"),
        ({"dark_doubling_c": 0.0}, "sensor.dark_doubling_c"),
        ({"black_offset_dn": 300, "bit_depth": 8}, "sensor.black_offset_dn"),
        ({"serial": -3}, "sensor.serial"),
        ({"exposure_s": -1.0}, "sensor.exposure_s"),
    ],
)
def test_bad_parameters_name_the_key(change, key):
    p = dataclasses.replace(s.SensorParams(), **change)
    with pytest.raises(s.SensorError, match=key.replace(".", r"\.")) as err:
        p.validate()
    assert str(next(iter(change.values()))) in str(err.value) or key == "sensor.full_well_e"
    with pytest.raises(s.SensorError):
        s.expose(np.zeros((4, 4), np.float32), p, np.random.default_rng(0))


def test_sensor_table_and_presets():
    assert {"cmos-space", "ccd-space", "paper-basilisk"} <= set(s.list_presets())
    for name in ("cmos-space", "ccd-space"):
        p = s.sensor_params_from_dict({"preset": name})
        # Full well fits the ADC range above the black offset, so the well (not the ADC) saturates first.
        assert p.full_well_e / p.gain_e_per_dn + p.black_offset_dn < p.max_dn
    p = s.sensor_params_from_dict({"preset": "cmos-space", "temperature_c": -10.0})
    assert p.temperature_c == -10.0 and p.full_well_e == 13500.0
    with pytest.raises(s.SensorError, match=r"sensor\.preset"):
        s.load_preset("nonexistent")
    with pytest.raises(s.SensorError, match=r"sensor\.gain"):
        s.sensor_params_from_dict({"gain": 2.0})
    with pytest.raises(s.SensorError, match=r"sensor\.mode"):
        s.sensor_params_from_dict({"preset": "paper-basilisk"})


def test_bayer_mosaic_round_trip():
    rng = np.random.default_rng(0)
    ch = rng.random((3, 6, 8)).astype(np.float32)
    mosaic = s.bayer_mosaic(ch)
    assert mosaic[0, 0] == ch[0, 0, 0] and mosaic[0, 1] == ch[1, 0, 1] and mosaic[1, 0] == ch[1, 1, 0]
    assert mosaic[1, 1] == ch[2, 1, 1]
    assert np.array_equal(s.bayer_mosaic({"R": ch[0], "G": ch[1], "B": ch[2]}), mosaic)
    split = s.bayer_split(mosaic)
    masks = s.bayer_masks(mosaic.shape)
    assert np.array_equal(split[masks], ch[masks]) and np.all(split[~masks] == 0)
    # A uniform colour demosaics to itself.
    flat = s.bayer_mosaic(np.stack([np.full((6, 8), v, np.float32) for v in (0.2, 0.5, 0.9)]))
    assert np.allclose(s.demosaic_bilinear(flat), np.array([0.2, 0.5, 0.9])[:, None, None], atol=1e-6)
