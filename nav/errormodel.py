"""Measurement error models of the navigation methods, calibrated on rendered sequences of other orbits with known
truth: a phase-dependent scale, then a random constant, a first-order Gauss-Markov bias and white noise.

Every method's measurement implies a CAD circle ``c = (x, y, rho)`` px (Basilisk's definition; for the limb method
the circle of its fitted position, :func:`marsopnav.nav.measurement.position_to_circle`). Its error
``e = c - c_true`` is expressed in the Sun-aligned image basis ``(along, across, radius)``: ``along`` the Sun's
direction projected into the image (``[CN] s_N``, from the ephemeris and the star tracker, known on board),
``across`` that direction turned +90 deg, ``radius`` the radius. The phase-dependent errors of an image method (a
crescent pulls a circle towards the Sun; the lit limb's edge offset changes with the phase and the range) keep
their axes in that basis whatever the Sun's position angle.

Units. The errors' size depends on the geometry, which each method's own covariance ``C_k`` knows in part (the
limb's analytic covariance follows the lit arc's length, the CNN predicts its sigmas, the Hough sets have a
constant one); what it does not know, chiefly the phase angle ``alpha`` (at Mars, between the Sun and the
spacecraft; known on board from the ephemeris, the star tracker and the measured direction to Mars), is a
calibrated per-component scale ``g(alpha)``. So ``e_k = L_k G_k e'_k`` with ``L_k`` the lower Cholesky factor of
``C_k`` (Sun-aligned basis), ``G_k = diag(g(alpha_k))``; ``g`` is tabulated as the robust RMS
(``sqrt(median(e~_j^2) / median chi2(1))``, ``e~ = L^-1 e``) of each component in 15-deg phase bins of the
calibration frames (bins with fewer than 20 frames left out), interpolated linearly between bin centres and
constant beyond the outermost.

Systematic part. Some of the error is a smooth function of the geometry, the same on any orbit: a crescent pulls
a Hough circle towards the Sun and shrinks it, the CNN's radius drifts with the disk's size. Left in the random
parts, it is taken for a slow random error whose size depends on how far an arc's geometry drifts (the previous
model's ``tau`` sat at its grid's upper bound for three of four methods). With ``radius_px`` (the measured CAD
radius, known on board) :func:`fit_error_model` regresses ``e'`` (below) on ``mu(alpha, rho) = f(alpha, rho) A``,
``f = (1, p, p^2, s, s^2, p s)``, ``p = alpha / 180 deg``, ``s = ln(rho / 100 px)`` (each clipped to the
calibration's range: no extrapolation of the quadratic), ``A`` ``(6, 3)`` by least squares; the filter subtracts
``L G mu`` from the measured circle. The random parts below are then fitted to the residuals of the
leave-one-arc-out predictions of ``mu`` (each arc's from the fit on the other arcs), so they carry the correction's
own error on an orbit it was not fitted on.

Geometry scales (``geometry=True``). One size of the slow error for every orbit made the filter conservative where an
orbit is easier than the calibration's average (the reference's apoapsis half, last session's diagnosis) and
overconfident on large disks (hough-tuned above 140 px), and the white part's size also follows the disk (a Hough
circle's error grows with the radius, its own covariance does not). So the slow and the white parts get per-component
scales ``h(alpha, rho)`` and ``v(alpha, rho)``, ``E[x^2] = exp(b_0 + b_1 p + b_2 s)`` (``p``, ``s`` as above, clipped
alike), each within a factor ``GEOMETRY_SCALE_LIMIT`` of its calibration median: ``v`` from the steps between
neighbouring frames (:func:`slow_and_white_samples`), ``h`` from the means over +-``SLOW_WINDOW`` frames, with the
slopes from the variation within each arc (:func:`fit_log_variance`: a slow error holds about one sample per arc, too
few across 24 arcs for a slope). The moments below are then those of ``e' / h`` (the slow parts) and ``e' / v`` (the
white part), and the filter measures ``z = r + D_k L_k G_k (mu_k + H_k (c + b_k) + V_k w_k)``, ``H_k = diag(h)``,
``V_k = diag(v)``. Chosen per method by the leave-one-arc-out cross-validation below (`nice -n 10 .venv/bin/python
bench/nav_calibration_cv.py --measurements out/nav-cache/cv-basilisk.pkl --geometry off|on|slow|white`, the 24
Basilisk-sensor arcs, 2026-12-22 09:48-10:52, load 5-10, commit 597750b): NEES in 95 % limb / hough-tuned / hough / cnn
0.74 / 0.68 / 0.72 / 0.74 off, 0.76 / 0.74 / 0.77 / 0.76 on (per arc, on minus off, mean +- standard error: +0.024 +-
0.029, +0.057 +- 0.029, +0.055 +- 0.045, +0.014 +- 0.019), 0.76 / 0.71 / 0.75 / 0.74 with ``h`` only, 0.75 / 0.71 /
0.76 / 0.76 with ``v`` only; RMS % position / velocity over the held-out arcs (their convergence from the Table 4 error
included) 0.136 / 1.47 / 1.55 / 7.11 and 1.38 / 5.29 / 5.24 / 11.0 off, 0.140 / 0.79 / 1.82 / 7.53 and 1.46 / 3.47 /
6.14 / 11.3 on. So the scales are on for hough-tuned (:data:`GEOMETRY_METHODS`: better in both) and off for the others:
their NEES gains are within about one standard error and their RMS errors grow (hough by 17 %). On the cmos arcs (a
later check, ``--sensor cmos``, 11:01-11:07, commit 7c2af98) the scales do not carry over: limb 0.78 -> 0.74,
hough-tuned 0.70 -> 0.66, hough 0.73 -> 0.78, each within about one standard error. ``geometry="slow"`` or
``"white"`` fits only one of the two scales (a cross-validation variant).

Process. ``e'_k = mu_k + c + b_k + w_k`` (Gelb, *Applied Optimal Estimation*, 1974, sections 3.8 and 4.6; Maybeck,
*Stochastic Models, Estimation and Control* vol. 1, 1979, section 4.9): ``c`` a random constant over an
arc (``Sigma_c``), ``b`` a first-order Gauss-Markov vector with ``E[b_k b_(k+j)^T] = Sigma_b exp(-|t_(k+j) - t_k| /
tau)``, ``w`` white (``Sigma_w``; ``I`` with ``white = "own"``: the method's own covariance as it comes, the CNN's
predicted sigmas). A filter carries ``(c, b)`` as six states, ``c' = c``, ``b' = phi b + u``, ``phi =
exp(-dt / tau)``, ``E[u u^T] = (1 - phi^2) Sigma_b`` (the exact discretization of the stationary process), prior
``diag(Sigma_c, Sigma_b)``, and measures ``z = r + D_k L_k G_k (mu_k + c + b_k + w_k)`` (``mu_k`` known) with
``D_k`` the pixel-line Jacobian (km per px).

Calibration (method of moments, :func:`fit_error_model`) of ``e'``, on sequences of one cadence ``dt``: the lag
moments about zero ``M_j = mean(e'_k e'_(k+j)^T)`` over pairs of valid frames ``j`` steps apart in one episode, ``j
= 0 .. max_lag``. About zero, not about the sample mean: the model's errors have zero mean, so a constant offset
belongs to ``Sigma_c`` (a bias the filter has to estimate). For a trial ``tau`` the model ``M_j = Sigma_c + rho_j
Sigma_b`` (``rho_j = exp(-j dt / tau)``, ``j >= 1``) is a linear least-squares fit per element; ``tau`` (between
``dt`` and ``max_lag dt``, a log grid) minimizes its residual; the white part comes from neighbouring frames,
``Sigma_w = M_0 - sym(M_1) - (1 - rho_1) Sigma_b`` (``M_0 - M_1`` is the white variance plus the Gauss-Markov step
over one cadence), not from the exponential's extrapolation to lag 0 (``M_0 - Sigma_c - Sigma_b``), which credits to
the bias whatever decorrelates faster than one exponential can follow and so leaves the filter too little white
noise: its innovations then alternate (lag-1 autocorrelation -0.2 to -0.4 for the limb). Each covariance is
symmetrized and projected on the positive semi-definite cone with a floor of ``floor`` (no direction is taken as
error-free). Gross failures (a frame at the edge of an eclipse whose lit limb is a sliver can err by 100 px) would
dominate second moments: frames with ``|e'|^2 > s^2 chi2.ppf(gate, 3)``, ``s^2 = median |e'|^2 / median chi2(3)`` (a
robust scale), are left out, the same gate the filter applies to its innovations.

The slow parts are known only roughly: an arc of a few hours holds about one sample of the constant and a few of the
Gauss-Markov bias, so ``Sigma_c`` and ``Sigma_b`` from ``n`` arcs scatter like a chi-square variance estimate with about
``n`` degrees of freedom (``n`` is a lower bound for ``Sigma_b``). Both are scaled to their one-sided upper
``confidence`` bound, ``n / chi2.ppf(1 - confidence, n)`` (1.73 for 24 arcs at 95 %; 2.9 for 8): a filter that must not
be overconfident takes the largest slow error the calibration leaves plausible. It is an empirical inflation, not a
predictive factor: a variance parameter picked by cross-validation, at an upper confidence bound of the moment estimate,
not a variance the model predicts. Chosen by leave-one-arc-out cross-validation on the 24 Basilisk-sensor calibration
arcs (run for that sensor only, never on the evaluated sequence; `bench/nav_calibration_cv.py`: fit on 23 arcs, filter
the 24th from the Table 4 error; fraction of NEES in its 95 % interval, limb / hough-tuned / hough / cnn), in an earlier
session (the CNN default of 5be4c6f, no systematic part, the CNN's own white part): 0.74 / 0.70 / 0.70 / 0.77 with the
bound, 0.68 / 0.66 / 0.69 / 0.71 without it (`--confidence none`; per arc, the bound's gain, mean +- standard error
over the 24 arcs, was +0.068 +- 0.021 for the limb, +0.045 +- 0.036 / +0.014 +- 0.007 / +0.057 +- 0.032 for the
others). With the systematic part and every white part calibrated (measured with the CNN default of 0eaec6b,
whose outputs 16039c1's match within 3.1e-5 px; one measurement pass cached with `--measurements`, 06:49-07:13, load
4-7): 0.74 / 0.68 / 0.72 / 0.74, against 0.74 / 0.70 / 0.70 / 0.75 with
`--no-systematic`: the systematic part leaves the out-of-sample consistency where it was (differences within the
+-0.02-0.03 the 24 arcs resolve) and every method stays overconfident out of sample (0.21-0.32 of the NEES above the
interval). The process noise ``q`` (:mod:`marsopnav.nav.ukf`) is chosen by the same cross-validation
(`--process-noise 1e-13,1e-12,1e-11,1e-10`): 1e-10 is best or level for every method (limb 0.58 / 0.61 / 0.68 / 0.74
across the grid, the others within 0.02), the grid's top value; larger values were not tried. The
limb's number is optimistic: its edge offset and covariance scale (:func:`marsopnav.nav.evaluate.calibrate_limb`) are
calibrated once on all 24 arcs before the folds, the held-out arc included. The 16 far arcs were designed after the
evaluated reference's failure was diagnosed and are centred on its orbit (a_km 18,000 +- 1,000 against its 18,000; e
0.4-0.7 around its 0.6), so the calibration set is not blind to the evaluated orbit either. The fitted ``tau`` sits at
the grid's upper bound ``max_lag dt`` (3600 s) for hough-tuned on both sensors, hough on basilisk and cnn (basilisk;
skipped on cmos) (this session's bench, with the systematic part: the limb 1,385 s on both, hough 2,233 s on cmos): the
slow error is slower than the grid allows, and the fit says only that.
One-off measurements with the script's prototype (first recorded in commit 94390b6; no command in the
tree reproduces them: the limb's edge offset from the first 8 orbits, the previous CNN default): 0.46 / 0.68 / 0.71 /
0.59 with neither the bound nor the white part from neighbouring frames, 0.59 / 0.69 / 0.70 / 0.65 with the bound only,
0.71 / 0.70 / 0.70 / 0.65 with both; a Gauss-Markov lag bound of 100 images instead of 60 (0.43 / 0.54 / 0.72 / 0.61)
and a smooth quadratic phase scale (0.45 / 0.68 / 0.68 / 0.65) did not help.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import cached_property

import numpy as np
from scipy.stats import chi2

from .hough import NavOptionsError


@dataclass(frozen=True)
class ErrorModel:
    """One method's CAD-circle error model (module docstring) in units of its own covariance, Sun-aligned basis
    ``(along, across, radius)``; ``tau_s`` in s; ``white = "own"``: ``Sigma_w = I``."""

    method: str
    bias_cov_flat: tuple
    tau_s: float
    white_cov_flat: tuple
    constant_cov_flat: tuple = (0.0,) * 9
    phase_centres_deg: tuple = (90.0,)
    phase_scales_flat: tuple = (1.0, 1.0, 1.0)
    white: str = "calibrated"
    mean_coef_flat: tuple = ()
    mean_feature_bounds: tuple = ()
    slow_scale_coef_flat: tuple = ()
    white_scale_coef_flat: tuple = ()
    frames: int = 0
    pairs: int = 0
    outliers: int = 0

    @property
    def bias_cov(self) -> np.ndarray:
        return np.asarray(self.bias_cov_flat, dtype=float).reshape(3, 3)

    @property
    def constant_cov(self) -> np.ndarray:
        return np.asarray(self.constant_cov_flat, dtype=float).reshape(3, 3)

    @property
    def states_cov(self) -> np.ndarray:
        """Prior covariance ``(6, 6)`` of the filter's bias states ``(c, b)``: ``diag(Sigma_c, Sigma_b)``."""
        out = np.zeros((6, 6))
        out[:3, :3], out[3:, 3:] = self.constant_cov, self.bias_cov
        return out

    @property
    def white_cov(self) -> np.ndarray:
        return np.asarray(self.white_cov_flat, dtype=float).reshape(3, 3)

    @cached_property
    def _phase_table(self) -> tuple[np.ndarray, np.ndarray]:
        return (
            np.asarray(self.phase_centres_deg, dtype=float),
            np.asarray(self.phase_scales_flat, dtype=float).reshape(-1, 3),
        )

    @cached_property
    def _mean_coef(self) -> np.ndarray | None:
        return np.asarray(self.mean_coef_flat, dtype=float).reshape(-1, 3) if self.mean_coef_flat else None

    @cached_property
    def _scale_coefs(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        def coef(flat):
            return np.asarray(flat, dtype=float).reshape(-1, 3) if flat else None

        return coef(self.slow_scale_coef_flat), coef(self.white_scale_coef_flat)

    def phase_scale(self, phase_deg: float) -> np.ndarray:
        """``g(alpha)`` ``(3,)`` (module docstring)."""
        centres, table = self._phase_table
        return interpolate_phase_scale(centres, table, phase_deg)

    def mean_error(self, phase_deg: float, radius_px: float) -> np.ndarray:
        """The systematic part ``mu(alpha, rho)`` ``(3,)`` of the normalized error (module docstring); zeros
        when the model has none."""
        if self._mean_coef is None:
            return np.zeros(3)
        return mean_features([phase_deg], [radius_px], self.mean_feature_bounds)[0] @ self._mean_coef

    def geometry_scales(self, phase_deg: float, radius_px: float) -> tuple[np.ndarray, np.ndarray]:
        """``h(alpha, rho)`` and ``v(alpha, rho)`` ``(3,)``: the geometry scales of the slow and of the white part
        (module docstring, "Geometry scales"); ones when the model has none."""
        slow, white = self._scale_coefs
        if slow is None:
            return np.ones(3), np.ones(3)
        f = scale_features([phase_deg], [radius_px], self.mean_feature_bounds)
        return geometry_scale(f, slow)[0], geometry_scale(f, white)[0]

    def transition(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Per-state factors ``(6,)`` (1 for ``c``, ``phi`` for ``b``) and the process noise ``(6, 6)``
        (``(1 - phi^2) Sigma_b`` on ``b``) of the bias states ``(c, b)`` over ``dt_s`` seconds."""
        phi = float(np.exp(-abs(dt_s) / self.tau_s))
        q = np.zeros((6, 6))
        q[3:, 3:] = (1.0 - phi * phi) * self.bias_cov
        return np.array([1.0] * 3 + [phi] * 3), q

    def to_dict(self) -> dict:
        d = asdict(self)
        d["bias_sigma"] = np.sqrt(np.diag(self.bias_cov)).tolist()
        d["constant_sigma"] = np.sqrt(np.diag(self.constant_cov)).tolist()
        d["white_sigma"] = np.sqrt(np.diag(self.white_cov)).tolist()
        return d


def sun_basis(sun_direction_cam: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rotation from image circle components ``(x, y, rho)`` to ``(along, across, rho)``: ``along`` the
    unit projection of the Sun's direction (frame C) on the image plane (+x right, +y down), ``across`` it turned
    +90 deg; identity in x, y when the Sun lies on the boresight."""
    s = np.asarray(sun_direction_cam, dtype=float)[:2]
    n = np.linalg.norm(s)
    u = s / n if n > 1e-9 else np.array([1.0, 0.0])
    return np.array([[u[0], u[1], 0.0], [-u[1], u[0], 0.0], [0.0, 0.0, 1.0]])


def _psd(m: np.ndarray, floor: float) -> np.ndarray:
    m = 0.5 * (m + m.T)
    w, v = np.linalg.eigh(m)
    return (v * np.maximum(w, floor)) @ v.T


def lag_moments(errors: np.ndarray, episodes: np.ndarray, max_lag: int) -> tuple[np.ndarray, np.ndarray]:
    """``M_j`` ``(max_lag + 1, 3, 3)`` and the pair counts, from errors ``(N, 3)`` in sample order (NaN rows:
    frames without a valid measurement) and each row's episode (module docstring)."""
    e = np.asarray(errors, dtype=float)
    ep = np.asarray(episodes)
    moments = np.zeros((max_lag + 1, 3, 3))
    counts = np.zeros(max_lag + 1, dtype=int)
    for j in range(max_lag + 1):
        a, b = e[: len(e) - j], e[j:]
        ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1) & (ep[: len(e) - j] == ep[j:])
        counts[j] = int(ok.sum())
        if counts[j]:
            moments[j] = a[ok].T @ b[ok] / counts[j]
    return moments, counts


def mean_features(phase_deg, radius_px, bounds: tuple = ()) -> np.ndarray:
    """The regressors ``(N, 6)`` of the systematic error: ``1, p, p^2, s, s^2, p s`` with ``p = alpha / 180 deg``
    and ``s = ln(rho / 100 px)`` (``rho`` the measured CAD radius), each clipped to ``bounds`` ``(p_min, p_max,
    s_min, s_max)`` (the calibration's range: no extrapolation of the quadratic beyond it)."""
    p = np.asarray(phase_deg, dtype=float) / 180.0
    s = np.log(np.maximum(np.asarray(radius_px, dtype=float), 1e-3) / 100.0)
    if bounds:
        p, s = np.clip(p, bounds[0], bounds[1]), np.clip(s, bounds[2], bounds[3])
    return np.column_stack([np.ones_like(p), p, p * p, s, s * s, p * s])


def fit_mean(errors: np.ndarray, features: np.ndarray) -> np.ndarray:
    """Least-squares coefficients ``(6, 3)`` of ``errors`` ``(N, 3)`` on ``features`` ``(N, 6)`` over finite
    rows (a tiny ridge keeps a degenerate design, e.g. one phase only, solvable)."""
    ok = np.all(np.isfinite(errors), axis=1) & np.all(np.isfinite(features), axis=1)
    x, y = features[ok], errors[ok]
    return np.linalg.solve(x.T @ x + 1e-6 * len(x) * np.eye(x.shape[1]), x.T @ y)


def out_of_fold_mean(errors: np.ndarray, features: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """Each arc's systematic-error prediction ``(N, 3)`` from the fit on all other arcs (leave one arc out), so
    that the residuals the slow and white parts are fitted to carry the correction's own error on an orbit it was
    not fitted on."""
    out = np.full(errors.shape, np.nan)
    ep = np.asarray(episodes)
    for arc in np.unique(ep[np.all(np.isfinite(errors), axis=1)]):
        sel = ep == arc
        out[sel] = features[sel] @ fit_mean(np.where(sel[:, None], np.nan, errors), features)
    return out


#: The methods whose error models get the geometry scales by default (:func:`marsopnav.nav.evaluate.fit_error_models`):
#: those for which the cross-validation (module docstring, "Geometry scales") found them better in both NEES and RMS.
GEOMETRY_METHODS = ("hough-tuned",)
#: The geometry scales' window: the slow part's samples are means over +-SLOW_WINDOW frames of one arc.
SLOW_WINDOW = 7
#: The geometry scales' range: each of ``h``, ``v`` stays within this factor of its calibration median.
GEOMETRY_SCALE_LIMIT = 3.0


def scale_features(phase_deg, radius_px, bounds: tuple = ()) -> np.ndarray:
    """The geometry scales' regressors ``(N, 3)``: ``1, p, s`` (:func:`mean_features`'s, clipped alike)."""
    return mean_features(phase_deg, radius_px, bounds)[:, [0, 1, 3]]


def geometry_scale(features: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """``exp(f b / 2)`` ``(N, 3)``, the scale of a log-linear variance model, within ``GEOMETRY_SCALE_LIMIT``."""
    log_var = features @ coef
    lim = 2.0 * np.log(GEOMETRY_SCALE_LIMIT)
    return np.exp(0.5 * np.clip(log_var, -lim, lim))


def fit_log_variance(samples: np.ndarray, features: np.ndarray, groups: np.ndarray | None = None) -> np.ndarray:
    """Coefficients ``(3, 3)`` of ``E[x^2] = exp(f b)`` per component from samples ``x`` ``(N, 3)`` (NaN: none),
    ``f``'s first column the constant, by the quasi-Poisson estimating equation ``sum f (x^2 - exp(f b)) = 0``
    (McCullagh & Nelder, *Generalized Linear Models*, 2nd ed., 1989, sections 8.4 and 9.2: a variance model of
    squared residuals with a log link; unlike a regression of ``log x^2``, a sample near zero has little weight
    instead of a large negative one), Newton iterations. With ``groups`` (each sample's arc) every arc has its own
    intercept, profiled out (the conditional Poisson form, ``exp(a_arc) = sum x^2 / sum exp(f b)`` over the arc), so
    that the slopes come from the variation within the arcs: a slow error holds about one sample per arc, and 24
    samples cannot resolve a slope across arcs. The intercept is then set so that the scale's median over the
    samples' frames is 1 (the moments are then fitted in those units)."""
    coef = np.zeros((features.shape[1], 3))
    for j in range(3):
        ok = np.isfinite(samples[:, j]) & np.all(np.isfinite(features), axis=1)
        if ok.sum() < 10 * features.shape[1]:
            continue
        y = samples[ok, j] ** 2
        x = features[ok, 1:]
        g = np.asarray(groups)[ok] if groups is not None else np.zeros(ok.sum(), int)
        _, inv = np.unique(g, return_inverse=True)
        b = np.zeros(x.shape[1])
        for _ in range(25):
            eta = np.exp(x @ b)
            scale = np.bincount(inv, y) / np.bincount(inv, eta)  # the profiled per-arc intercepts
            mu = scale[inv] * eta
            wsum = np.bincount(inv, mu)
            xbar = np.column_stack([np.bincount(inv, mu * x[:, k]) for k in range(x.shape[1])]) / wsum[:, None]
            xc = x - xbar[inv]
            score = xc.T @ (y - mu)
            hess = (xc * mu[:, None]).T @ xc + 1e-6 * np.sum(mu) * np.eye(x.shape[1])
            step = np.linalg.solve(hess, score)
            b = b + np.clip(step, -1.0, 1.0)
            if np.max(np.abs(step)) < 1e-8:
                break
        full = np.concatenate([[0.0], b])
        full[0] = -np.median(features[ok] @ full)
        coef[:, j] = full
    return coef


def slow_and_white_samples(errors: np.ndarray, episodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame ``(N, 3)`` samples of the slow part (the mean over the frames within +-``SLOW_WINDOW`` of one
    arc, at least ``SLOW_WINDOW`` of them valid) and of the white part (the step to the next frame over sqrt(2));
    NaN where there is none."""
    e = np.asarray(errors, dtype=float)
    ep = np.asarray(episodes)
    slow, white = np.full(e.shape, np.nan), np.full(e.shape, np.nan)
    valid = np.all(np.isfinite(e), axis=1)
    for arc in np.unique(ep):
        idx = np.where(ep == arc)[0]
        ok = valid[idx]
        vals = np.where(ok[:, None], e[idx], 0.0)
        csum = np.vstack([np.zeros((1, 3)), np.cumsum(vals, axis=0)])
        cnt = np.concatenate([[0], np.cumsum(ok)])
        k = np.arange(len(idx))
        lo, hi = np.maximum(k - SLOW_WINDOW, 0), np.minimum(k + SLOW_WINDOW + 1, len(idx))
        n = cnt[hi] - cnt[lo]
        keep = ok & (n >= SLOW_WINDOW)
        slow[idx[keep]] = (csum[hi] - csum[lo])[keep] / n[keep, None]
        step = ok[1:] & ok[:-1]
        white[idx[1:][step]] = (e[idx[1:]] - e[idx[:-1]])[step] / np.sqrt(2.0)
    return slow, white


PHASE_BIN_DEG = 15.0
PHASE_BIN_MIN_FRAMES = 20


def phase_angle_deg(r_cam_km: np.ndarray, sun_direction_cam: np.ndarray) -> float:
    """The phase angle (deg) at Mars between the Sun and the camera, from Mars' centre seen from the camera
    ``r_cam_km`` and the Sun's direction, both in frame C."""
    to_camera = -np.asarray(r_cam_km, dtype=float)
    s = np.asarray(sun_direction_cam, dtype=float)
    c = to_camera @ s / (np.linalg.norm(to_camera) * np.linalg.norm(s))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def interpolate_phase_scale(centres_deg: np.ndarray, scales: np.ndarray, phase_deg) -> np.ndarray:
    """``g(alpha)``: the table ``scales`` ``(bins, 3)`` at ``phase_deg`` (a number: ``(3,)``; an array ``(N,)``:
    ``(N, 3)``), linear between the bin centres and constant beyond the outermost (module docstring)."""
    ph = np.asarray(phase_deg, dtype=float)
    return np.stack([np.interp(ph, centres_deg, scales[:, j]) for j in range(3)], axis=-1)


def phase_scale_table(
    errors: np.ndarray, phase_deg: np.ndarray, degree: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Bin centres (deg) and the robust per-component RMS ``(bins, 3)`` of ``errors`` ``(N, 3)`` (module
    docstring); NaN rows are ignored. With ``degree``, the table holds instead a polynomial of that degree in
    ``phase / 180 deg`` fitted to the bins' ``log`` RMS by least squares weighted by each bin's frame count, at
    the same centres (fewer bins than ``degree + 1``: the highest degree they allow)."""
    e = np.asarray(errors, dtype=float)
    ph = np.asarray(phase_deg, dtype=float)
    ok = np.all(np.isfinite(e), axis=1) & np.isfinite(ph)
    centres, scales, counts = [], [], []
    for lo in np.arange(0.0, 180.0, PHASE_BIN_DEG):
        sel = ok & (ph >= lo) & (ph < lo + PHASE_BIN_DEG)
        if sel.sum() >= PHASE_BIN_MIN_FRAMES:
            centres.append(lo + 0.5 * PHASE_BIN_DEG)
            scales.append(np.sqrt(np.median(e[sel] ** 2, axis=0) / chi2.median(1)))
            counts.append(sel.sum())
    if not centres:
        raise NavOptionsError(
            f"error model: no phase bin holds {PHASE_BIN_MIN_FRAMES} valid calibration frames: render more"
        )
    centres, scales = np.array(centres), np.maximum(np.array(scales), 1e-3)
    if degree is not None:
        x = centres / 180.0
        deg = min(degree, len(centres) - 1)
        w = np.sqrt(np.array(counts, dtype=float))
        design = np.vander(x, deg + 1)
        coef, *_ = np.linalg.lstsq(design * w[:, None], np.log(scales) * w[:, None], rcond=None)
        scales = np.exp(design @ coef)
    return centres, scales


def fit_error_model(
    method: str,
    errors: np.ndarray,
    episodes: np.ndarray,
    cadence_s: float,
    phase_deg: np.ndarray,
    max_lag: int = 60,
    white: str = "calibrated",
    floor: float = 1e-4,
    gate_probability: float = 0.9999,
    phase_degree: int | None = None,
    confidence: float | None = 0.95,
    radius_px: np.ndarray | None = None,
    geometry: bool | str = False,
) -> ErrorModel:
    """The phase scale and the Gauss-Markov + white model of one method's normalized Sun-aligned circle errors
    ``(N, 3)`` with each frame's phase angle ``phase_deg`` (module docstring; ``floor``: the smallest eigenvalue
    kept in either covariance; ``confidence``: the slow parts' covariances are taken at that one-sided upper
    confidence bound, module docstring; None: the moment estimates as they are; ``geometry``: with the geometry
    scales ``h``, ``v`` of the slow and white parts, module docstring, which need ``radius_px``; ``"slow"`` or
    ``"white"``: only that part's, the other ones, a cross-validation variant).

    Raises :class:`marsopnav.nav.hough.NavOptionsError` when fewer than ``2 max_lag`` pairs exist at the longest
    lag (the calibration sequences are too short or hold too few valid frames)."""
    if white not in ("calibrated", "own"):
        raise NavOptionsError(f"ErrorModel.white = {white!r}: expected 'calibrated' or 'own'")
    if geometry not in (False, True, "slow", "white"):
        raise NavOptionsError(f"error model geometry = {geometry!r}: expected a bool, 'slow' or 'white'")
    centres, scales = phase_scale_table(errors, phase_deg, phase_degree)
    g = interpolate_phase_scale(centres, scales, np.nan_to_num(np.asarray(phase_deg, dtype=float)))
    e = np.asarray(errors, dtype=float) / g
    norm2 = np.sum(e * e, axis=1)
    scale2 = np.nanmedian(norm2) / chi2.median(3)
    e[norm2 > scale2 * chi2.ppf(gate_probability, 3)] = np.nan
    mean_coef, bounds = (), ()
    if radius_px is not None:  # the systematic part, then the residuals of its leave-one-arc-out predictions
        ok = np.all(np.isfinite(e), axis=1)
        feats = mean_features(np.nan_to_num(phase_deg), radius_px)
        p, s = feats[ok, 1], feats[ok, 3]
        bounds = (float(p.min()), float(p.max()), float(s.min()), float(s.max()))
        feats = mean_features(np.nan_to_num(phase_deg), radius_px, bounds)
        mean_coef = tuple(fit_mean(e, feats).ravel().tolist())
        e = e - out_of_fold_mean(e, feats, episodes)
    slow_coef = white_coef = ()
    h = v = np.ones_like(e)
    if geometry:
        if radius_px is None:
            raise NavOptionsError(f"{method} error model: the geometry scales need the radii (the systematic part)")
        sfeat = scale_features(np.nan_to_num(phase_deg), radius_px, bounds)
        slow_samples, white_samples = slow_and_white_samples(e, episodes)
        none = np.zeros((sfeat.shape[1], 3))  # log-variance coefficients of a scale of one
        sc_ = fit_log_variance(slow_samples, sfeat, episodes) if geometry != "white" else none
        # white = "own": the method's covariance is the white part as it comes, no scale on it (v = 1)
        wc_ = fit_log_variance(white_samples, sfeat) if white == "calibrated" and geometry != "slow" else none
        h, v = geometry_scale(sfeat, sc_), geometry_scale(sfeat, wc_)
        slow_coef, white_coef = tuple(sc_.ravel().tolist()), tuple(wc_.ravel().tolist())
    moments, counts = lag_moments(e / h, episodes, max_lag)
    if counts[-1] < 2 * max_lag:
        raise NavOptionsError(
            f"{method} error model: {counts[-1]} frame pairs {max_lag} images apart in the calibration sequences, "
            f"fewer than {2 * max_lag}: render longer sequences (bench/nav-calib-seq-*.toml)"
        )
    lags = np.arange(1, max_lag + 1)
    best = None
    for tau in np.geomspace(cadence_s, max_lag * cadence_s, 121):
        rho = np.exp(-lags * cadence_s / tau)
        design = np.column_stack([np.ones_like(rho), rho])
        coef, *_ = np.linalg.lstsq(design, moments[1:].reshape(max_lag, 9), rcond=None)
        sc, sb = (0.5 * (c.reshape(3, 3) + c.reshape(3, 3).T) for c in coef)
        cost = float(np.sum((moments[1:] - sc - rho[:, None, None] * sb) ** 2))
        if best is None or cost < best[0]:
            best = (cost, tau, sc, sb)
    _, tau, sc, sb = best
    arcs = len(np.unique(np.asarray(episodes)[np.all(np.isfinite(e), axis=1)]))
    inflate = 1.0 if confidence is None else arcs / chi2.ppf(1.0 - confidence, arcs)
    sigma_c = _psd(sc, floor)
    sigma_b = _psd(sb, floor)
    if white == "own":
        sigma_w = np.eye(3)
    else:  # from the step between neighbours (module docstring), not from the fit's extrapolation to lag 0
        rho1 = np.exp(-cadence_s / tau)
        wm = lag_moments(e / v, episodes, 1)[0] if geometry else moments[:2]
        ok = np.all(np.isfinite(e), axis=1)
        ratio = (h / v)[ok]
        slow_in_white = (ratio.T @ ratio / max(len(ratio), 1)) * sigma_b  # h_i h_j / (v_i v_j) Sigma_b, averaged
        sigma_w = _psd(wm[0] - 0.5 * (wm[1] + wm[1].T) - (1.0 - rho1) * slow_in_white, floor)
    sigma_c, sigma_b = inflate * sigma_c, inflate * sigma_b
    return ErrorModel(
        method=method,
        bias_cov_flat=tuple(sigma_b.ravel().tolist()),
        tau_s=float(tau),
        constant_cov_flat=tuple(sigma_c.ravel().tolist()),
        white_cov_flat=tuple(sigma_w.ravel().tolist()),
        phase_centres_deg=tuple(centres.tolist()),
        phase_scales_flat=tuple(scales.ravel().tolist()),
        white=white,
        mean_coef_flat=mean_coef,
        mean_feature_bounds=bounds,
        slow_scale_coef_flat=slow_coef,
        white_scale_coef_flat=white_coef,
        frames=int(counts[0]),
        outliers=int(np.sum(np.isfinite(norm2)) - counts[0]),
        pairs=int(counts.sum() - counts[0]),
    )
