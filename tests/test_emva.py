"""The EMVA 1288 analysis (renderer/emva.py) recovers the parameters the simulated sensor was configured with."""

import math

import numpy as np
import pytest

from marsopnav.renderer import emva
from marsopnav.renderer import sensor as s

#: The issue's tolerance for every recovered parameter. The statistical precision of the simulated measurement
#: (96 x 96 px, 89 exposures, 16-frame stacks) is about 1 % for K and the spatial terms, so 3 % holds with a
#: margin (measured over six seeds: at most 1.5 %); the saturation capacity carries EMVA's own bias (below).
EMVA_REL = 0.03

#: A test sensor: hot and dead pixels at 0.2 % each to exercise their exclusion, warmer than its dark-current
#: reference to exercise the temperature law, blooming on and a cosmic-ray flux (which the characterization turns off).
SENSOR = s.SensorParams(
    gain_e_per_dn=5.0,
    read_noise_e=8.0,
    full_well_e=20000.0,
    bit_depth=12,
    black_offset_dn=100,
    dark_current_e_per_s=150.0,
    dark_ref_temperature_c=20.0,
    dark_doubling_c=7.0,
    temperature_c=27.0,
    dsnu_e=10.0,
    prnu_fraction=0.005,
    hot_pixel_fraction=0.002,
    hot_pixel_dark_factor=20.0,
    hot_pixel_sigma=0.3,
    dead_pixel_fraction=0.002,
    cosmic_ray_flux_per_cm2_s=5.0,
    blooming=True,
    serial=1288,
)
SHAPE = (96, 96)


@pytest.fixture(scope="module")
def result():
    return emva.characterize(SENSOR, np.random.default_rng(2021), shape=SHAPE)


def test_recovers_gain_and_read_noise(result):
    assert result.gain_e_per_dn == pytest.approx(SENSOR.gain_e_per_dn, rel=EMVA_REL)
    assert result.system_gain_dn_per_e == pytest.approx(1.0 / result.gain_e_per_dn)
    assert result.read_noise_e == pytest.approx(SENSOR.read_noise_e, rel=EMVA_REL)


def test_recovers_dark_current_and_its_doubling(result):
    # At 27 C the mean dark current is twice the 20 C reference: 300 e-/s (hot pixels excluded).
    assert s.dark_current_at(SENSOR) == pytest.approx(300.0)
    assert result.dark_current_e_per_s == pytest.approx(300.0, rel=EMVA_REL)
    assert result.dark_doubling_c == pytest.approx(SENSOR.dark_doubling_c, rel=EMVA_REL)


def test_recovers_dsnu_and_prnu(result):
    assert result.dsnu_e == pytest.approx(SENSOR.dsnu_e, rel=EMVA_REL)
    assert result.prnu_fraction == pytest.approx(SENSOR.prnu_fraction, rel=EMVA_REL)


def test_recovers_full_well(result):
    # The well: the plateau of the mean signal past saturation.
    assert result.full_well_e == pytest.approx(SENSOR.full_well_e, rel=EMVA_REL)
    # EMVA's saturation capacity, the variance peak, comes before the well is full: once the upper tail of the pixel
    # signal clips, about 2-4 of its standard deviations below the well (temporal, PRNU, DSNU and read noise: 175 e-
    # here), and the flat top of the curve makes its position noisy by about 1 %. 6 sigma bounds it.
    fw = SENSOR.full_well_e
    sigma_px = math.sqrt(fw + SENSOR.read_noise_e**2 + (SENSOR.prnu_fraction * fw) ** 2 + SENSOR.dsnu_e**2)
    assert fw - 6 * sigma_px < result.saturation_capacity_e < result.full_well_e


def test_defect_pixels_are_found_from_the_frames(result):
    truth = s.fixed_pattern(SENSOR, SHAPE)
    bad = truth.hot | truth.dead
    # 18 hot (20x the dark current, tight spread) and 18 dead pixels: all found, and few good pixels lost.
    assert np.all(result.defects[bad])
    assert np.count_nonzero(result.defects & ~bad) <= 5


def test_photon_transfer_is_linear_up_to_saturation(result):
    # The fitted points follow sigma^2 - sigma_dark^2 = K (mu - mu_dark) to within their statistical scatter
    # (relative standard error of a variance from N = 9180 pixel pairs: sqrt(2 / N) = 1.5 %; 5 sigma).
    x = result.mu_y_dn - result.mu_y_dark_dn
    y = result.var_y_dn2 - result.var_y_dark_dn2
    fit = result.fit_mask & (x > 0.1 * x[result.saturation_index])
    resid = (y[fit] - result.system_gain_dn_per_e * x[fit] - result.ptc_intercept_dn2) / y[fit]
    assert np.abs(resid).max() < 5 * math.sqrt(2.0 / (SHAPE[0] * SHAPE[1]))
    assert x[result.fit_mask].max() <= emva.PTC_FIT_FRACTION * x[result.saturation_index]
    # SNR at 50 % of saturation follows mu_e / sqrt(sigma_d^2 + mu_e): shot-noise limited.
    k = int(np.argmin(np.abs(result.mu_e - 0.5 * result.saturation_capacity_e)))
    mu_e = result.mu_e[k]
    assert result.snr[k] == pytest.approx(mu_e / math.sqrt(SENSOR.read_noise_e**2 + mu_e), rel=EMVA_REL)


def test_pair_and_stack_statistics():
    # Two frames of known temporal variance 4 on a fixed pattern of spatial variance 100: the pair difference
    # removes the pattern; the stack splits spatial from temporal.
    rng = np.random.default_rng(0)
    pattern = 50.0 + 10.0 * rng.standard_normal((200, 200))
    frames = pattern + 2.0 * rng.standard_normal((16, 200, 200))
    mu, var = emva.pair_stats(frames[:2])
    n = pattern.size
    assert mu == pytest.approx(pattern.mean(), abs=5 * 2.0 / math.sqrt(2 * n))
    assert var == pytest.approx(4.0, rel=5 * math.sqrt(2.0 / n))
    mean, spatial, temporal = emva.stack_stats(frames)
    assert temporal == pytest.approx(4.0, rel=5 * math.sqrt(2.0 / (15 * n)))
    assert spatial == pytest.approx(pattern.var(ddof=1), rel=5 * math.sqrt(2.0 / n) * 4.0 / 100.0 / 16 + 1e-3)


def test_doubling_formula():
    assert emva.dark_doubling_c(100.0, 20.0, 400.0, 34.0) == pytest.approx(7.0)


def test_report_and_plot(result, tmp_path):
    rows = emva.comparison_rows(result, SENSOR)
    names = [r["parameter"] for r in rows]
    assert names[:6] == [
        "gain_e_per_dn",
        "read_noise_e",
        "dark_current_e_per_s",
        "dsnu_e",
        "prnu_fraction",
        "full_well_e",
    ]
    assert all(abs(r["error_percent"]) < 100 * EMVA_REL for r in rows if not r["parameter"].startswith("saturation"))
    path = tmp_path / "ptc.png"
    emva.plot_photon_transfer(result, path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulated_frames_are_lab_frames():
    flats = emva.simulate_flat_frames(SENSOR, 1e5, 0.01, 3, np.random.default_rng(0), (16, 16))
    darks = emva.simulate_dark_frames(SENSOR, 0.01, 2, np.random.default_rng(0), (16, 16))
    assert flats.shape == (3, 16, 16) and flats.dtype == np.uint16 and darks.shape == (2, 16, 16)
    assert flats.mean() > darks.mean() + 0.5 * 1e3 / SENSOR.gain_e_per_dn
