"""A square-root unscented Kalman filter for the spacecraft's orbit about Mars, as the paper configures it.

State ``x = (r_km, v_km_per_s)`` in frame N (ICRF axes, Mars-centred). Process model: two-body gravity plus J2
about Mars' IAU pole (:mod:`marsopnav.scenes.dynamics`), integrated with classical RK4 in steps of at most
``UKFOptions.max_step_s``, and a white-noise acceleration of spectral density ``q`` (km^2/s^3) giving
``Q = q [[dt^3 / 3 I, dt^2 / 2 I], [dt^2 / 2 I, dt I]]`` (Bar-Shalom, Li and Kirubarajan, *Estimation with
Applications to Tracking and Navigation*, 2001, section 6.2.2). The truth's forces the model leaves out are the
third bodies (Sun, Earth, Jupiter; ``job.dynamics = "full"``): along the reference orbit 1.0e-10 to 5.4e-10
km/s^2 (median 4.7e-10; ``bench/nav.py`` prints it per evaluated dataset), varying on a time scale ``|a| / |da/dt|``
of about 3e4 s (0.8e-10 to 4.3e-10 on the calibration orbits: a one-off measurement first recorded in commit c94a7cb,
no command in the tree prints it). As a first-order Gauss-Markov acceleration that is a white-noise density ``q = 2
sigma_a^2 tau_a`` of about 2e-14 km^2/s^3. The default ``q = 1e-10`` km^2/s^3 is 5,000 times that: it is not the
dynamics' uncertainty but the filter's allowance for the image errors' slow parts that the error model
(:mod:`marsopnav.nav.errormodel`) does not capture. It is chosen on the calibration arcs, not on the evaluated
sequences: leave-one-arc-out cross-validation on the 24 Basilisk-sensor arcs (``bench/nav_calibration_cv.py
--process-noise 1e-13,1e-12,1e-11,1e-10``; numbers in :mod:`marsopnav.nav.errormodel`) puts 1e-10 best or level for
every method, at the grid's top (larger values were not tried; the arcs are 150 images long, the reference 600, so
the choice is made on shorter arcs than it is used on). An earlier session had picked the same value on the evaluated
sequences themselves (one-off runs first recorded in commits 9b17df4 and c94a7cb).
Measurement: the position in frame N with its covariance ``R`` (from any image method), ``h(x) = r``.

Unscented transform: scaled sigma points (Julier 2002; van der Merwe and Wan, "The square-root unscented Kalman
filter for state and parameter estimation", ICASSP 2001), ``lambda = alpha^2 (n + kappa) - n``, ``gamma =
sqrt(n + lambda)``, ``Wm0 = lambda / (n + lambda)``, ``Wc0 = Wm0 + 1 - alpha^2 + beta``, ``Wi = 1 / (2 (n + lambda))``;
the paper's Table 4 gives alpha 0.02, beta 2, kappa 0. The square root ``S`` (``P = S S^T``, lower triangular) is
carried through QR factorizations and rank-one Cholesky updates/downdates (van der Merwe and Wan, Algorithm 3.1);
a downdate that would lose positive definiteness (the large negative ``Wc0`` of a small alpha) falls back to the
Cholesky factor of the symmetrized full covariance, and is counted in ``fallbacks``.

Basilisk's ``noiseSF`` (REFERENCE section 2; ``relativeODuKF.c``, ``relODuKFMeasUpdate``) scales the sigma points'
measurement spread before the QR step, the central point's downdate left unscaled:
``Pyy = noiseSF^2 sum_(i>=1) Wc_i dy_i dy_i^T + Wc_0 dy_0 dy_0^T + R`` (``noise_sf = 1``: the textbook filter).
``discrete_process_noise`` gives Basilisk's process noise instead of the continuous one: ``diag(sigma_r^2 I,
sigma_v^2 I)`` (km, km/s) added at every time update whatever its length (``relODuKFTimeUpdate`` appends
``chol(qNoise)`` to the QR; Basilisk reads ``qNoise`` in km although its other inputs are in m), a zero-length
update included. ``basilisk_measurement_factor`` reproduces how ``relODuKFMeasUpdate`` adds ``R``: it copies the
lower Cholesky factor ``L`` (``R = L L^T``) into the rows of the matrix it QR-factors, so its ``Pyy`` holds
``L^T L`` (same eigenvalues, other axes) where ``R`` belongs; the time update transposes its factor, this one does
not. Measured on the 600-image reference: with it our paper-mode filter gives Basilisk's own relativeODuKF
position error to 0.3 % (``bench/nav.py --peer``), without it 0.89 % instead of 1.16 % RMS.

Measurement biases (:mod:`marsopnav.nav.errormodel`): states ``x[6:]`` (px) with ``b' = phi b + u`` over a
prediction (``bias_transition(dt) -> (phi, Q_b)``) seen through the measurement's Jacobian ``D`` (km per px,
frame N): ``h(x) = r + D b``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular

from marsopnav.scenes.constants import MARS_EQUATORIAL_RADIUS_KM, MARS_GM_KM3_PER_S2, MARS_J2
from marsopnav.scenes.dynamics import point_mass_acceleration, zonal_acceleration

from .hough import NavOptionsError


@dataclass(frozen=True)
class UKFOptions:
    """Filter settings (defaults: the paper's Table 4 with noiseSF 1; ``noise_sf = 5`` is the paper's value)."""

    alpha: float = 0.02
    beta: float = 2.0
    kappa: float = 0.0
    noise_sf: float = 1.0
    process_noise_km2_per_s3: float = 1e-10
    mu_km3_per_s2: float = MARS_GM_KM3_PER_S2
    j2: float = MARS_J2
    reference_radius_km: float = MARS_EQUATORIAL_RADIUS_KM
    max_step_s: float = 10.0
    discrete_process_noise: tuple[float, float] | None = None
    basilisk_measurement_factor: bool = False

    def check(self) -> UKFOptions:
        if not 0 < self.alpha <= 1:
            raise NavOptionsError(f"UKFOptions.alpha = {self.alpha} must lie in (0, 1]")
        if (
            self.beta < 0
            or self.noise_sf <= 0
            or self.process_noise_km2_per_s3 < 0
            or self.max_step_s <= 0
            or (self.discrete_process_noise is not None and min(self.discrete_process_noise) < 0)
        ):
            raise NavOptionsError(
                "UKFOptions: beta >= 0, noise_sf > 0, process_noise_km2_per_s3 >= 0, max_step_s > 0, "
                "discrete_process_noise >= 0"
            )
        if self.kappa + 6 <= 0:
            raise NavOptionsError(f"UKFOptions.kappa = {self.kappa} must exceed -6 (the state's dimension)")
        return self


def cholupdate(s_lower: np.ndarray, x: np.ndarray, sign: float) -> np.ndarray:
    """Lower-triangular ``S'`` with ``S' S'^T = S S^T + sign x x^T`` (``sign`` +1 or -1; Golub and Van Loan
    section 6.5.4). Raises ``np.linalg.LinAlgError`` when a downdate loses positive definiteness."""
    s = np.array(s_lower, dtype=float, copy=True)
    x = np.array(x, dtype=float, copy=True)
    n = len(x)
    for k in range(n):
        r2 = s[k, k] ** 2 + sign * x[k] ** 2
        if not r2 > 0:
            raise np.linalg.LinAlgError("Cholesky downdate lost positive definiteness")
        r = np.sqrt(r2)
        c, sn = r / s[k, k], x[k] / s[k, k]
        s[k, k] = r
        if k + 1 < n:
            s[k + 1 :, k] = (s[k + 1 :, k] + sign * sn * x[k + 1 :]) / c
            x[k + 1 :] = c * x[k + 1 :] - sn * s[k + 1 :, k]
    return s


def _qr_lower(a: np.ndarray) -> np.ndarray:
    """Lower-triangular ``S`` with ``S S^T = A A^T`` for ``A`` of shape ``(n, m)``, ``m >= n``."""
    r = np.linalg.qr(a.T, mode="r")
    s = r.T
    signs = np.sign(np.diag(s))
    signs[signs == 0] = 1.0
    return s * signs[None, :]


def _robust_sqrt(dev: np.ndarray, w_pos: float, w0: float, extra: np.ndarray | None) -> tuple[np.ndarray, bool]:
    """Square root of ``w_pos sum_i dev_i dev_i^T + w0 dev_0 dev_0^T (+ extra extra^T)`` (columns of ``dev``)."""
    cols = [np.sqrt(w_pos) * dev[:, 1:]]
    if extra is not None:
        cols.append(extra)
    s = _qr_lower(np.hstack(cols))
    try:
        return cholupdate(s, np.sqrt(abs(w0)) * dev[:, 0], np.sign(w0) if w0 != 0 else 1.0), False
    except np.linalg.LinAlgError:
        full = s @ s.T + w0 * np.outer(dev[:, 0], dev[:, 0])
        full = 0.5 * (full + full.T)
        evals, evecs = np.linalg.eigh(full)
        floor = 1e-12 * max(float(evals.max()), 1e-30)
        return np.linalg.cholesky((evecs * np.maximum(evals, floor)) @ evecs.T), True


def two_body_j2_derivative(states: np.ndarray, options: UKFOptions, pole_unit: np.ndarray) -> np.ndarray:
    """Time derivative of states ``(..., 6)`` under two-body + J2 gravity (frame N, km and km/s)."""
    r, v = states[..., :3], states[..., 3:]
    a = point_mass_acceleration(r, options.mu_km3_per_s2)
    a = a + zonal_acceleration(r, pole_unit, options.mu_km3_per_s2, options.reference_radius_km, {2: options.j2})
    return np.concatenate([v, a], axis=-1)


def propagate_states(states: np.ndarray, dt_s: float, options: UKFOptions, pole_unit: np.ndarray) -> np.ndarray:
    """RK4 propagation of states ``(..., 6)`` by ``dt_s`` in ``ceil(|dt| / max_step_s)`` equal steps."""
    steps = max(1, int(np.ceil(abs(dt_s) / options.max_step_s)))
    h = dt_s / steps
    y = np.array(states, dtype=float)
    for _ in range(steps):
        k1 = two_body_j2_derivative(y, options, pole_unit)
        k2 = two_body_j2_derivative(y + 0.5 * h * k1, options, pole_unit)
        k3 = two_body_j2_derivative(y + 0.5 * h * k2, options, pole_unit)
        k4 = two_body_j2_derivative(y + h * k3, options, pole_unit)
        y = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


class SquareRootUKF:
    """``predict(dt_s)`` and ``update(z_km, r_km2)``; ``x`` and ``P`` as arrays, ``S`` its square root.

    The state is ``(r, v)`` (6,) or ``(r, v, b)``: ``b`` (px) measurement biases (module docstring) propagated by
    ``bias_transition(dt_s) -> (phi, Q_b)`` (required when the state has more than six components).
    """

    def __init__(
        self, x0: np.ndarray, p0: np.ndarray, options: UKFOptions, pole_unit: np.ndarray, bias_transition=None
    ):
        self.options = options.check()
        if len(x0) > 6 and bias_transition is None:
            raise NavOptionsError("SquareRootUKF: a state with bias components needs a bias_transition")
        self.bias_transition = bias_transition
        self.x = np.array(x0, dtype=float)
        self.S = np.linalg.cholesky(0.5 * (p0 + np.asarray(p0).T))
        self.pole_unit = np.asarray(pole_unit, dtype=float)
        n = self.x.size
        lam = options.alpha**2 * (n + options.kappa) - n
        self.gamma = np.sqrt(n + lam)
        self.wm0 = lam / (n + lam)
        self.wc0 = self.wm0 + 1.0 - options.alpha**2 + options.beta
        self.wi = 1.0 / (2.0 * (n + lam))
        self.fallbacks = 0
        self.last_nis = float("nan")
        self.last_whitened_innovation = np.full(3, np.nan)

    @property
    def P(self) -> np.ndarray:
        return self.S @ self.S.T

    def _sigma_points(self) -> np.ndarray:
        g = self.gamma * self.S
        return np.vstack([self.x, self.x + g.T, self.x - g.T])

    def _mean(self, pts: np.ndarray) -> np.ndarray:
        return self.wm0 * pts[0] + self.wi * np.sum(pts[1:], axis=0)

    def predict(self, dt_s: float) -> None:
        """Propagate the sigma points by ``dt_s`` seconds and add the process noise (a zero-length update adds
        only Basilisk's discrete noise, when set)."""
        discrete = self.options.discrete_process_noise
        if dt_s == 0 and discrete is None:
            return
        pts = self._sigma_points()
        if dt_s != 0:
            pts[:, :6] = propagate_states(pts[:, :6], dt_s, self.options, self.pole_unit)
        n = self.x.size
        q_mat = np.zeros((n, n))
        if n > 6:
            phi, q_mat[6:, 6:] = self.bias_transition(dt_s)
            pts[:, 6:] *= phi
        self.x = self._mean(pts)
        dt = abs(dt_s)
        if discrete is not None:
            q_mat[:6, :6] = np.diag([discrete[0] ** 2] * 3 + [discrete[1] ** 2] * 3)
        else:
            q_mat[:6, :6] = self.options.process_noise_km2_per_s3 * np.block(
                [[dt**3 / 3 * np.eye(3), dt**2 / 2 * np.eye(3)], [dt**2 / 2 * np.eye(3), dt * np.eye(3)]]
            )
        extra = np.linalg.cholesky(q_mat + 1e-30 * np.eye(n)) if np.any(q_mat) else None
        self.S, fell = _robust_sqrt((pts - self.x).T, self.wi, self.wc0, extra)
        self.fallbacks += fell

    def innovation(
        self,
        z_km: np.ndarray,
        r_km2: np.ndarray,
        bias_jacobian_km: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Innovation ``nu``, its covariance ``Pyy``, the cross covariance ``Pxy`` and ``Syy`` (noiseSF applied as
        Basilisk does: module docstring)."""
        pts = self._sigma_points()
        ys = pts[:, :3]
        if self.x.size > 6:
            if bias_jacobian_km is None:
                raise NavOptionsError("SquareRootUKF.update: the bias states need the measurement's bias_jacobian_km")
            ys = ys + pts[:, 6:] @ np.asarray(bias_jacobian_km, dtype=float).T
        y_mean = self._mean(ys)
        dy = (ys - y_mean).T
        dx = (pts - self.x).T
        spread = dy.copy()
        spread[:, 1:] *= self.options.noise_sf
        r_factor = np.linalg.cholesky(np.asarray(r_km2, dtype=float))
        if self.options.basilisk_measurement_factor:
            r_factor = r_factor.T  # adds L^T L (module docstring)
        syy, fell = _robust_sqrt(spread, self.wi, self.wc0, r_factor)
        self.fallbacks += fell
        pxy = self.wi * dx[:, 1:] @ dy[:, 1:].T + self.wc0 * np.outer(dx[:, 0], dy[:, 0])
        return np.asarray(z_km, dtype=float) - y_mean, syy @ syy.T, pxy, syy

    def update(
        self,
        z_km: np.ndarray,
        r_km2: np.ndarray,
        gate: float | None = None,
        bias_jacobian_km: np.ndarray | None = None,
        test_only: bool = False,
    ) -> tuple[bool, float]:
        """Measurement update with a position ``z_km`` (frame N) of covariance ``r_km2`` (and, with bias states,
        the Jacobian ``D`` ``(3, n - 6)`` of the measurement on them, km per px, frame N).

        Returns ``(used, nis)``; with ``gate`` set, a measurement whose NIS ``nu^T Pyy^-1 nu`` exceeds it is
        rejected and the state left unchanged (``test_only``: the innovation and its NIS only, never used).
        ``last_whitened_innovation`` keeps ``Syy^-1 nu`` (``Pyy = Syy Syy^T``), white unit noise for a consistent
        filter.
        """
        nu, pyy, pxy, syy = self.innovation(z_km, r_km2, bias_jacobian_km)
        # Syy is lower triangular (QR and Cholesky factors), so one triangular solve whitens nu: Syy^-1 nu is N(0, I)
        # for a consistent filter and its squared norm is the NIS nu^T Pyy^-1 nu.
        whitened = solve_triangular(syy, nu, lower=True)
        nis = float(whitened @ whitened)
        self.last_nis = nis
        self.last_whitened_innovation = whitened
        if test_only or (gate is not None and nis > gate):
            return False, nis
        gain = solve_triangular(syy, solve_triangular(syy, pxy.T, lower=True), lower=True, trans="T").T
        self.x = self.x + gain @ nu
        u = gain @ syy
        s = self.S
        try:
            for j in range(u.shape[1]):
                s = cholupdate(s, u[:, j], -1.0)
        except np.linalg.LinAlgError:
            full = self.P - gain @ pyy @ gain.T
            full = 0.5 * (full + full.T)
            evals, evecs = np.linalg.eigh(full)
            s = np.linalg.cholesky((evecs * np.maximum(evals, 1e-12 * evals.max())) @ evecs.T)
            self.fallbacks += 1
        self.S = s
        return True, nis
