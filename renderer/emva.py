"""EMVA 1288 characterization of a sensor, as a lab would do it: simulate flat and dark frames, then analyze them.

The analysis follows the linear camera model of EMVA 1288 Release 4.0 Linear (European Machine Vision Association,
2021; the same model as Release 3.1, section 2) and Janesick's photon-transfer method (*Photon Transfer*, SPIE 2007):

* mean ``mu_y = mu_y.dark + K mu_e``; temporal variance ``sigma_y^2 = K^2 sigma_d^2 + sigma_q^2 + K (mu_y - mu_y.dark)``
  with ``sigma_q^2 = 1/12`` DN^2 (quantization) and ``K`` the system gain in DN/e- (``gain_e_per_dn = 1 / K``);
* temporal variance from a pair of frames ``A``, ``B`` at one setting:
  ``sigma_y^2 = mean((A - B - mean(A - B))^2) / 2`` (Release 4.0 Linear), which removes every fixed pattern;
* ``K``: slope of ``sigma_y^2 - sigma_y.dark^2`` against ``mu_y - mu_y.dark`` over the points up to 70 % of the
  saturation signal (linear least squares with an intercept);
* saturation: the point of maximum temporal variance (the photon transfer curve turns over as pixels clip);
  saturation capacity ``mu_e.sat = (mu_y.sat - mu_y.dark) / K``. The variance peaks before the mean reaches full
  well, once the upper tail of the pixels (temporal noise, PRNU, DSNU, dark charge) starts to clip: ``mu_e.sat`` lies
  about two to four standard deviations of the pixel signal below the full well, a few percent (measured here: -1.6 %
  for a 20,000 e- well without PRNU, -2 to -4 % with 0.5 % PRNU, about -4 % with 1 %), and the flat top of the curve
  makes its position noisy on small frames. The full well itself is measured as the plateau of the mean
  signal, ``max (mu_y - mu_y.dark) / K`` over a sweep that goes past saturation (not an EMVA 1288 quantity; it is the
  clip level when the well, not the ADC, saturates first);
* dark current: slope of ``mu_y.dark`` against the exposure time, divided by ``K``; temporal dark noise
  ``sigma_d = sqrt(sigma_y.dark^2(t = 0) - 1/12) / K`` with ``sigma_y.dark^2(t = 0)`` the intercept of the dark
  variance's linear fit against exposure (which takes the dark current's shot noise out);
* DSNU1288 = ``s_y.dark / K`` and PRNU1288 = ``sqrt(s_y.50^2 - s_y.dark^2) / (mu_y.50 - mu_y.dark)``, with ``s_y^2`` the
  spatial variance of the mean of ``L`` frames less its temporal part ``sigma_y^2 / L`` (Release 4.0 Linear),
  from dark and flat stacks at the exposure that gives about 50 % of saturation;
* the dark current's doubling temperature from two temperatures: ``T_d = (T_2 - T_1) / log2(I_2 / I_1)``.

Defect pixels: EMVA 1288 reports defect pixels separately from the means. Here the analysis finds them *from the
frames* (never from the simulator's truth) and leaves them out of every estimate, temporal and spatial: hot pixels
(dark-signal growth over the sweep, or offset in the dark stack, more than 6 robust sigma above the median) and dead
pixels (flat response below half the median). A 6-sigma cut drops about 2e-9 of a Gaussian population, so the
estimates are unbiased for the remaining pixels. :func:`characterize` turns the cosmic-ray flux off (frames with a
hit would be rejected or repeated in a lab); frames from elsewhere are analyzed as they are.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .sensor import SensorParams, expose

#: Sigma (robust, from the median absolute deviation) beyond which a pixel is a defect.
DEFECT_SIGMA = 6.0
#: EMVA 1288: the photon-transfer fit uses the points up to this fraction of the saturation signal.
PTC_FIT_FRACTION = 0.7
_MAD_TO_SIGMA = 1.4826


def simulate_flat_frames(
    params: SensorParams,
    electrons_per_s: float,
    exposure_s: float,
    n_frames: int,
    rng: np.random.Generator,
    shape: tuple[int, int] = (64, 64),
) -> np.ndarray:
    """``n_frames`` frames of a uniform illumination of ``electrons_per_s`` per pixel, ``(n, H, W)`` uint16 DN."""
    rate = np.full(shape, float(electrons_per_s), np.float32)
    return np.stack([expose(rate, params, rng, exposure_s=float(exposure_s))[0] for _ in range(int(n_frames))])


def simulate_dark_frames(
    params: SensorParams, exposure_s: float, n_frames: int, rng: np.random.Generator, shape: tuple[int, int] = (64, 64)
) -> np.ndarray:
    """``n_frames`` dark frames (no light) of ``exposure_s``, ``(n, H, W)`` uint16 DN."""
    return simulate_flat_frames(params, 0.0, exposure_s, n_frames, rng, shape)


def pair_stats(pair: np.ndarray, mask: np.ndarray | None = None) -> tuple[float, float]:
    """Mean (DN) and temporal variance (DN^2) of a pair of frames ``(2, H, W)`` over the pixels of ``mask``:
    ``mu = (mean A + mean B) / 2``, ``sigma^2 = var(A - B) / 2`` (EMVA 1288 Release 4.0 Linear)."""
    a = pair[0].astype(np.float64)
    b = pair[1].astype(np.float64)
    if mask is not None:
        a, b = a[mask], b[mask]
    d = a - b
    return float(0.5 * (a.mean() + b.mean())), float(0.5 * np.mean((d - d.mean()) ** 2))


def stack_stats(stack: np.ndarray, mask: np.ndarray | None = None) -> tuple[float, float, float]:
    """Mean (DN), spatial variance with the temporal part removed (DN^2) and temporal variance (DN^2) of a stack of
    ``L`` frames ``(L, H, W)`` at one setting: ``s_y^2 = var_pixels(mean_frames) - sigma_y^2 / L`` with ``sigma_y^2``
    the pixel-averaged variance across frames (EMVA 1288 Release 4.0 Linear)."""
    s = stack.astype(np.float64)
    n = s.shape[0]
    if n < 2:
        raise ValueError(f"a stack needs at least 2 frames, got {n}")
    mean_img = s.mean(axis=0)
    var_img = s.var(axis=0, ddof=1)
    if mask is not None:
        mean_img, var_img = mean_img[mask], var_img[mask]
    temporal = float(var_img.mean())
    return float(mean_img.mean()), float(mean_img.var(ddof=1) - temporal / n), temporal


def _robust_sigma(x: np.ndarray) -> float:
    med = np.median(x)
    return max(_MAD_TO_SIGMA * float(np.median(np.abs(x - med))), 1e-12)


def defect_mask(
    dark_short: np.ndarray,
    dark_long: np.ndarray,
    flat: np.ndarray,
    dark: np.ndarray,
    dark_stack_mean: np.ndarray | None = None,
) -> np.ndarray:
    """Defect pixels found from the frames, ``(H, W)`` bool (True = defect): hot where the dark signal grows between
    the mean images ``dark_short`` and ``dark_long`` (or ``dark_stack_mean`` is offset) by more than
    :data:`DEFECT_SIGMA` robust sigmas above the median, dead where the response ``flat - dark`` is below half the
    median response."""
    growth = dark_long - dark_short
    hot = growth - np.median(growth) > DEFECT_SIGMA * _robust_sigma(growth)
    if dark_stack_mean is not None:
        hot |= dark_stack_mean - np.median(dark_stack_mean) > DEFECT_SIGMA * _robust_sigma(dark_stack_mean)
    response = flat - dark
    dead = response < 0.5 * np.median(response)
    return hot | dead


@dataclass
class EmvaResult:
    """Measured EMVA 1288 parameters and the curves behind them (one entry per exposure of the sweep)."""

    gain_e_per_dn: float
    system_gain_dn_per_e: float
    read_noise_e: float
    dark_current_e_per_s: float
    dsnu_e: float
    prnu_fraction: float
    saturation_capacity_e: float
    full_well_e: float
    dynamic_range_db: float
    snr_max_db: float
    defect_pixels: int
    exposure_s: np.ndarray
    mu_y_dn: np.ndarray
    mu_y_dark_dn: np.ndarray
    var_y_dn2: np.ndarray
    var_y_dark_dn2: np.ndarray
    mu_e: np.ndarray
    snr: np.ndarray
    fit_mask: np.ndarray
    saturation_index: int
    ptc_intercept_dn2: float
    #: The defect pixels left out, ``(H, W)`` bool.
    defects: np.ndarray
    dark_doubling_c: float | None = None
    temperature_c: float | None = None
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """The scalar results, keyed like the :class:`~marsopnav.renderer.sensor.SensorParams` they measure."""
        keys = [
            "gain_e_per_dn",
            "system_gain_dn_per_e",
            "read_noise_e",
            "dark_current_e_per_s",
            "dsnu_e",
            "prnu_fraction",
            "saturation_capacity_e",
            "full_well_e",
            "dynamic_range_db",
            "snr_max_db",
            "defect_pixels",
            "dark_doubling_c",
            "temperature_c",
        ]
        return {k: getattr(self, k) for k in keys}


def analyze(
    exposures_s,
    flat_pairs: np.ndarray,
    dark_pairs: np.ndarray,
    dark_stack: np.ndarray | None = None,
    flat_stack: np.ndarray | None = None,
) -> EmvaResult:
    """EMVA 1288 linear-model analysis (module docstring) of a sweep of exposure times.

    ``exposures_s`` ``(n,)``; ``flat_pairs`` and ``dark_pairs`` ``(n, 2, H, W)``: two flat and two dark frames at each
    exposure, the illumination constant (an exposure-time sweep, as Release 4.0 allows). ``dark_stack`` and
    ``flat_stack`` ``(L, H, W)``: dark and flat frames at one exposure near 50 % of saturation for the spatial
    non-uniformities; without them the pair nearest 50 % is used (``L = 2``, noisier).
    """
    t = np.asarray(exposures_s, dtype=np.float64)
    flat_pairs = np.asarray(flat_pairs)
    dark_pairs = np.asarray(dark_pairs)
    n = t.size
    if flat_pairs.shape[:2] != (n, 2) or dark_pairs.shape != flat_pairs.shape:
        raise ValueError(
            f"expected flat and dark pairs of shape ({n}, 2, H, W), got {flat_pairs.shape} and {dark_pairs.shape}"
        )
    order = np.argsort(t)
    t, flat_pairs, dark_pairs = t[order], flat_pairs[order], dark_pairs[order]

    dark_means = dark_pairs.astype(np.float64).mean(axis=1)
    flat_means = flat_pairs.astype(np.float64).mean(axis=1)
    mid = int(np.argmin(np.abs(flat_means.mean(axis=(1, 2)) - 0.5 * flat_means.mean(axis=(1, 2)).max())))
    stack_mean = None if dark_stack is None else dark_stack.astype(np.float64).mean(axis=0)
    flat_ref = flat_means[mid] if flat_stack is None else flat_stack.astype(np.float64).mean(axis=0)
    dark_ref = dark_means[mid] if dark_stack is None else stack_mean
    defects = defect_mask(dark_means[0], dark_means[-1], flat_ref, dark_ref, stack_mean)
    good = ~defects

    mu_y, var_y, mu_d, var_d = (np.empty(n) for _ in range(4))
    for k in range(n):
        mu_y[k], var_y[k] = pair_stats(flat_pairs[k], good)
        mu_d[k], var_d[k] = pair_stats(dark_pairs[k], good)
    signal = mu_y - mu_d
    noise = var_y - var_d
    sat = int(np.argmax(var_y))
    fit = (signal <= PTC_FIT_FRACTION * signal[sat]) & (np.arange(n) <= sat)
    if np.count_nonzero(fit) < 3:
        raise ValueError("fewer than 3 sweep points below 70 % of saturation: extend the sweep to lower exposures")
    k_gain, ptc_intercept = np.polyfit(signal[fit], noise[fit], 1)

    dark_slope, _ = np.polyfit(t, mu_d, 1)
    var_slope, var0 = np.polyfit(t, var_d, 1)
    read_noise_e = math.sqrt(max(var0 - 1.0 / 12.0, 0.0)) / k_gain

    if dark_stack is not None and flat_stack is not None:
        mu50, s2_50, _ = stack_stats(flat_stack, good)
        mud50, s2_dark, _ = stack_stats(dark_stack, good)
    else:
        mu50, s2_50, _ = stack_stats(flat_pairs[mid], good)
        mud50, s2_dark, _ = stack_stats(dark_pairs[mid], good)
    dsnu_e = math.sqrt(max(s2_dark, 0.0)) / k_gain
    prnu = math.sqrt(max(s2_50 - s2_dark, 0.0)) / (mu50 - mud50)

    mu_e = signal / k_gain
    with np.errstate(invalid="ignore", divide="ignore"):
        snr = np.where(var_y > 0, signal / np.sqrt(var_y), 0.0)
    sat_e = float(mu_e[sat])
    return EmvaResult(
        gain_e_per_dn=float(1.0 / k_gain),
        system_gain_dn_per_e=float(k_gain),
        read_noise_e=float(read_noise_e),
        dark_current_e_per_s=float(dark_slope / k_gain),
        dsnu_e=float(dsnu_e),
        prnu_fraction=float(prnu),
        saturation_capacity_e=sat_e,
        full_well_e=float(mu_e.max()),
        dynamic_range_db=float(20.0 * math.log10(sat_e / read_noise_e)) if read_noise_e > 0 else math.inf,
        snr_max_db=float(20.0 * math.log10(math.sqrt(sat_e))) if sat_e > 0 else -math.inf,
        defect_pixels=int(np.count_nonzero(defects)),
        exposure_s=t,
        mu_y_dn=mu_y,
        mu_y_dark_dn=mu_d,
        var_y_dn2=var_y,
        var_y_dark_dn2=var_d,
        mu_e=mu_e,
        snr=snr,
        fit_mask=fit,
        saturation_index=sat,
        ptc_intercept_dn2=float(ptc_intercept),
        defects=defects,
        extra={"dark_variance_slope_dn2_per_s": float(var_slope), "dark_variance_t0_dn2": float(var0)},
    )


def dark_current_from_pairs(
    exposures_s, dark_pairs: np.ndarray, system_gain_dn_per_e: float, mask: np.ndarray | None = None
) -> float:
    """Dark current, e-/s, from dark pairs at several exposures: slope of the mean dark signal / K."""
    mu = [pair_stats(p, mask)[0] for p in np.asarray(dark_pairs)]
    return float(np.polyfit(np.asarray(exposures_s, dtype=np.float64), mu, 1)[0] / system_gain_dn_per_e)


def dark_doubling_c(
    dark_current_1_e_per_s: float, temperature_1_c: float, dark_current_2_e_per_s: float, temperature_2_c: float
) -> float:
    """Doubling temperature, C, of ``mu_I(T) = mu_I,ref 2^((T - T_ref) / T_d)`` from two measurements; NaN when
    either dark current is not positive or both are equal (a dark signal below the ADC's step measures as 0)."""
    i1, i2 = dark_current_1_e_per_s, dark_current_2_e_per_s
    if not (i1 > 0 and i2 > 0) or i1 == i2:
        return math.nan
    return float((temperature_2_c - temperature_1_c) / math.log2(dark_current_2_e_per_s / dark_current_1_e_per_s))


def sweep_exposures_s(
    params: SensorParams, electrons_per_s: float, n_exposures: int = 40, n_fine: int = 49
) -> np.ndarray:
    """An exposure sweep planned from the nominal full well, as a lab plans it from the datasheet: ``n_exposures``
    from 0 to 115 % of the nominal saturation time plus ``n_fine`` between 92 and 104 % where the curve turns over
    (the analysis itself never uses the nominal values)."""
    t_sat = params.full_well_e / electrons_per_s
    return np.unique(np.r_[np.linspace(0.0, 1.15, n_exposures), np.linspace(0.92, 1.04, n_fine)] * t_sat)


def characterize(
    params: SensorParams,
    rng: np.random.Generator,
    shape: tuple[int, int] = (128, 128),
    electrons_per_s: float | None = None,
    n_exposures: int = 40,
    n_fine: int = 49,
    n_stack: int = 16,
    delta_temperature_c: float = 10.0,
) -> EmvaResult:
    """Simulate a full EMVA 1288 measurement of ``params`` and analyze it.

    A flat field of ``electrons_per_s`` (default: full well in 0.1 s, so that dark charge takes little of the well)
    over a :func:`sweep_exposures_s` sweep, with a pair of flats and of darks at each exposure; dark and flat stacks
    of ``n_stack`` frames at the exposure nearest 50 % of the measured saturation; then a dark sweep at
    ``temperature_c + delta_temperature_c`` for the doubling temperature. Cosmic rays are off (module docstring).
    The sensor is measured without its white balance (unit gains: its raw response, as on a monochrome flat field).
    """
    p = dataclasses.replace(params, cosmic_ray_flux_per_cm2_s=0.0, white_balance_rgb=(1.0, 1.0, 1.0))
    rate = float(electrons_per_s if electrons_per_s is not None else p.full_well_e / 0.1)
    t = sweep_exposures_s(p, rate, n_exposures, n_fine)
    flats = np.stack([simulate_flat_frames(p, rate, ti, 2, rng, shape) for ti in t])
    darks = np.stack([simulate_dark_frames(p, ti, 2, rng, shape) for ti in t])
    first = analyze(t, flats, darks)
    t50 = float(
        np.interp(
            0.5 * first.mu_e[first.saturation_index],
            first.mu_e[: first.saturation_index + 1],
            t[: first.saturation_index + 1],
        )
    )
    flat_stack = simulate_flat_frames(p, rate, t50, n_stack, rng, shape)
    dark_stack = simulate_dark_frames(p, t50, n_stack, rng, shape)
    result = analyze(t, flats, darks, dark_stack, flat_stack)

    hot = dataclasses.replace(p, temperature_c=p.temperature_c + delta_temperature_c)
    darks_hot = np.stack([simulate_dark_frames(hot, ti, 2, rng, shape) for ti in t])
    hot_defects = defect_mask(
        darks_hot[0].mean(axis=0), darks_hot[-1].mean(axis=0), flat_stack.mean(axis=0), dark_stack.mean(axis=0)
    )
    good = ~(result.defects | hot_defects)
    i1 = dark_current_from_pairs(t, darks, result.system_gain_dn_per_e, good)
    i2 = dark_current_from_pairs(t, darks_hot, result.system_gain_dn_per_e, good)
    result.dark_doubling_c = dark_doubling_c(i1, p.temperature_c, i2, hot.temperature_c)
    result.temperature_c = float(p.temperature_c)
    result.extra.update(
        {
            "electrons_per_s": rate,
            "exposure_50_s": t50,
            "n_stack": int(n_stack),
            "dark_current_hot_e_per_s": i2,
            "temperature_hot_c": float(hot.temperature_c),
        }
    )
    return result


def comparison_rows(result: EmvaResult, params: SensorParams) -> list[dict]:
    """Configured against measured values, one row per parameter (for a printed table)."""
    from .sensor import dark_current_at

    pairs = [
        ("gain_e_per_dn", params.gain_e_per_dn, result.gain_e_per_dn),
        ("read_noise_e", params.read_noise_e, result.read_noise_e),
        ("dark_current_e_per_s", dark_current_at(params), result.dark_current_e_per_s),
        ("dsnu_e", params.dsnu_e, result.dsnu_e),
        ("prnu_fraction", params.prnu_fraction, result.prnu_fraction),
        ("full_well_e", params.full_well_e, result.full_well_e),
        ("saturation_capacity_e (EMVA, below full well)", params.full_well_e, result.saturation_capacity_e),
    ]
    if result.dark_doubling_c is not None:
        pairs.append(("dark_doubling_c", params.dark_doubling_c, result.dark_doubling_c))
    return [
        {
            "parameter": k,
            "configured": float(c),
            "measured": float(m),
            "error_percent": float(100.0 * (m - c) / c) if c else math.nan,
        }
        for k, c, m in pairs
    ]


def plot_photon_transfer(result: EmvaResult, path) -> None:
    """Write a PNG with the photon transfer curve (``sigma_y^2 - sigma_y.dark^2`` against ``mu_y - mu_y.dark``, the
    fitted line and the saturation point) and the SNR curve against ``mu_e``, with the model
    ``mu_e / sqrt(sigma_d^2 + sigma_q^2 / K^2 + mu_e)``. Uses matplotlib's Agg canvas (no display needed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.5), dpi=110)
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    x = result.mu_y_dn - result.mu_y_dark_dn
    y = result.var_y_dn2 - result.var_y_dark_dn2
    ax1.plot(x[~result.fit_mask], y[~result.fit_mask], "o", mfc="none", color="0.5", label="not fitted")
    ax1.plot(x[result.fit_mask], y[result.fit_mask], "o", color="C0", label="fitted (up to 70 % saturation)")
    xf = np.linspace(0, x[result.saturation_index], 50)
    ax1.plot(
        xf,
        result.system_gain_dn_per_e * xf + result.ptc_intercept_dn2,
        "-",
        color="C1",
        label=f"K = {result.system_gain_dn_per_e:.4g} DN/e- ({result.gain_e_per_dn:.4g} e-/DN)",
    )
    ax1.axvline(
        x[result.saturation_index], color="C3", ls=":", label=f"saturation {result.saturation_capacity_e:.4g} e-"
    )
    ax1.set_xlabel("mu_y - mu_y.dark (DN)")
    ax1.set_ylabel("sigma_y^2 - sigma_y.dark^2 (DN^2)")
    ax1.set_title("Photon transfer (EMVA 1288)")
    ax1.legend(fontsize=8)
    # Past saturation the variance collapses and the "SNR" is meaningless.
    pos = (result.mu_e > 0) & (np.arange(result.mu_e.size) <= result.saturation_index)
    ax2.loglog(result.mu_e[pos], result.snr[pos], "o", color="C0", label="measured")
    me = np.geomspace(max(result.mu_e[pos].min(), 1.0), result.saturation_capacity_e, 100)
    k = result.system_gain_dn_per_e
    ax2.loglog(
        me,
        me / np.sqrt(result.read_noise_e**2 + (1.0 / 12.0) / k**2 + me),
        "-",
        color="C1",
        label=f"model, sigma_d = {result.read_noise_e:.3g} e-",
    )
    ax2.set_xlabel("mu_e (e-)")
    ax2.set_ylabel("SNR")
    ax2.set_title("Signal-to-noise ratio")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path), format="png")
