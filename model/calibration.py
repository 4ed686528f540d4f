"""Is a predicted sigma honest? Coverage, z-scores, the Gaussian NLL, and the post-hoc variance scale.

For a prediction ``mu`` with variance ``sigma^2`` of a truth ``y``, the z-score is ``z = (y - mu) / sigma``. If the
errors are Gaussian with that sigma, ``|z| <= 1`` holds for erf(1 / sqrt 2) = 68.27 % of samples and ``|z| <= 2`` for
erf(sqrt 2) = 95.45 %; those two fractions are the calibration checks (issue 8: within 5 and 3 points).

The net's variance head is trained on training samples, whose residuals are smaller than those of unseen images, so
its raw sigmas are too small. After training, one scale per output is fitted on the validation split (a variance
scaling, as in Levi et al. 2022, "Evaluating and Calibrating Uncertainty Prediction in Regression Tasks", Sensors
22, 5540): ``sigma' = s sigma`` with ``s`` the value that brings the 1- and 2-sigma coverages closest to 68.27 % and
95.45 % together (least squares over both). Fitting the coverages, not the mean of ``z^2``, keeps a few gross errors
(a cosmic ray across the limb) from inflating every sigma. All functions are pure NumPy.
"""

from __future__ import annotations

import math

import numpy as np

#: Gaussian probability mass within 1 and 2 standard deviations.
COVERAGE_1SIGMA = math.erf(1 / math.sqrt(2))
COVERAGE_2SIGMA = math.erf(2 / math.sqrt(2))


def z_scores(error_px: np.ndarray, sigma_px: np.ndarray) -> np.ndarray:
    """``error / sigma`` elementwise (any shape; px / px)."""
    return np.asarray(error_px, dtype=np.float64) / np.asarray(sigma_px, dtype=np.float64)


def coverage(z: np.ndarray, k: float) -> np.ndarray:
    """Fraction of ``|z| <= k`` along axis 0: ``(N, ...) -> (...)``."""
    return (np.abs(np.asarray(z)) <= k).mean(axis=0)


def gaussian_nll(error_px: np.ndarray, log_var_px2: np.ndarray) -> np.ndarray:
    """Mean negative log-likelihood per output, ``0.5 (ln 2 pi + ln sigma^2 + e^2 / sigma^2)`` (nats), along axis 0."""
    e = np.asarray(error_px, dtype=np.float64)
    lv = np.asarray(log_var_px2, dtype=np.float64)
    return (0.5 * (math.log(2 * math.pi) + lv + e * e * np.exp(-lv))).mean(axis=0)


def fit_sigma_scale(z: np.ndarray) -> float:
    """The scale ``s`` (> 0) for which ``z / s`` has 1- and 2-sigma coverages closest to the Gaussian's (``(N,)``).

    Searched on a log grid from 1/100 to 100 (steps of 0.2 %), finer than the coverages of a few hundred samples
    can resolve.
    """
    a = np.sort(np.abs(np.asarray(z, dtype=np.float64).ravel()))
    if a.size == 0 or not np.isfinite(a).all():
        raise ValueError("fit_sigma_scale needs finite z-scores")
    scales = np.exp(np.linspace(math.log(1e-2), math.log(1e2), 4600))
    n = a.size
    c1 = np.searchsorted(a, scales, side="right") / n
    c2 = np.searchsorted(a, 2 * scales, side="right") / n
    cost = (c1 - COVERAGE_1SIGMA) ** 2 + (c2 - COVERAGE_2SIGMA) ** 2
    best = np.flatnonzero(cost == cost.min())
    return float(scales[best[len(best) // 2]])


def calibration_summary(error_px: np.ndarray, log_var_px2: np.ndarray) -> dict:
    """Per output (columns of ``(N, K)`` arrays): 1- and 2-sigma coverages and the NLL, as lists."""
    sigma = np.exp(0.5 * np.asarray(log_var_px2, dtype=np.float64))
    z = z_scores(error_px, sigma)
    return {
        "within_1_sigma": coverage(z, 1.0).tolist(),
        "within_2_sigma": coverage(z, 2.0).tolist(),
        "nll": gaussian_nll(error_px, log_var_px2).tolist(),
    }
