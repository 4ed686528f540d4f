"""Filter consistency: normalized estimation error squared (NEES), normalized innovation squared (NIS), their
chi-square bounds, and the paper's percent error.

Bar-Shalom, Li and Kirubarajan, *Estimation with Applications to Tracking and Navigation* (2001), section 5.4: for
a consistent filter the NEES ``e^T P^-1 e`` of an ``n``-dimensional state is chi-square with ``n`` degrees of
freedom at every step (5.4.2); the NIS of an ``m``-dimensional measurement is chi-square with ``m`` (5.4.3).

Two statistics are formed from values of shape ``(runs, steps)``:

- :func:`fraction_inside` (the one reported as ``nees_fraction_inside_95``): per run and step, the single value
  against the two-sided ``probability`` interval of chi-square(``n``); the fraction of (run, step) pairs inside.
  For a consistent filter its expectation is ``probability`` whatever the runs share, since each value on its own
  is chi-square(``n``). Steps of one run are correlated, so the fraction scatters more than a binomial would.
- :func:`fraction_inside_run_averaged`: Bar-Shalom's Monte-Carlo test (5.4.2, eq. 5.4.2-5): ``N`` times the mean
  over ``N`` runs is chi-square(``N n``), so the mean's interval is ``chi2.ppf([lo, hi], N n) / N``. That holds
  only for *independent* runs. nav-eval's runs share the images (only the initial error and the star tracker's
  noise are drawn per run), so once the initial error has decayed the runs' errors are nearly the same and their
  mean scatters like a single run's: the narrow ``N``-run interval then rejects a consistent filter
  (``tests/test_nav.py`` shows it on a linear case). It is kept in the report, labelled with that assumption.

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
    """Two-sided ``probability`` interval of the mean of ``runs`` independent chi-square(``dof``) values."""
    tail = 0.5 * (1.0 - probability)
    lo, hi = chi2.ppf([tail, 1.0 - tail], dof * runs)
    return float(lo / runs), float(hi / runs)


def fraction_inside(
    values_by_run: np.ndarray, dof: int, probability: float = 0.95
) -> tuple[float, tuple[float, float]]:
    """Fraction of the finite (run, step) values of ``values_by_run`` ``(runs, steps)`` inside the single-value
    chi-square(``dof``) interval, and that interval (module docstring)."""
    v = np.atleast_2d(np.asarray(values_by_run, dtype=float))
    bounds = chi2_bounds(dof, 1, probability)
    v = v[np.isfinite(v)]
    if not v.size:
        return float("nan"), bounds
    return float(np.mean((v >= bounds[0]) & (v <= bounds[1]))), bounds


def fraction_inside_run_averaged(
    values_by_run: np.ndarray, dof: int, probability: float = 0.95
) -> tuple[float, tuple[float, float]]:
    """Fraction of steps whose run-averaged value lies inside the ``N``-run interval (valid for independent runs
    only: module docstring); steps where a run has no value are skipped."""
    v = np.atleast_2d(np.asarray(values_by_run, dtype=float))
    runs = v.shape[0]
    bounds = chi2_bounds(dof, runs, probability)
    good = np.all(np.isfinite(v), axis=0)
    if not np.any(good):
        return float("nan"), bounds
    mean = v[:, good].mean(axis=0)
    return float(np.mean((mean >= bounds[0]) & (mean <= bounds[1]))), bounds


def fractions_outside(values_by_run: np.ndarray, dof: int, probability: float = 0.95) -> tuple[float, float]:
    """Fractions of the finite values below and above the single-value chi-square(``dof``) interval: below, the
    filter is too conservative; above, overconfident."""
    v = np.asarray(values_by_run, dtype=float)
    v = v[np.isfinite(v)]
    lo, hi = chi2_bounds(dof, 1, probability)
    if not v.size:
        return float("nan"), float("nan")
    return float(np.mean(v < lo)), float(np.mean(v > hi))


def innovation_autocorrelation(whitened: np.ndarray, lag: int, episodes: np.ndarray | None = None) -> np.ndarray:
    """Per component, the mean over runs of the lag-``lag`` autocorrelation of whitened innovations ``(runs,
    steps, m)`` (``S^-1 nu``; NaN rows: no measurement, or one the filter did not use), pairs taken ``lag`` steps
    apart where both exist and, given ``episodes`` ``(steps,)``, both belong to one episode (two arcs' innovations
    are independent by construction): about 0 (within ``2 / sqrt(pairs)``) for a consistent filter (Bar-Shalom et
    al. 2001, 5.4.2, the whiteness test). A positive value: errors the model treats as white are correlated;
    negative: the filter over-corrects."""
    x = np.asarray(whitened, dtype=float)
    if x.shape[1] <= lag:
        return np.full(x.shape[-1], np.nan)
    same = np.ones(x.shape[1] - lag, bool)
    if episodes is not None:
        ep = np.asarray(episodes)
        same = ep[:-lag] == ep[lag:]
    out = []
    for run in x:
        a, b = run[:-lag], run[lag:]
        ok = same & np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
        if ok.sum() < 2:
            continue
        a, b = a[ok], b[ok]
        out.append(np.sum(a * b, axis=0) / np.sqrt(np.sum(a * a, axis=0) * np.sum(b * b, axis=0)))
    return np.mean(out, axis=0) if out else np.full(x.shape[-1], np.nan)


def percent_error(est: np.ndarray, true: np.ndarray) -> np.ndarray:
    """``100 |est - true| / |true|`` per row of ``(..., 3)`` arrays."""
    return 100.0 * np.linalg.norm(np.asarray(est) - np.asarray(true), axis=-1) / np.linalg.norm(true, axis=-1)


def rms(values: np.ndarray) -> float:
    """Root mean square of the finite values (NaN when there are none)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v * v))) if v.size else float("nan")
