"""Navigation mathematics against closed forms, finite differences, Monte Carlo and a textbook Kalman filter."""

from __future__ import annotations

import numpy as np
import pytest

from marsopnav.nav.consistency import (
    chi2_bounds,
    fraction_inside,
    fraction_inside_run_averaged,
    normalized_error_squared,
    percent_error,
)
from marsopnav.nav.hough import NavOptionsError, hough_options
from marsopnav.nav.limb import LimbFailure, LimbOptions, horizon_position
from marsopnav.nav.measurement import CameraModel, circle_to_position, position_to_circle, to_inertial
from marsopnav.nav.ukf import SquareRootUKF, UKFOptions, cholupdate, propagate_states
from marsopnav.renderer.labels import limb_points_body
from marsopnav.scenes.constants import MARS_RADII_KM
from marsopnav.scenes.frames import dcm_from_mrp, dcm_look_at
from marsopnav.scenes.orientation import dcm_body_from_inertial

CAMERA = CameraModel(491.8, 491.8, 255.5, 255.5, 512, 512)


def test_pixel_line_jacobian_matches_finite_differences():
    """The analytic covariance is J Sigma J^T: compare J column by column with central differences (h = 1e-4 px;
    the truncation error ~h^2 |r'''| is ~1e-8 km against columns of ~10-60 km per px)."""
    circle = np.array([300.2, 190.7, 151.3])
    r, _ = circle_to_position(circle, np.eye(3), CAMERA)
    h = 1e-4
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        plus = circle_to_position(circle + e, np.eye(3), CAMERA)[0]
        minus = circle_to_position(circle - e, np.eye(3), CAMERA)[0]
        fd = (plus - minus) / (2 * h)
        sigma = np.zeros((3, 3))
        sigma[k, k] = 1.0
        _, cov = circle_to_position(circle, sigma, CAMERA)
        assert np.allclose(np.outer(fd, fd), cov, rtol=1e-6, atol=1e-9)
    assert np.allclose(position_to_circle(r, CAMERA), circle, atol=1e-9)


def test_to_inertial_adds_attitude_noise_across_the_line_of_sight():
    r_c = np.array([0.0, 0.0, 10000.0])
    dcm = dcm_from_mrp([0.1, -0.2, 0.05])
    r_n, cov = to_inertial(r_c, np.zeros((3, 3)), dcm, 1e-5)
    assert np.allclose(r_n, -dcm.T @ r_c)
    cov_c = dcm @ cov @ dcm.T
    assert np.allclose(np.diag(cov_c), [1e-2, 1e-2, 0.0], atol=1e-12)  # (1e4 km * 1e-5 rad)^2 across, 0 along


def _limb_scene(position_n=(-6000.0, 7000.0, 2500.0), off_mrp=(0.01, -0.02, 0.005)):
    dcm_bn = dcm_body_from_inertial(7285.25)
    p_n = np.asarray(position_n)
    dcm_cn = dcm_from_mrp(off_mrp) @ dcm_look_at(p_n, np.zeros(3), np.array([0.0, 0.0, 1.0]))
    p_b = dcm_bn @ p_n
    limb_b = limb_points_body(p_b, MARS_RADII_KM, 400)
    limb_c = (limb_b - p_b) @ (dcm_cn @ dcm_bn.T).T
    pts = CAMERA.project(limb_c)
    inside = (pts[:, 0] > 0) & (pts[:, 0] < 511) & (pts[:, 1] > 0) & (pts[:, 1] < 511)
    return pts[inside], dcm_cn, dcm_bn, p_n


def test_horizon_solution_is_exact_on_the_ellipsoid_limb():
    """Exact limb points of the IAU ellipsoid (renderer/labels.py's construction) give the camera position to
    rounding (Christian's solution is exact for noise-free points): 1e-8 relative."""
    pts, dcm_cn, dcm_bn, p_n = _limb_scene()
    r_cam, cov, stats = horizon_position(pts, CAMERA, dcm_bn @ dcm_cn.T, options=LimbOptions(radius_bias_sigma_px=0.0))
    assert np.linalg.norm(-dcm_cn.T @ r_cam - p_n) / np.linalg.norm(p_n) < 1e-8
    assert stats["inliers"] == len(pts)


def test_horizon_covariance_matches_monte_carlo_and_ransac_drops_outliers():
    """Points with 0.3 px Gaussian noise, 300 trials: the empirical covariance of the estimate agrees with the
    analytic one (correlation factor 1, no bias term) to 25 % on its trace (sampling error of a 300-trial variance is
    ~8 %, and the analytic form is first order); 15 % gross outliers (5-40 px off the limb, across it) leave the
    solution within 3 sigma."""
    pts, dcm_cn, dcm_bn, p_n = _limb_scene()
    dcm_pc = dcm_bn @ dcm_cn.T
    opts = LimbOptions(correlation_px=1.0, radius_bias_sigma_px=0.0, edge_sigma_floor_px=0.01, ransac_iterations=20)
    rng = np.random.default_rng(1)
    truth = -dcm_cn @ p_n
    est, covs = [], []
    for _ in range(300):
        r, c, _ = horizon_position(pts + rng.normal(0, 0.3, pts.shape), CAMERA, dcm_pc, options=opts)
        est.append(r)
        covs.append(c)
    est = np.array(est)
    emp = np.cov(est.T)
    pred = np.mean(covs, axis=0)
    assert np.trace(emp) == pytest.approx(np.trace(pred), rel=0.25)
    assert np.all(np.abs(est.mean(axis=0) - truth) < 4 * np.sqrt(np.diag(pred) / 300) + 1e-3)

    noisy = pts + rng.normal(0, 0.3, pts.shape)
    bad = rng.choice(len(pts), int(0.15 * len(pts)), replace=False)
    radial = pts[bad] - CAMERA.project(truth)
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    noisy[bad] += rng.uniform(5, 40, (len(bad), 1)) * rng.choice([-1, 1], (len(bad), 1)) * radial
    r, c, stats = horizon_position(noisy, CAMERA, dcm_pc, options=opts)
    assert np.all(np.abs(r - truth) < 3 * np.sqrt(np.diag(c)))
    assert stats["inliers"] <= len(pts) - len(bad) + 2


def test_horizon_refuses_too_few_points():
    pts, dcm_cn, dcm_bn, _ = _limb_scene()
    with pytest.raises(LimbFailure, match="fewer than"):
        horizon_position(pts[:5], CAMERA, dcm_bn @ dcm_cn.T)


def test_cholupdate_updates_and_downdates():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 9))
    p = a @ a.T
    s = np.linalg.cholesky(p)
    x = rng.normal(size=6)
    assert np.allclose(cholupdate(s, x, 1.0) @ cholupdate(s, x, 1.0).T, p + np.outer(x, x))
    small = 0.1 * x
    down = cholupdate(s, small, -1.0)
    assert np.allclose(down @ down.T, p - np.outer(small, small))
    with pytest.raises(np.linalg.LinAlgError):
        cholupdate(s, 100 * x, -1.0)


def test_ukf_equals_the_kalman_filter_on_a_linear_case_and_its_nees_is_consistent():
    """With gravity off the process is a constant-velocity model and the measurement linear: the unscented filter
    must reproduce the textbook Kalman filter (to 1e-6 relative: the alpha = 0.02 sigma points carry large weights)
    and, over 50 Monte-Carlo runs with noise drawn from its own models, its run-averaged NEES must stay inside the
    95 % chi-square bounds at least 90 % of the time (expected: 95 %)."""
    q, dt, sigma_z = 1e-6, 60.0, 0.5
    opts = UKFOptions(mu_km3_per_s2=0.0, j2=0.0, process_noise_km2_per_s3=q, max_step_s=60.0)
    f = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
    qm = q * np.block([[dt**3 / 3 * np.eye(3), dt**2 / 2 * np.eye(3)], [dt**2 / 2 * np.eye(3), dt * np.eye(3)]])
    h = np.hstack([np.eye(3), np.zeros((3, 3))])
    r = sigma_z**2 * np.eye(3)
    p0 = np.diag([4.0] * 3 + [1e-2] * 3)
    pole = np.array([0.0, 0.0, 1.0])
    assert np.allclose(propagate_states(np.arange(6.0), dt, opts, pole), f @ np.arange(6.0))
    rng = np.random.default_rng(3)
    runs, steps = 50, 40
    nees = np.zeros((runs, steps))
    for run in range(runs):
        truth = np.concatenate([rng.normal(0, 1000, 3), rng.normal(0, 1, 3)])
        x0 = truth + rng.multivariate_normal(np.zeros(6), p0)
        ukf = SquareRootUKF(x0, p0, opts, pole)
        x_kf, p_kf = x0.copy(), p0.copy()
        for k in range(steps):
            truth = f @ truth + rng.multivariate_normal(np.zeros(6), qm)
            z = h @ truth + rng.normal(0, sigma_z, 3)
            ukf.predict(dt)
            ukf.update(z, r)
            x_kf, p_kf = f @ x_kf, f @ p_kf @ f.T + qm
            gain = p_kf @ h.T @ np.linalg.inv(h @ p_kf @ h.T + r)
            x_kf, p_kf = x_kf + gain @ (z - h @ x_kf), (np.eye(6) - gain @ h) @ p_kf
            if run == 0:
                assert np.allclose(ukf.x, x_kf, rtol=1e-6, atol=1e-6)
                assert np.allclose(ukf.P, p_kf, rtol=1e-5, atol=1e-9)
            nees[run, k] = normalized_error_squared(ukf.x - truth, ukf.P)
    assert fraction_inside(nees, 6)[0] >= 0.9
    assert fraction_inside_run_averaged(nees, 6)[0] >= 0.9  # independent runs: the N-run test holds too


def _kalman_nees_with_shared_images(seed: int, shared: bool, runs: int = 10, steps: int = 200) -> np.ndarray:
    """NEES ``(runs, steps)`` of a textbook Kalman filter (constant velocity, position measured, every model
    exact, so the filter is consistent by construction) whose runs draw their initial errors independently and
    share the trajectory and the measurement errors (``shared``, as nav-eval's runs share the orbit and the
    images) or draw their own."""
    dt, q, sigma_z = 60.0, 1e-8, 0.5
    f = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
    qm = q * np.block([[dt**3 / 3 * np.eye(3), dt**2 / 2 * np.eye(3)], [dt**2 / 2 * np.eye(3), dt * np.eye(3)]])
    h = np.hstack([np.eye(3), np.zeros((3, 3))])
    r = sigma_z**2 * np.eye(3)
    p0 = np.diag([4.0] * 3 + [1e-2] * 3)
    rng = np.random.default_rng(seed)

    def draw():
        truth = [np.zeros(6)]
        for _ in range(steps):
            truth.append(f @ truth[-1] + rng.multivariate_normal(np.zeros(6), qm))
        return truth, rng.normal(0, sigma_z, (steps, 3))

    common = draw()
    nees = np.zeros((runs, steps))
    for run in range(runs):
        truth, noise = common if shared else draw()
        x, p = truth[0] + rng.multivariate_normal(np.zeros(6), p0), p0.copy()
        for k in range(steps):
            x, p = f @ x, f @ p @ f.T + qm
            gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
            x = x + gain @ (h @ truth[k + 1] + noise[k] - h @ x)
            p = (np.eye(6) - gain @ h) @ p
            nees[run, k] = normalized_error_squared(x - truth[k + 1], p)
    return nees


def test_run_averaged_nees_test_rejects_a_consistent_filter_whose_runs_share_the_images():
    """Bar-Shalom 5.4.2's N-run average assumes independent runs. With the measurement errors common to all runs
    (nav-eval's case) the run average of a consistent filter scatters like one run, and the narrow chi2(6N)/N
    interval keeps only about half the steps (measured 0.38-0.55 over ten seeds); the per-(run, step) single-run
    interval keeps about 95 % (measured 0.92-0.98). With runs fully independent both tests pass (measured 0.93-0.97
    run-averaged, seeds 0-5), so the failure is the shared images', not the filter's. Bounds: 0.9 and 0.7 leave
    room for the scatter of 200 correlated steps."""
    shared = _kalman_nees_with_shared_images(0, shared=True)
    assert fraction_inside(shared, 6)[0] >= 0.9
    assert fraction_inside_run_averaged(shared, 6)[0] < 0.7
    independent = _kalman_nees_with_shared_images(0, shared=False)
    assert fraction_inside(independent, 6)[0] >= 0.9
    assert fraction_inside_run_averaged(independent, 6)[0] >= 0.85


def test_chi2_bounds_and_percent_error():
    lo, hi = chi2_bounds(3)
    assert lo == pytest.approx(0.2158, abs=1e-4) and hi == pytest.approx(9.348, abs=1e-3)  # chi2(3) table values
    assert percent_error(np.array([[101.0, 0, 0]]), np.array([[100.0, 0, 0]]))[0] == pytest.approx(1.0)


def test_bad_options_are_named():
    with pytest.raises(NavOptionsError, match="unknown Hough set"):
        hough_options("fast")
    with pytest.raises(NavOptionsError, match="alpha"):
        UKFOptions(alpha=0.0).check()
    with pytest.raises(NavOptionsError, match="smoothing_sigma_px"):
        LimbOptions(smoothing_sigma_px=-1).check()


def test_ukf_bias_state_recovers_a_constant_measurement_bias():
    """A measurement offset b = 1.5 px seen through a varying sensitivity d (km per px) is observable from the
    dynamics: the seven-state filter (a Gauss-Markov bias of infinite time constant: phi = 1, no process noise)
    must recover it within 3 sigma (and to better than 0.2 px) and keep the position error within 3 sigma."""
    dt, sigma_z = 60.0, 0.2
    opts = UKFOptions(mu_km3_per_s2=0.0, j2=0.0, process_noise_km2_per_s3=1e-12, max_step_s=60.0)
    pole = np.array([0.0, 0.0, 1.0])
    rng = np.random.default_rng(5)
    truth = np.array([1000.0, -500.0, 200.0, 0.3, 0.1, -0.2])
    p0 = np.diag([4.0] * 3 + [1e-2] * 3 + [4.0])
    x0 = np.append(truth[:6] + rng.normal(0, [2, 2, 2, 0.1, 0.1, 0.1]), 0.0)
    ukf = SquareRootUKF(x0, p0, opts, pole, lambda dt_s: (1.0, np.zeros((1, 1))))
    r = sigma_z**2 * np.eye(3)
    for k in range(60):
        truth = np.concatenate([truth[:3] + dt * truth[3:], truth[3:]])
        d = np.array([np.cos(0.1 * k), np.sin(0.1 * k), 0.5])
        ukf.predict(dt)
        z = truth[:3] + 1.5 * d + rng.normal(0, sigma_z, 3)
        nu, pyy, _, _ = ukf.innovation(z, r, d[:, None])
        _, nis = ukf.update(z, r, bias_jacobian_km=d[:, None])
        # the NIS from one triangular solve is nu^T Pyy^-1 nu (rel 1e-8: the two differ by rounding only)
        assert nis == pytest.approx(float(nu @ np.linalg.solve(pyy, nu)), rel=1e-8)
    sig = np.sqrt(np.diag(ukf.P))
    assert abs(ukf.x[6] - 1.5) < 3 * sig[6] and sig[6] < 0.2
    assert np.all(np.abs(ukf.x[:3] - truth[:3]) < 3 * sig[:3])


def test_cnn_prediction_without_a_positive_radius_is_no_measurement():
    """The regressor may answer a radius <= 0 on a poor frame: that is an outage, not a crash; a good answer goes
    through the pixel-line relation with the predicted sigmas."""
    from marsopnav.nav.cnn import cnn_measurements

    class Answers:
        def predict(self, images):
            return {
                "center_x_px": np.array([255.5, 250.0]),
                "center_y_px": np.array([255.5, 260.0]),
                "radius_px": np.array([-0.2, 150.0]),
                "sigma_center_x_px": np.array([1.0, 1.0]),
                "sigma_center_y_px": np.array([1.0, 1.0]),
                "sigma_radius_px": np.array([1.0, 2.0]),
            }

    bad, good = cnn_measurements(Answers(), [np.zeros((512, 512), np.uint8)] * 2, CAMERA)
    assert bad is None
    assert np.allclose(position_to_circle(good.r_cam_km, CAMERA), [250.0, 260.0, 150.0])


def test_trajectory_datasets_are_sequences_and_need_a_truth_velocity(tmp_path):
    """A [job.trajectory] dataset has no images_per_episode (its episodes are the file's rows): nav-eval takes it,
    and refuses in one line an episode without truth velocity, from which the filter would start."""
    from marsopnav.api import render_job
    from marsopnav.datasets.trajectory import write_trajectory
    from marsopnav.nav.api import nav_eval
    from marsopnav.nav.sequences import SequenceError, check_sequences
    from marsopnav.scenes.frames import dcm_look_at, quaternion_from_dcm
    from marsopnav.scenes.orbits import OrbitalElements, propagate_kepler

    t = np.arange(3) * 60.0
    r, v = propagate_kepler(OrbitalElements(18000.0, 0.6, 10.0, 25.0, 190.0, 80.0), t)
    q = np.array([quaternion_from_dcm(dcm_look_at(ri, np.zeros(3), [0.0, 0.0, 1.0])) for ri in r])
    write_trajectory(tmp_path / "t.csv", {"time_s": t, "position_km": r, "q_cn": q})  # no velocity
    job = {
        "job": {"trajectory": {"file": "t.csv"}, "shard_size": 3},
        "camera": {"resolution_px": [32, 32]},
        "render": {"spp": 1},
        "sensor": {"mode": "none"},
    }
    render_job(job, out=tmp_path / "seq", workers=1, base_dir=tmp_path)  # t.csv resolves against base_dir
    assert check_sequences(tmp_path / "seq")["trajectory"] is not None
    with pytest.raises(SequenceError, match="no truth velocity: give velocity_km_per_s"):
        nav_eval(tmp_path / "seq", tmp_path / "report", method="hough")


def test_error_model_fit_recovers_a_gauss_markov_bias_white_noise_and_the_phase_scale():
    """Synthetic CAD-circle errors with known parts: a Gauss-Markov bias (tau 20 min, sigma 1 / 0.5 / 0.7) plus
    white noise (0.7 / 0.55 / 0.45), all scaled by g(alpha) = 1 + alpha / 90 with alpha drifting along each
    episode, 20 episodes of 300 images a minute apart. The fit must find tau within a factor 1.5, g's ratio
    between 150 and 30 deg within 20 % (it is 2: a 15-deg bin holds ~400 frames but only ~10-20 correlation times,
    so each bin's RMS errs by ~10 %), and each component's slow share (Gauss-Markov plus constant) of the variance
    within 0.12 (the sampling error of a variance from ~300 correlation times is ~8 %)."""
    from scipy.stats import chi2

    from marsopnav.nav.errormodel import fit_error_model

    rng = np.random.default_rng(11)
    tau_s, dt = 1200.0, 60.0
    sb, sw = np.array([1.0, 0.5, 0.7]), np.array([0.7, 0.55, 0.45])
    phi = np.exp(-dt / tau_s)
    errors, episodes, phases = [], [], []
    for ep in range(20):
        b = rng.normal(0, sb)
        start = rng.uniform(0, 120)
        for k in range(300):
            alpha = start + 60.0 * k / 300
            errors.append((1 + alpha / 90) * (b + rng.normal(0, sw)))
            episodes.append(ep)
            phases.append(alpha)
            b = phi * b + rng.normal(0, sb * np.sqrt(1 - phi**2))
    args = ("synthetic", np.array(errors), np.array(episodes), dt, np.array(phases))
    model = fit_error_model(*args, max_lag=60, confidence=None)
    assert tau_s / 1.5 < model.tau_s < tau_s * 1.5
    ratio = model.phase_scale(150.0) / model.phase_scale(30.0)
    assert np.allclose(ratio, 2.0, rtol=0.2)
    slow = np.diag(model.bias_cov) + np.diag(model.constant_cov)  # the fit may split a slow bias into both
    assert np.allclose(slow / (slow + np.diag(model.white_cov)), sb**2 / (sb**2 + sw**2), atol=0.12)
    # By default the slow parts are taken at their 95 % upper bound from 20 arcs: 20 / chi2.ppf(0.05, 20) = 1.84.
    bounded = fit_error_model(*args, max_lag=60)
    factor = 20 / chi2.ppf(0.05, 20)
    assert np.allclose(bounded.bias_cov, factor * model.bias_cov) and bounded.tau_s == model.tau_s
    assert np.allclose(bounded.constant_cov, factor * model.constant_cov)
    assert np.allclose(bounded.white_cov, model.white_cov)


def test_basilisk_measurement_factor_enters_l_transpose_l():
    """relativeODuKF copies the lower Cholesky factor L of R into the rows it QR-factors, so its innovation
    covariance holds L^T L (UKFOptions.basilisk_measurement_factor): with a non-diagonal R the two filters' Pyy
    differ by exactly L^T L - L L^T."""
    pole = np.array([0.0, 0.0, 1.0])
    x0, p0 = np.array([8000.0, 1000.0, -500.0, 0.1, 1.5, 0.2]), np.diag([4.0] * 3 + [1e-2] * 3)
    a = np.array([[3.0, 0.0, 0.0], [2.0, 1.0, 0.0], [-1.0, 0.5, 0.2]])
    r = a @ a.T
    base = SquareRootUKF(x0, p0, UKFOptions(), pole).innovation(x0[:3], r)[1]
    quirk = SquareRootUKF(x0, p0, UKFOptions(basilisk_measurement_factor=True), pole).innovation(x0[:3], r)[1]
    low = np.linalg.cholesky(r)
    assert np.allclose(quirk - base, low.T @ low - r, atol=1e-9)


def test_whiteness_and_one_sided_nees_fractions():
    """The whiteness test's autocorrelation is about 0 on white noise (4 sigma of its sampling error 1 / sqrt(N)
    allowed) and recovers an AR(1) coefficient of 0.8 within 0.05 (its sampling error at N = 4,000 is ~0.01); NaN
    rows (no measurement) are skipped. chi-square(6) draws fall below and above the 95 % interval 2.5 % of the time
    each (0.8 % allowed: four binomial sigmas at 6,000 draws)."""
    from marsopnav.nav.consistency import fractions_outside, innovation_autocorrelation

    rng = np.random.default_rng(3)
    white = rng.normal(size=(2, 2000, 3))
    white[0, ::7] = np.nan
    assert np.all(np.abs(innovation_autocorrelation(white, 1)) < 4 / np.sqrt(2000))
    ar = np.zeros((1, 4000, 3))
    for k in range(1, 4000):
        ar[0, k] = 0.8 * ar[0, k - 1] + rng.normal(size=3)
    assert np.allclose(innovation_autocorrelation(ar, 1), 0.8, atol=0.05)
    below, above = fractions_outside(rng.chisquare(6, size=(3, 2000)), 6)
    assert abs(below - 0.025) < 0.008 and abs(above - 0.025) < 0.008


def test_whiteness_uses_the_used_measurements_of_one_episode_only():
    """The whiteness statistic is computed on the innovations the filter used, pairs within one episode: an AR(1)
    sequence (coefficient 0.5, 600 steps: sampling error ~0.04) with one gated outlier of whitened value 30 gives
    ~0.5 when the outlier is marked rejected, but ~0.2 if it were counted (its 900 swamps the sum of squares,
    ~800); episodes of two identical innovations give exactly 1 at lag 1 once cross-episode pairs are masked
    (about 0.5 if they were paired)."""
    from types import SimpleNamespace

    from marsopnav.nav.consistency import innovation_autocorrelation
    from marsopnav.nav.evaluate import FilterResult, innovation_whiteness

    rng = np.random.default_rng(5)
    n = 600
    ar = np.zeros((1, n, 3))
    for k in range(1, n):
        ar[0, k] = 0.5 * ar[0, k - 1] + rng.normal(size=3)
    ar[0, 300] = 30.0
    status = np.full((1, n), "used", dtype=object)
    nan = np.full((1, n), np.nan)
    frames = [SimpleNamespace(episode=0) for _ in range(n)]

    def result(st):
        return FilterResult("x", nan, nan, nan, nan, nan, st, 0, 0, ar)

    counted = np.array(innovation_whiteness(result(status), frames)["lag_1"])
    status[0, 300] = "rejected"
    used_only = np.array(innovation_whiteness(result(status), frames)["lag_1"])
    assert np.all(counted < 0.3)
    assert np.allclose(used_only, 0.5, atol=0.12)

    pairs = np.repeat(rng.normal(size=(1, 300, 3)), 2, axis=1)
    episodes = np.repeat(np.arange(300), 2)
    assert np.allclose(innovation_autocorrelation(pairs, 1, episodes), 1.0)
    assert np.all(np.abs(innovation_autocorrelation(pairs, 1) - 0.5) < 0.15)
    assert np.all(np.isnan(innovation_autocorrelation(pairs, 1, np.arange(600))))


def test_error_model_removes_a_systematic_error_of_phase_and_radius():
    """Synthetic normalized errors = a known smooth function of the phase and the CAD radius (along-Sun +0.8 p,
    radius -0.5 ln(rho / 100)) + a Gauss-Markov bias + white noise, 24 arcs of 150 images: the systematic part is
    recovered within 0.1 at an interior point, the slow variance left is the Gauss-Markov one within 35 % (its sampling
    error and the leave-one-arc-out correction's own error) while the fit without it takes the arcs' phase and
    range drift for 50 % or more of slow random error, and a model without
    one has mean_error 0."""
    from marsopnav.nav.errormodel import fit_error_model

    rng = np.random.default_rng(5)
    dt, tau = 60.0, 1800.0
    phi = np.exp(-dt / tau)
    errors, episodes, phases, radii = [], [], [], []
    for ep in range(24):
        b = rng.normal(0, 0.3, 3)
        p0, r0 = rng.uniform(10, 120), rng.uniform(50, 200)
        for k in range(150):
            p, r = p0 + 40 * k / 150, r0 * (1 + 0.6 * k / 150)
            mu = np.array([0.8 * p / 180, 0.0, -0.5 * np.log(r / 100)])
            errors.append(mu + b + rng.normal(0, 0.3, 3))
            b = phi * b + rng.normal(0, 0.3 * np.sqrt(1 - phi**2), 3)
            episodes.append(ep)
            phases.append(p)
            radii.append(r)
    args = ("synthetic", np.array(errors), np.array(episodes), dt, np.array(phases))
    with_mean = fit_error_model(*args, confidence=None, radius_px=np.array(radii))
    without = fit_error_model(*args, confidence=None)
    # The phase scale g is ~1 here (a constant RMS up to the systematic part); compare in g's units.
    g = with_mean.phase_scale(60.0)
    assert np.allclose(with_mean.mean_error(60.0, 150.0) * g, [0.8 * 60 / 180, 0.0, -0.5 * np.log(1.5)], atol=0.1)
    slow = lambda m: np.trace(m.bias_cov + m.constant_cov)  # noqa: E731
    true_slow = np.sum(0.3**2 / g**2)  # the Gauss-Markov variance in g's units
    assert abs(slow(with_mean) / true_slow - 1) < 0.35 and slow(without) > 1.5 * true_slow
    assert np.all(without.mean_error(60.0, 150.0) == 0.0)


def test_error_model_geometry_scales_follow_a_slow_error_that_grows_with_the_disk():
    """Synthetic errors whose slow part (a constant per arc) scales as rho / 100 px while the white part does not,
    24 arcs of 150 images over 60-250 px whose phase drifts either way: the within-arc quasi-Poisson fit gives the
    slow variance's slope 2 in ln(rho) within 0.3 and under 1 in p = phase / 180 deg (a 40-deg drift then changes
    it by less than 25 %), the white variance's none in either; a model
    fitted without the geometry scales has ones."""
    from marsopnav.nav.errormodel import fit_error_model, fit_log_variance, scale_features, slow_and_white_samples

    rng = np.random.default_rng(7)
    errors, episodes, phases, radii = [], [], [], []
    for ep in range(24):
        b = rng.normal(0, 0.5, 3)
        p0, r0, drift = rng.uniform(40, 140), rng.uniform(60, 150), rng.uniform(-40, 40)
        for k in range(150):
            p, r = p0 + drift * k / 150, r0 * (1 + 0.7 * k / 150)
            errors.append(b * r / 100 + rng.normal(0, 0.3, 3))
            episodes.append(ep)
            phases.append(p)
            radii.append(r)
    errors, episodes = np.array(errors), np.array(episodes)
    feats = scale_features(np.array(phases), np.array(radii))
    slow, white = slow_and_white_samples(errors, episodes)
    slow_coef, white_coef = fit_log_variance(slow, feats, episodes), fit_log_variance(white, feats)
    assert np.all(np.abs(slow_coef[2] - 2.0) < 0.3) and np.all(np.abs(slow_coef[1]) < 1.0), slow_coef
    assert np.all(np.abs(white_coef[1:]) < 0.3), white_coef
    args = ("synthetic", errors, episodes, 60.0, np.array(phases))
    plain = fit_error_model(*args, confidence=None, radius_px=np.array(radii))
    assert all(np.all(s == 1.0) for s in plain.geometry_scales(70.0, 200.0))
    with_scales = fit_error_model(*args, confidence=None, radius_px=np.array(radii), geometry=True)
    assert with_scales.geometry_scales(70.0, 200.0)[0][2] > with_scales.geometry_scales(70.0, 80.0)[0][2]
    slow_only = fit_error_model(*args, confidence=None, radius_px=np.array(radii), geometry="slow")
    h, v = slow_only.geometry_scales(70.0, 200.0)
    assert np.allclose(h, with_scales.geometry_scales(70.0, 200.0)[0]) and np.all(v == 1.0)
    with pytest.raises(NavOptionsError, match="geometry"):
        fit_error_model(*args, radius_px=np.array(radii), geometry="both")


def test_single_blas_thread_sets_one_thread_and_restores_the_pool():
    """nav.threads.single_blas_thread: one thread inside, the previous counts after (skipped where no OpenBLAS
    entry point is found, another BLAS)."""
    from marsopnav.nav.threads import _cached_pools, blas_thread_counts, single_blas_thread

    original = blas_thread_counts()
    if not original:
        pytest.skip("no OpenBLAS entry point found in this process")
    for _, put in _cached_pools():
        put(2)  # two threads before, so that "one inside, restored after" is not the default state on one core
    try:
        before = blas_thread_counts()
        assert before == [2] * len(original)
        with single_blas_thread():
            assert blas_thread_counts() == [1] * len(before)
        assert blas_thread_counts() == before
    finally:
        for (_, put), n in zip(_cached_pools(), original):
            put(n)


def test_calibration_tracks_measure_with_one_blas_thread(monkeypatch):
    """nav.evaluate.calibration_tracks runs the limb's calibration and the measurements with one BLAS thread, as
    evaluate() does (review-b finding 3; the pools set to 2 first so that 1 is not the default state)."""
    from marsopnav.nav import evaluate as ev
    from marsopnav.nav.threads import _cached_pools, blas_thread_counts

    original = blas_thread_counts()
    if not original:
        pytest.skip("no OpenBLAS entry point found in this process")
    seen = {}

    def fake_limb(frames, options):
        seen["limb"] = blas_thread_counts()
        return {"offset_px": 0.1, "correlation_px": 2.0}

    def fake_measure_all(frames, methods, options, predictor=None, progress=None):
        seen["measure"] = blas_thread_counts()
        return {}

    monkeypatch.setattr(ev, "calibrate_limb", fake_limb)
    monkeypatch.setattr(ev, "measure_all", fake_measure_all)
    for _, put in _cached_pools():
        put(2)
    try:
        ev.calibration_tracks([], ["limb"], ev.EvalOptions())
        assert seen == {"limb": [1] * len(original), "measure": [1] * len(original)}
        assert blas_thread_counts() == [2] * len(original)
    finally:
        for (_, put), n in zip(_cached_pools(), original):
            put(n)


def _bench_module(name):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_calibration_cache_is_refused_when_stale_unreadable_or_incomplete(tmp_path, capsys):
    """bench/common.load_calibration_cache: the pickle shared by bench/nav.py and bench/nav_calibration_cv.py is
    read only when its calibration sets (manifest sha256, frame count), measurement options and CNN model file
    are the current ones and it holds every method; otherwise exit 2 naming the file and what differs."""
    import json
    import pickle
    from dataclasses import replace

    from marsopnav.nav.evaluate import EvalOptions

    common = _bench_module("common")
    dirs = []
    for name in ("calib-a", "calib-b"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "manifest.json").write_text(json.dumps({"complete": True, "n_samples": 4}))
        dirs.append(tmp_path / name)
    model = tmp_path / "model.onnx"
    model.write_bytes(b"model one")
    options = EvalOptions()
    methods = ["limb", "cnn"]
    fp = common.calibration_fingerprint(dirs, methods, options, model)
    cache = tmp_path / "cv.pkl"
    good = {
        "frames": [],
        "fingerprint": fp,
        "limb": {},
        "limb_options": options.limb,
        "tracks": {m: 0 for m in methods},
    }
    cache.write_bytes(pickle.dumps(good))
    assert common.load_calibration_cache(cache, fp, methods)["tracks"] == good["tracks"]

    def refused(fingerprint, wanted=methods) -> str:
        with pytest.raises(SystemExit) as exc:
            common.load_calibration_cache(cache, fingerprint, wanted)
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert str(cache) in err and "remove it to remeasure" in err
        return err

    (dirs[1] / "manifest.json").write_text(json.dumps({"complete": True, "n_samples": 5}))  # re-rendered, same name
    assert "datasets" in refused(common.calibration_fingerprint(dirs, methods, options, model))
    other_limb = replace(options, limb=replace(options.limb, edge_offset_px=options.limb.edge_offset_px + 0.5))
    assert "options" in refused(
        common.calibration_fingerprint(dirs, methods, other_limb, model) | {"datasets": fp["datasets"]}
    )
    model.write_bytes(b"model two")
    assert "cnn" in refused(
        common.calibration_fingerprint(dirs, methods, options, model) | {"datasets": fp["datasets"]}
    )
    assert "no cached measurements for hough" in refused(fp, ["limb", "hough"])
    cache.write_bytes(pickle.dumps({k: v for k, v in good.items() if k != "fingerprint"}))  # a pre-fingerprint pickle
    assert "fingerprint" in refused(fp)
    cache.write_bytes(b"\x80\x05not a pickle")
    assert "not a readable calibration pickle" in refused(fp)


def test_calibration_cv_refuses_geometry_without_the_systematic_part(monkeypatch, capsys):
    """bench/nav_calibration_cv.py --no-systematic --geometry on: exit 2 with a message, not fit_error_model's
    traceback (the geometry scales need the radii, passed only with the systematic part)."""
    cv = _bench_module("nav_calibration_cv")
    monkeypatch.setattr("sys.argv", ["nav_calibration_cv.py", "--no-systematic", "--geometry", "on"])
    with pytest.raises(SystemExit) as exc:
        cv.main()
    assert exc.value.code == 2
    assert "--no-systematic" in capsys.readouterr().err
