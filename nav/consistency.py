"""Filter consistency: normalized estimation error squared (NEES), normalized innovation squared (NIS), their
chi-square bounds, and the paper's percent error.

Bar-Shalom, Li and Kirubarajan (2001), section 5.4: for a consistent filter the NEES ``e^T P^-1 e`` of an
``n``-dimensional state is chi-square with ``n`` degrees of freedom; averaged over ``N`` Monte-Carlo runs,
``N * mean`` is chi-square with ``N n`` degrees of freedom, so the two-sided 95 % interval of the mean is
``chi2.ppf([0.025, 0.975], N n) / N``. The NIS of an ``m``-dimensional measurement is treated the same way.
Percent error (REFERENCE section 1): ``100 |x_est - x_true| / |x_true|`` per step; RMS over the steps with a
valid image.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2


def normalized_error_squared(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``e^T P^-1 e`` for errors ``(..., n)`` and covariances ``(..., n, n)``."""
    e = np.asarray(err, dtype=float)
    sol = np.linalg.solve(np.asarray(cov, dtype=float), e[..., None])[..., 0]
    return np.sum(e * sol, axis=-1)


def chi2_bounds(dof: int, runs: int = 1, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided ``probability`` interval of the mean of ``runs`` chi-square(``dof``) values."""
    tail = 0.5 * (1.0 - probability)
    lo, hi = chi2.ppf([tail, 1.0 - tail], dof * runs)
    return float(lo / runs), float(hi / runs)


def fraction_inside(
    values_by_run: np.ndarray, dof: int, probability: float = 0.95
) -> tuple[float, tuple[float, float]]:
    """Fraction of steps whose run-averaged value lies inside its bounds; ``values_by_run`` of shape
    ``(runs, steps)`` with NaN where a step has no value (those steps are skipped)."""
    v = np.atleast_2d(np.asarray(values_by_run, dtype=float))
    runs = v.shape[0]
    bounds = chi2_bounds(dof, runs, probability)
    good = np.all(np.isfinite(v), axis=0)
    if not np.any(good):
        return float("nan"), bounds
    mean = v[:, good].mean(axis=0)
    return float(np.mean((mean >= bounds[0]) & (mean <= bounds[1]))), bounds


def percent_error(est: np.ndarray, true: np.ndarray) -> np.ndarray:
    """``100 |est - true| / |true|`` per row of ``(..., 3)`` arrays."""
    return 100.0 * np.linalg.norm(np.asarray(est) - np.asarray(true), axis=-1) / np.linalg.norm(true, axis=-1)


def rms(values: np.ndarray) -> float:
    """Root mean square of the finite values (NaN when there are none)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v * v))) if v.size else float("nan")
