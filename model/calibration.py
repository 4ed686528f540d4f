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


def combine_gaussian(coarse: np.ndarray, coarse_var: np.ndarray, fit: np.ndarray, fit_cov: np.ndarray, honest=None):
    """Two Gaussian measurements of one circle: ``coarse`` ``(N, 3)`` with diagonal variances ``coarse_var`` and
    ``fit`` ``(N, 3)`` with covariances ``fit_cov`` ``(N, 3, 3)`` -> (mean ``(N, 3)``, covariance ``(N, 3, 3)``), in the
    gain and Joseph forms the exported graph uses (:meth:`marsopnav.model.refine.LimbRefiner.combine`; ``honest``:
    the fit's calibrated covariance in Joseph's form, default ``fit_cov``)."""
    d = np.eye(3)[None] * np.asarray(coarse_var, dtype=np.float64)[:, :, None]
    gain = d @ np.linalg.inv(d + fit_cov)
    mean = coarse + (gain @ (fit - coarse)[:, :, None])[:, :, 0]
    rest = np.eye(3)[None] - gain
    h = fit_cov if honest is None else honest
    return mean, rest @ d @ rest.transpose(0, 2, 1) + gain @ h @ gain.transpose(0, 2, 1)


def calibrated_fit_covariance(fit_cov, fit_arc_var, output_floor_px2, output_arc, output_arc_power, scales):
    """``s^2 (S + diag(f_out + c v_arc^p))`` ``(N, 3, 3)``, as the exported graph forms it
    (:meth:`marsopnav.model.network.MarsNet.calibrated_fit_covariance`; ``s`` per output, ``(3,)``)."""
    extra = np.asarray(output_floor_px2) + np.asarray(output_arc) * np.asarray(fit_arc_var) ** np.asarray(
        output_arc_power
    )
    sc = np.asarray(scales, dtype=np.float64)
    return (fit_cov + extra[:, :, None] * np.eye(3)[None]) * sc[:, None] * sc[None, :]


#: Grids of the refinement's error model: the factor on the fit's statistical covariance, the floor's sigma (px).
NOISE_SCALES = tuple(float(v) for v in np.exp(np.linspace(0.0, math.log(64.0), 13)))
FLOOR_SIGMAS_PX = (0.03, 0.1, 0.2, 0.3, 0.5, 0.8, 1.2)


#: Frames whose fit is off by more than this (px, in any output) are left out of the bias correction's least
#: squares: a fit that lost the limb says nothing about the limb's systematic error.
BIAS_FIT_MAX_ERROR_PX = 5.0


def fit_bias_correction(truth: np.ndarray, fit: np.ndarray, features: np.ndarray) -> np.ndarray:
    """Least-squares coefficients ``(F, 3)`` px of the fit's error ``fit - truth`` (``(N, 3)``) on ``features``
    ``(N, F)`` (:func:`marsopnav.model.refine.bias_features`), over the frames whose error is below
    :data:`BIAS_FIT_MAX_ERROR_PX`."""
    err = np.asarray(fit, np.float64) - np.asarray(truth, np.float64)
    ok = np.all(np.abs(err) < BIAS_FIT_MAX_ERROR_PX, axis=1)
    if ok.sum() < 2 * features.shape[1]:
        return np.zeros((features.shape[1], 3))
    coef, *_ = np.linalg.lstsq(np.asarray(features, np.float64)[ok], err[ok], rcond=None)
    return coef


#: Grids of the outputs' arc term ``c v_arc^p``: the coefficient ``c`` (px^2; ``v_arc`` is dimensionless, px^2 of the
#: circle per px^2 of an edge error common to the arc) and the power ``p``. ``p = 2`` lets the sigma grow with the
#: square of the arc's geometric amplification: on the validation split the thin crescents' errors grow faster with it
#: than linearly (heavier tails than ``p = 1`` can follow: within 2 sigma 93 % there against 92 %).
ARC_VARIANCES_PX2 = (0.0, 1e-4, 3e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0)
ARC_POWERS = (1.0, 2.0)
#: The outputs' calibration scales ``s`` searched (on the fit's part of the covariance): 1/10 to 10 in 1 % steps.
SCALE_GRID = np.exp(np.linspace(math.log(0.1), math.log(10.0), 463))


def fit_refinement_error_model(
    truth: np.ndarray,
    coarse: np.ndarray,
    coarse_var: np.ndarray,
    fit: np.ndarray,
    fit_stat_cov: np.ndarray,
    fit_arc_var: np.ndarray,
) -> dict:
    """The refinement's error model on validation frames (all ``(N, 3)`` px, covariances ``(N, 3, 3)`` px^2), in two
    steps that keep accuracy and honesty apart.

    1. The weights of fit and coarse circle: for each pair of a factor ``k`` on the fit's statistical covariance and
       a floor ``f`` (the same variance added to each output), the fit is combined with the coarse circle; the pair
       whose combined circle has the smallest median error (summed over x, y, r; ties to the smaller RMSE) wins.
    2. The sigmas of the combined circle, through the fit's calibrated covariance ``S' = s^2 (S + diag(f_out^2 + c
       v_arc^p))`` (:func:`calibrated_fit_covariance`), carried by the gain of step 1 in Joseph's form, so the
       coarse circle's part of the variance is never rescaled (a fit that carries nothing leaves the coarse sigma
       exactly). Per output: a variance floor ``f_out^2``, an arc term ``c v_arc^p`` of the fit's arc variance
       ``v_arc`` (``fit_arc_var``, ``(N, 3)``: what an edge error of 1 px common to the arc does to this frame's
       circle, large for short arcs) and a scale ``s`` (:data:`SCALE_GRID`) whose z-scores come closest to the
       Gaussian 1- and 2-sigma coverages (ties to the smaller NLL), the other outputs' terms held (two rounds). A
       scale alone cannot match both coverages: the errors of thin crescents are systematic, not the noise the
       fit's residual measures, and grow with the arc's shortness.

    Returns ``noise_scale``, ``floor_px2`` (3), ``output_floor_px2`` (3), ``output_arc_px2`` (3: ``c``),
    ``output_arc_power`` (3: ``p``), ``calibration_log_var`` (3: 2 ln s) and the search table of step 1.
    """
    truth = np.asarray(truth, dtype=np.float64)
    best, table = None, []
    for k in NOISE_SCALES:
        for f in FLOOR_SIGMAS_PX:
            mean, _ = combine_gaussian(coarse, coarse_var, fit, k * fit_stat_cov + np.eye(3)[None] * f * f)
            err = mean - truth
            med = float(np.sum(np.median(np.abs(err), axis=0)))
            rmse = float(np.sum(np.sqrt(np.mean(err**2, axis=0))))
            table.append({"noise_scale": k, "floor_px": f, "median_abs_px": med, "rmse_px": rmse})
            if best is None or (round(med, 3), rmse) < best[0]:
                best = ((round(med, 3), rmse), k, f)
    _, k, f = best
    fit_cov = k * fit_stat_cov + np.eye(3)[None] * f * f
    mean, _ = combine_gaussian(coarse, coarse_var, fit, fit_cov)
    err = mean - truth
    # Joseph's form: var_i = [(I - G) D (I - G)^T]_ii + sum_jk G_ij s_j M_jk s_k G_ik, M = S + diag(e), e_j the
    # outputs' added terms. Searched per output with the others held (two rounds of coordinate descent).
    d = np.eye(3)[None] * np.asarray(coarse_var, dtype=np.float64)[:, :, None]
    gain = d @ np.linalg.inv(d + fit_cov)
    rest = np.eye(3)[None] - gain
    coarse_part = np.diagonal(rest @ d @ rest.transpose(0, 2, 1), axis1=1, axis2=2)
    arc_var = np.asarray(fit_arc_var, dtype=np.float64)
    floors, arcs, powers, scales = [0.0] * 3, [0.0] * 3, [1.0] * 3, [1.0] * 3
    grid = SCALE_GRID[None, :]
    for _ in range(2):
        for i in range(3):
            others = [j for j in range(3) if j != i]
            e = np.stack([floors[j] + arcs[j] * arc_var[:, j] ** powers[j] for j in range(3)], 1)
            h = gain[:, i, :] * np.asarray(scales)[None, :]  # G_ij s_j (N, 3)
            cross = 2.0 * gain[:, i, i] * sum(fit_cov[:, i, j] * h[:, j] for j in others)
            rest_sum = sum(h[:, j] * (fit_cov[:, j, m] + (j == m) * e[:, j]) * h[:, m] for j in others for m in others)
            choice = None
            for pw in ARC_POWERS:
                for fo in (0.0, *FLOOR_SIGMAS_PX):
                    for c in ARC_VARIANCES_PX2:
                        quad = gain[:, i, i] ** 2 * (fit_cov[:, i, i] + fo * fo + c * arc_var[:, i] ** pw)
                        v = coarse_part[:, i, None] + grid * grid * quad[:, None] + grid * cross[:, None]
                        v = np.clip(v + rest_sum[:, None], 1e-12, None)
                        az = np.abs(err[:, i, None]) / np.sqrt(v)
                        cost = ((az <= 1).mean(0) - COVERAGE_1SIGMA) ** 2 + ((az <= 2).mean(0) - COVERAGE_2SIGMA) ** 2
                        nll = 0.5 * (np.log(v) + err[:, i, None] ** 2 / v).mean(0)
                        cost = np.round(cost, 4)
                        best_s = np.lexsort((nll, cost))[0]
                        key = (float(cost[best_s]), float(nll[best_s]))
                        if choice is None or key < choice[0]:
                            choice = (key, fo, c, pw, float(SCALE_GRID[best_s]))
            floors[i], arcs[i], powers[i], scales[i] = choice[1] ** 2, choice[2], choice[3], choice[4]
    return {
        "noise_scale": k,
        "floor_px2": [f * f] * 3,
        "output_floor_px2": floors,
        "output_arc_px2": arcs,
        "output_arc_power": powers,
        "calibration_log_var": [2.0 * math.log(sc) for sc in scales],
        "search": table,
    }


def refined_outputs(error_model: dict, coarse, coarse_var, fit, fit_stat_cov, fit_arc_var):
    """The refined circle ``(N, 3)`` px and its calibrated log-variance ``(N, 3)`` px^2 under ``error_model`` (the
    dict of :func:`fit_refinement_error_model`), as the exported graph computes them
    (:meth:`marsopnav.model.network.MarsNet.forward`)."""
    em = error_model
    fit_cov = em["noise_scale"] * fit_stat_cov + np.diag(em["floor_px2"])
    honest = calibrated_fit_covariance(
        fit_cov,
        fit_arc_var,
        em["output_floor_px2"],
        em["output_arc_px2"],
        em["output_arc_power"],
        np.exp(0.5 * np.asarray(em["calibration_log_var"])),
    )
    mean, cov = combine_gaussian(coarse, coarse_var, fit, fit_cov, honest)
    return mean, np.log(np.clip(np.diagonal(cov, axis1=1, axis2=2), 1e-8, None))


def episode_halves(episode_keys: np.ndarray) -> np.ndarray:
    """Half 0 or 1 ``(N,)`` for each sample of ``episode_keys`` ``(N, ...)`` (one key per sample, e.g. (dataset,
    episode) rows): the distinct episodes in sorted order alternate between the halves, so both halves span the
    same draws and no episode straddles them."""
    keys = np.asarray(episode_keys).reshape(len(episode_keys), -1)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    return (inverse.ravel() % 2).astype(np.int64)


def cross_fitted_outputs(truth, coarse, coarse_var, fit, fit_stat_cov, fit_arc_var, halves):
    """Out-of-sample refined outputs of every sample: each half's (mean, log-variance) ``(N, 3)`` from the error
    model fitted on the other half (:func:`fit_refinement_error_model`, :func:`episode_halves`), so the metrics of
    the validation split do not grade a calibration on the frames it was fitted to."""
    mean, lv = np.zeros_like(np.asarray(fit, np.float64)), np.zeros_like(np.asarray(fit, np.float64))
    args = [np.asarray(a) for a in (truth, coarse, coarse_var, fit, fit_stat_cov, fit_arc_var)]
    for h in (0, 1):
        train, test = halves != h, halves == h
        em = fit_refinement_error_model(*(a[train] for a in args))
        mean[test], lv[test] = refined_outputs(em, *(a[test] for a in args[1:]))
    return mean, lv
