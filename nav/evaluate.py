"""Navigation evaluation on factory sequences: every method's measurements, the filter over each episode, the
paper's error metrics, consistency and fault counts.

Methods: ``hough`` (OpenCV Hough circles, Basilisk's flight settings), ``hough-paper`` (the same circles through
the paper's filter, below), ``hough-tuned`` (:mod:`marsopnav.nav.hough`'s tuned set), ``limb``
(:mod:`marsopnav.nav.limb`) and ``cnn`` (:mod:`marsopnav.nav.cnn`); ``all`` runs every one that can run (``cnn``
only with a model). Each image is measured once per method (Mars' centre in frame C with its covariance and CAD
circle); each run then converts it to frame N with that run's star-tracker attitude and filters the episode.

Run 0 starts from the paper's Table 4 error (r [10, 10, -10] km, v [0.1, -0.01, 0.01] km/s) with the attitude
recorded in the shards; runs 1.. draw the initial error from ``P0 = diag(10^2 km^2, 0.1^2 km^2/s^2)`` and the
star-tracker error afresh (components of the error MRP normal with sigma ``star_tracker_sigma / 4``, as the
factory draws it).

Our filter (every method but ``hough-paper``): two-body + J2, ``P0`` as drawn, and, for a method with an
:class:`marsopnav.nav.errormodel.ErrorModel` in ``EvalOptions.error_models`` (calibrated by :func:`calibrate` on
sequences of other orbits), six bias states of its CAD circle (a random constant and a Gauss-Markov bias, three
components each in the Sun-aligned basis) with the measurement covariance of the model's white part, its known
systematic part subtracted; a method without a model is filtered with its
own covariance as white noise. NEES is computed on the six
orbit states. Fault detection: a chi-square gate on each measurement's NIS (``gate_probability``, 3 degrees of
freedom) and, with several methods, a cross-check: a measurement farther than the gate (in the summed covariance)
from every other method's measurement of the same image, while those agree with each other, is rejected. After
``reacquire_after`` rejections in a row, the next measurement is taken unconditionally so that a filter that has
drifted can recover (counted as ``reacquisitions``).

The paper's filter (``hough-paper``, Basilisk's ``relativeODuKF`` as the paper ran it, :data:`PAPER_UKF`): the
measurement covariance of ``pixelLineConverter`` (:func:`marsopnav.nav.measurement.basilisk_pixel_line_covariance`)
from ``houghCircles``' vote-scaled uncertainty (:func:`marsopnav.nav.hough.hough_votes`), no attitude term;
noiseSF 5 (Table 4); two-body gravity in one RK4 step per image; Basilisk's discrete process noise (its OpNav
scenario's ``qNoise``: 1e-3 km, 1e-4 km/s per time update), added twice per image as ``Update_relODuKF`` does when
the image's time is the call's (a time update to the image, the measurement update, a zero-length time update);
Basilisk's initial covariance (``covarInit``: 1 km^2, 0.02 km^2/s^2); ``R`` entered as Basilisk's measurement
update does (``UKFOptions.basilisk_measurement_factor``); no gate, no cross-check.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.stats import chi2

from marsopnav.scenes.dynamics import mars_pole_inertial
from marsopnav.scenes.ephemeris import parse_utc
from marsopnav.scenes.frames import dcm_from_mrp

from .consistency import (
    fraction_inside,
    fraction_inside_run_averaged,
    fractions_outside,
    innovation_autocorrelation,
    normalized_error_squared,
    percent_error,
    rms,
)
from .errormodel import GEOMETRY_METHODS, ErrorModel, fit_error_model, phase_angle_deg, sun_basis
from .hough import HOUGH_SETS, HoughOptions, NavOptionsError, hough_circle, hough_votes
from .limb import LimbFailure, LimbOptions, limb_measurement, limb_offsets_px, lit_limb_points
from .measurement import (
    Measurement,
    basilisk_pixel_line_covariance,
    circle_to_position,
    circle_to_position_jacobian,
    to_inertial,
)
from .sequences import check_episode_start, median_cadence_s
from .threads import single_blas_thread
from .ukf import SquareRootUKF, UKFOptions

METHODS = ("hough", "hough-paper", "hough-tuned", "limb", "cnn")
TABLE4_R_ERROR_KM = np.array([10.0, 10.0, -10.0])
TABLE4_V_ERROR_KM_PER_S = np.array([0.1, -0.01, 0.01])
P0_SIGMA_R_KM, P0_SIGMA_V_KM_PER_S = 10.0, 0.1
#: Basilisk's relativeODuKF as the paper configured it (module docstring).
PAPER_UKF = UKFOptions(
    noise_sf=5.0,
    j2=0.0,
    max_step_s=float("inf"),
    discrete_process_noise=(1e-3, 1e-4),
    basilisk_measurement_factor=True,
)
PAPER_P0 = np.diag([1.0] * 3 + [0.02] * 3)
#: houghCircles' noiseSF and voteThresh in the paper's flight software (BSK_OpNavFsw.py SetImageProcessing).
PAPER_HOUGH_NOISE_SF, PAPER_HOUGH_VOTE_THRESH = 1.0, 25


def parse_methods(text: str, cnn_available: bool) -> list[str]:
    """``hough``, ``hough-paper``, ``hough-tuned``, ``limb``, ``cnn``, comma-separated, or ``all``."""
    if text == "all":
        return [m for m in METHODS if m != "cnn" or cnn_available]
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in METHODS]
    if bad or not names:
        raise NavOptionsError(
            f"--method {text!r}: unknown method {', '.join(bad) or '(none)'}; expected {', '.join(METHODS)} or all"
        )
    return names


@dataclass(frozen=True)
class EvalOptions:
    """One options object per component, composed: Hough sets, limb, filter, fault detection, runs."""

    runs: int = 1
    seed: int = 0
    star_tracker_sigma_deg: float = 1.0 / 3600.0
    gate_probability: float = 0.9999
    reacquire_after: int = 5
    hough: HoughOptions = HOUGH_SETS["basilisk"]
    hough_tuned: HoughOptions = HOUGH_SETS["tuned"]
    limb: LimbOptions = LimbOptions()
    ukf: UKFOptions = UKFOptions()
    error_models: dict = field(default_factory=dict)

    def check(self) -> EvalOptions:
        if self.runs < 1:
            raise NavOptionsError(f"--runs {self.runs}: at least one run")
        if not 0 < self.gate_probability < 1:
            raise NavOptionsError(f"gate_probability = {self.gate_probability} must lie in (0, 1)")
        if self.star_tracker_sigma_deg < 0:
            raise NavOptionsError("star_tracker_sigma_deg must be >= 0")
        return self


def _sun_in_image(frame) -> np.ndarray:
    s = frame.dcm_cn_estimated @ frame.sun_direction_inertial
    return s[:2]


def measure(method: str, frame, options: EvalOptions) -> Measurement | None:
    """One method's measurement of one frame (None: nothing found). ``cnn`` is batched: see :func:`measure_cnn`."""
    if method in ("hough", "hough-paper", "hough-tuned"):
        opts = options.hough_tuned if method == "hough-tuned" else options.hough
        circle = hough_circle(frame.image, opts, _sun_in_image(frame))
        if circle is None:
            return None
        r_cam, cov = circle_to_position(circle, opts.sigma_px**2 * np.eye(3), frame.camera)
        if method == "hough-paper":
            votes = hough_votes(frame.image, circle, opts)
            variance = PAPER_HOUGH_NOISE_SF * votes / PAPER_HOUGH_VOTE_THRESH
            cov = basilisk_pixel_line_covariance(circle, variance, frame.camera)
            return Measurement(method, r_cam, cov, circle, {"votes": votes, "circle_variance_px2": variance})
        return Measurement(method, r_cam, cov, circle)
    if method == "limb":
        try:
            return limb_measurement(
                frame.image,
                frame.camera,
                frame.dcm_cn_estimated,
                frame.dcm_bn,
                frame.sun_direction_inertial,
                options.limb,
            )
        except LimbFailure:
            return None
    raise NavOptionsError(f"unknown method {method!r}")


def calibrate_limb(frames: list, options: LimbOptions = LimbOptions()) -> dict:
    """The limb detector's edge offset and covariance scale, on frames of known truth (rendered apart from the
    evaluated sequence: another orbit, the same camera and sensor).

    ``offset_px`` (positive outwards): the median over all lit-limb points of the signed distance to the true limb
    (:func:`marsopnav.nav.limb.limb_offsets_px`; points farther than 3 px, terminator or hot pixels, left out).
    ``correlation_px``: the options' value times the single-frame NEES scale of the offset-corrected fixes,
    ``median(NEES) / median(chi2(3))`` (robust: a frame at the edge of an eclipse can err by 100 px), so that the
    analytic covariance matches the scatter (edge errors share albedo features along several pixels of the limb,
    more than the smoothing alone makes them share). Also ``frames``, ``points``, ``nees_median`` and the offsets'
    10th/90th percentiles.
    """
    offsets = []
    good = [f for f in frames if f.valid]
    for f in good:
        pts = lit_limb_points(
            f.image, f.camera, f.dcm_cn_estimated @ f.sun_direction_inertial, replace(options, edge_offset_px=0.0)
        )
        if len(pts):
            off = limb_offsets_px(pts, f.camera, -f.dcm_cn_true @ f.r_true_km, f.dcm_bn @ f.dcm_cn_true.T)
            offsets.append(off[np.abs(off) < 3.0])
    allv = np.concatenate(offsets) if offsets else np.zeros(0)
    if not allv.size:
        raise NavOptionsError("limb calibration: no frame of the calibration set gave lit-limb points")
    corrected = replace(options, edge_offset_px=float(np.median(allv)))
    nees = []
    for f in good:
        try:
            m = limb_measurement(f.image, f.camera, f.dcm_cn_estimated, f.dcm_bn, f.sun_direction_inertial, corrected)
        except LimbFailure:
            continue
        e = m.r_cam_km + f.dcm_cn_true @ f.r_true_km
        nees.append(float(normalized_error_squared(e, m.cov_cam_km2)))
    scale = float(np.median(nees) / chi2.median(3)) if nees else 1.0
    return {
        "offset_px": corrected.edge_offset_px,
        "correlation_px": options.correlation_px * max(scale, 1.0),
        "nees_median": float(np.median(nees)) if nees else float("nan"),
        "frames": len(good),
        "points": int(allv.size),
        "p10_px": float(np.percentile(allv, 10)),
        "p90_px": float(np.percentile(allv, 90)),
    }


@dataclass
class MethodTrack:
    """What one method gave along the dataset: per frame a measurement (or None) and the time it took."""

    method: str
    measurements: list = field(default_factory=list)
    seconds: list = field(default_factory=list)


def measure_all(
    frames: list, methods: list[str], options: EvalOptions, cnn_predictor=None, progress=None
) -> dict[str, MethodTrack]:
    """Measure every frame with every method, timing each method side by side on the same frame."""
    from .cnn import cnn_measurements

    tracks = {m: MethodTrack(m) for m in methods}
    for frame in frames:
        for m in methods:
            t0 = time.perf_counter()
            if m == "cnn":
                meas = cnn_measurements(cnn_predictor, [frame.image], frame.camera)[0]
            else:
                meas = measure(m, frame, options)
            tracks[m].seconds.append(time.perf_counter() - t0)
            tracks[m].measurements.append(meas)
        if progress is not None:
            progress()
    return tracks


def _agree(a: Measurement, b: Measurement, gate: float) -> bool:
    d = a.r_cam_km - b.r_cam_km
    return bool(normalized_error_squared(d, a.cov_cam_km2 + b.cov_cam_km2) <= gate)


def _cross_check(tracks: dict[str, MethodTrack], frames: list, gate: float) -> dict[str, np.ndarray]:
    """Per method, frames whose measurement disagrees with all others while the others agree (frame C)."""
    flags = {m: np.zeros(len(frames), bool) for m in tracks}
    names = [m for m in tracks if m != "hough-paper"]  # the same circle as hough's: no independent vote
    if len(names) < 3:
        return flags
    for i in range(len(frames)):
        meas = {m: tracks[m].measurements[i] for m in names if tracks[m].measurements[i] is not None}
        if len(meas) < 3:
            continue

        ok = {(a, b): _agree(meas[a], meas[b], gate) for a in meas for b in meas if a != b}
        for m in meas:
            others = [o for o in meas if o != m]
            if not any(ok[m, o] for o in others) and all(ok[a, b] for a in others for b in others if a < b):
                flags[m][i] = True
    return flags


@dataclass
class FilterResult:
    """Arrays ``(runs, frames, ...)`` of one method's filter runs; ``status`` is ``used``/``rejected``/``none``;
    ``nis`` and ``innovation`` (whitened, ``Syy^-1 nu``, ``(runs, frames, 3)``) for every measurement offered to
    the filter, used or rejected (by the gate or the cross-check), NaN where the image gave none."""

    method: str
    r_est_km: np.ndarray
    v_est_km_per_s: np.ndarray
    cov: np.ndarray
    nees: np.ndarray
    nis: np.ndarray
    status: np.ndarray
    reacquisitions: int
    fallbacks: int
    innovation: np.ndarray | None = None


def _attitude_for_run(frame, run: int, rng: np.random.Generator, sigma_deg: float) -> np.ndarray:
    if run == 0:
        return frame.dcm_cn_estimated
    delta = rng.normal(0.0, np.radians(sigma_deg) / 4.0, 3)
    return dcm_from_mrp(delta) @ frame.dcm_cn_true


def circle_frame(meas: Measurement, frame, dcm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The measurement's circle in the error model's units (:mod:`marsopnav.nav.errormodel`): the Jacobian of
    ``r_C`` on the Sun-aligned circle ``(along, across, radius)`` (km per px, ``(3, 3)``) and ``L``, the lower
    Cholesky factor of the method's own circle covariance in that basis (px): an error ``e`` px is ``L e~``."""
    _, _, jac = circle_to_position_jacobian(meas.circle_px, np.eye(3), frame.camera)
    jac_sun = jac @ sun_basis(dcm @ frame.sun_direction_inertial).T
    inv = np.linalg.inv(jac_sun)
    own = inv @ meas.cov_cam_km2 @ inv.T
    return jac_sun, np.linalg.cholesky(0.5 * (own + own.T))


def _measurement_in_n(
    meas: Measurement, frame, dcm: np.ndarray, sigma_att: float, model: ErrorModel | None, paper: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Position in frame N, its white covariance (attitude knowledge included, except in the paper's filter) and
    the Jacobian ``D`` on the normalized circle-bias states (km, frame N; None without a model)."""
    if model is None:
        z, r_cov = to_inertial(meas.r_cam_km, meas.cov_cam_km2, dcm, 0.0 if paper else sigma_att)
        return z, r_cov, None
    jac_sun, chol = circle_frame(meas, frame, dcm)
    phase = phase_angle_deg(meas.r_cam_km, dcm @ frame.sun_direction_inertial)
    d_cam = jac_sun @ chol * model.phase_scale(phase)
    h, v = model.geometry_scales(phase, meas.circle_px[2])
    # In the model's normalised units the white part is V Sigma_w V (Sigma_w = I for white = "own"; V = diag(v),
    # the geometry scale, ones without), so in km it carries the phase scale like the bias states: D V Sigma_w V D^T
    # (nav/errormodel.py, z = r + D L G (mu + H (c + b) + V w)).
    d_white = d_cam * v
    white = d_white @ model.white_cov @ d_white.T
    # The systematic part mu is known: the position of the circle c - L G mu (first order in the Jacobian).
    r_cam = meas.r_cam_km - d_cam @ model.mean_error(phase, meas.circle_px[2])
    z, r_cov = to_inertial(r_cam, white, dcm, sigma_att)
    d_n = -dcm.T @ (d_cam * h)
    return z, r_cov, np.hstack([d_n, d_n])  # the constant and the Gauss-Markov parts add


def run_filter(
    track: MethodTrack,
    frames: list,
    options: EvalOptions,
    rejected_by_cross_check: np.ndarray,
) -> FilterResult:
    """Filter every episode ``options.runs`` times with one method's measurements (module docstring), with one
    BLAS thread (:func:`marsopnav.nav.threads.single_blas_thread`)."""
    with single_blas_thread():
        return _run_filter(track, frames, options, rejected_by_cross_check)


def _run_filter(
    track: MethodTrack,
    frames: list,
    options: EvalOptions,
    rejected_by_cross_check: np.ndarray,
) -> FilterResult:
    runs, n = options.runs, len(frames)
    paper = track.method == "hough-paper"
    ukf_options = PAPER_UKF if paper else options.ukf
    model = None if paper else options.error_models.get(track.method)
    gate = None if paper else float(chi2.ppf(options.gate_probability, 3))
    sigma_att = np.radians(options.star_tracker_sigma_deg)
    r_est = np.full((runs, n, 3), np.nan)
    v_est = np.full((runs, n, 3), np.nan)
    cov = np.full((runs, n, 6, 6), np.nan)
    nees = np.full((runs, n), np.nan)
    nis = np.full((runs, n), np.nan)
    innovation = np.full((runs, n, 3), np.nan)
    status = np.full((runs, n), "none", dtype=object)
    reacq = fallbacks = 0
    episodes: dict[int, list[int]] = {}
    for i, f in enumerate(frames):
        episodes.setdefault(f.episode, []).append(i)
    for idx in episodes.values():
        check_episode_start(frames[idx[0]], len(idx))
    p0 = np.diag([P0_SIGMA_R_KM**2] * 3 + [P0_SIGMA_V_KM_PER_S**2] * 3)
    p_filter = PAPER_P0 if paper else p0
    if model is not None:
        p_filter = np.block([[p_filter, np.zeros((6, 6))], [np.zeros((6, 6)), model.states_cov]])
    for run in range(runs):
        rng = np.random.default_rng(np.random.SeedSequence(options.seed, spawn_key=(run,)))
        for _, idx in sorted(episodes.items()):
            first = frames[idx[0]]
            if run == 0:
                err0 = np.concatenate([TABLE4_R_ERROR_KM, TABLE4_V_ERROR_KM_PER_S])
            else:
                err0 = rng.multivariate_normal(np.zeros(6), p0)
            x0 = np.concatenate([first.r_true_km, first.v_true_km_per_s]) + err0
            if model is not None:
                x0 = np.append(x0, np.zeros(6))
            ukf = SquareRootUKF(
                x0,
                p_filter,
                ukf_options,
                mars_pole_inertial(parse_utc(first.epoch_utc)),
                model.transition if model is not None else None,
            )
            t_prev = first.time_s
            streak = 0
            for i in idx:
                f = frames[i]
                ukf.predict(f.time_s - t_prev)
                t_prev = f.time_s
                meas = track.measurements[i]
                dcm = _attitude_for_run(f, run, rng, options.star_tracker_sigma_deg)
                if meas is not None:
                    z, r_cov, d_n = _measurement_in_n(meas, f, dcm, sigma_att, model, paper)
                    take_all = gate is None or streak >= options.reacquire_after
                    if rejected_by_cross_check[i]:
                        used, value = ukf.update(z, r_cov, bias_jacobian_km=d_n, test_only=True)
                    else:
                        used, value = ukf.update(z, r_cov, gate=None if take_all else gate, bias_jacobian_km=d_n)
                    nis[run, i] = value
                    innovation[run, i] = ukf.last_whitened_innovation
                    if used:
                        reacq += gate is not None and streak >= options.reacquire_after
                        streak = 0
                        status[run, i] = "used"
                        if paper:
                            ukf.predict(0.0)  # relativeODuKF's second, zero-length time update
                    else:
                        streak += not rejected_by_cross_check[i]
                        status[run, i] = "rejected"
                r_est[run, i], v_est[run, i] = ukf.x[:3], ukf.x[3:6]
                cov[run, i] = ukf.P[:6, :6]
                err = ukf.x[:6] - np.concatenate([f.r_true_km, f.v_true_km_per_s])
                nees[run, i] = normalized_error_squared(err, cov[run, i])
            fallbacks += ukf.fallbacks
    return FilterResult(track.method, r_est, v_est, cov, nees, nis, status, int(reacq), int(fallbacks), innovation)


def normalized_circle_errors(track: MethodTrack, frames: list) -> np.ndarray:
    """Per frame a method's CAD-circle error ``(along, across, radius)`` in units of its own covariance
    (``e~ = L^-1 e``, :func:`circle_frame`), NaN where it measured nothing or the frame is not valid; ``(N, 3)``."""
    out = np.full((len(frames), 3), np.nan)
    for i, (m, f) in enumerate(zip(track.measurements, frames)):
        if m is not None and f.valid:
            _, chol = circle_frame(m, f, f.dcm_cn_estimated)
            e = sun_basis(f.dcm_cn_estimated @ f.sun_direction_inertial) @ (m.circle_px - f.circle_true_px)
            out[i] = np.linalg.solve(chol, e)
    return out


def calibration_tracks(frames: list, methods: list[str], options: EvalOptions, cnn_predictor=None) -> dict:
    """The limb detector's edge offset and covariance scale on calibration frames (:func:`calibrate_limb`), then
    every method's measurements of them with that limb (``hough-paper`` left out: the paper's filter has no error
    model). Both run with one BLAS thread, as :func:`evaluate`'s measurements do (:mod:`marsopnav.nav.threads`).
    Returns ``{"limb": ..., "limb_options": LimbOptions, "tracks": {method: MethodTrack}}``."""
    with single_blas_thread():
        limb_cal = calibrate_limb(frames, options.limb)
        limb = replace(options.limb, edge_offset_px=limb_cal["offset_px"], correlation_px=limb_cal["correlation_px"])
        fit_methods = [m for m in methods if m != "hough-paper"]
        tracks = measure_all(frames, fit_methods, replace(options, limb=limb), cnn_predictor)
    return {"limb": limb_cal, "limb_options": limb, "tracks": tracks}


def fit_error_models(
    tracks: dict[str, MethodTrack],
    frames: list,
    max_lag: int = 60,
    fit_on: np.ndarray | None = None,
    systematic: bool = True,
    geometry: bool | str | None = None,
    **fit_options,
) -> dict[str, ErrorModel]:
    """Every method's :class:`marsopnav.nav.errormodel.ErrorModel` from its measurements of calibration frames
    (the white part calibrated from neighbouring frames for every method, the CNN's included: its predicted sigmas
    exceed its frame-to-frame scatter, ``white_sigma`` < 1 in summary.json's calibration); ``systematic``: with the
    systematic part ``mu`` (:mod:`marsopnav.nav.errormodel`); ``geometry``: the geometry scales for every method
    (:func:`marsopnav.nav.errormodel.fit_error_model`'s argument; None: for the methods in
    :data:`marsopnav.nav.errormodel.GEOMETRY_METHODS` only, with the systematic part); ``fit_on`` (``(N,)`` bool):
    only those frames (a cross-validation fold); ``fit_options``: :func:`marsopnav.nav.errormodel.fit_error_model`'s."""
    episodes = np.array([f.episode for f in frames])
    cadence = median_cadence_s(episodes, [f.time_s for f in frames])
    if cadence is None:
        raise NavOptionsError("calibration: the calibration dataset holds no sequences (episodes of one image)")
    keep = np.ones(len(frames), bool) if fit_on is None else np.asarray(fit_on, bool)
    models = {}
    for m, track in tracks.items():
        phase = np.array(
            [
                phase_angle_deg(meas.r_cam_km, f.dcm_cn_estimated @ f.sun_direction_inertial) if meas else np.nan
                for meas, f in zip(track.measurements, frames)
            ]
        )
        models[m] = fit_error_model(
            m,
            np.where(keep[:, None], normalized_circle_errors(track, frames), np.nan),
            episodes,
            cadence,
            np.where(keep, phase, np.nan),
            max_lag,
            radius_px=np.array([meas.circle_px[2] if meas else np.nan for meas in track.measurements])
            if systematic
            else None,
            geometry=(systematic and m in GEOMETRY_METHODS) if geometry is None else geometry,
            **fit_options,
        )
    return models


def calibrate(frames: list, methods: list[str], options: EvalOptions, cnn_predictor=None, max_lag: int = 60) -> dict:
    """Measurement models on calibration sequences (other orbits, same camera and sensor, known truth): the limb
    detector's edge offset and covariance scale, then, with that limb, every method's error model
    (:func:`calibration_tracks`, :func:`fit_error_models`). ``hough-paper`` gets none (the paper's filter).
    ``max_lag`` (images) bounds the Gauss-Markov time constant the fit can find (a longer bound did not help:
    :mod:`marsopnav.nav.errormodel`). Returns ``{"limb": ..., "limb_options": LimbOptions, "models": {method:
    ErrorModel}}``."""
    cal = calibration_tracks(frames, methods, options, cnn_predictor)
    return {
        "limb": cal["limb"],
        "limb_options": cal["limb_options"],
        "models": fit_error_models(cal["tracks"], frames, max_lag),
    }


def cad_errors(track: MethodTrack, frames: list) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: centre error (px, Euclidean) and radius error (px, signed) of the method's CAD circle."""
    centre = np.full(len(frames), np.nan)
    radius = np.full(len(frames), np.nan)
    for i, (m, f) in enumerate(zip(track.measurements, frames)):
        if m is not None and f.valid:
            centre[i] = float(np.hypot(*(m.circle_px[:2] - f.circle_true_px[:2])))
            radius[i] = float(m.circle_px[2] - f.circle_true_px[2])
    return centre, radius


def _p95(v: np.ndarray) -> float:
    v = np.abs(v[np.isfinite(v)])
    return float(np.percentile(v, 95)) if v.size else float("nan")


def innovation_whiteness(result: FilterResult, frames: list, lags: tuple[int, ...] = (1, 10)) -> dict | None:
    """``{"lag_k": [3 components]}``: the autocorrelation of the whitened innovations of the measurements the
    filter *used* (a gated outlier's whitened value, ~30, would dominate the sums and is no sample of the model's
    white part), pairs within one episode only (:func:`marsopnav.nav.consistency.innovation_autocorrelation`)."""
    if result.innovation is None:
        return None
    used = np.where((result.status == "used")[..., None], result.innovation, np.nan)
    episodes = np.array([f.episode for f in frames])
    return {f"lag_{k}": innovation_autocorrelation(used, k, episodes).tolist() for k in lags}


def summarize(track: MethodTrack, result: FilterResult, frames: list, cross_checked: int) -> dict:
    """The report's numbers for one method (module docstring of :mod:`marsopnav.nav.consistency`)."""
    valid = np.array([f.valid for f in frames])
    r_true = np.array([f.r_true_km for f in frames])
    v_true = np.array([f.v_true_km_per_s for f in frames])
    pos_pct = percent_error(result.r_est_km, r_true[None])[:, valid]
    vel_pct = percent_error(result.v_est_km_per_s, v_true[None])[:, valid]
    # NIS over every measurement offered to the filter: one the gate or the cross-check rejected is an innovation
    # the model failed to predict and counts outside; leaving it out would flatter the model.
    nis_used = np.where(result.status == "used", result.nis, np.nan)
    nees_frac, nees_bounds = fraction_inside(result.nees, 6)
    nis_frac, nis_bounds = fraction_inside(result.nis, 3)
    nis_used_frac, _ = fraction_inside(nis_used, 3)
    nees_avg, nees_avg_bounds = fraction_inside_run_averaged(result.nees, 6)
    nis_avg, nis_avg_bounds = fraction_inside_run_averaged(result.nis, 3)
    nees_below, nees_above = fractions_outside(result.nees, 6)
    nis_below, nis_above = fractions_outside(result.nis, 3)
    err_r = result.r_est_km - r_true[None]
    err_v = result.v_est_km_per_s - v_true[None]
    nees_r = normalized_error_squared(err_r, result.cov[..., :3, :3])
    nees_v = normalized_error_squared(err_v, result.cov[..., 3:, 3:])
    whiteness = innovation_whiteness(result, frames)
    centre, radius = cad_errors(track, frames)
    ms = 1e3 * np.asarray(track.seconds)
    return {
        "method": track.method,
        "images": len(frames),
        "valid_images": int(valid.sum()),
        "runs": int(result.r_est_km.shape[0]),
        "cad_center_error_px": {"rmse": rms(centre), "p95": _p95(centre)},
        "cad_radius_error_px": {"rmse": rms(radius), "p95": _p95(radius)},
        "position_rms_percent": rms(pos_pct),
        "velocity_rms_percent": rms(vel_pct),
        "position_rms_percent_run0": rms(pos_pct[0]),
        "velocity_rms_percent_run0": rms(vel_pct[0]),
        "nees_fraction_inside_95": nees_frac,
        "nees_bounds": list(nees_bounds),
        "nees_fraction_below_95": nees_below,
        "nees_fraction_above_95": nees_above,
        "nees_position_fraction_inside_95": fraction_inside(nees_r, 3)[0],
        "nees_velocity_fraction_inside_95": fraction_inside(nees_v, 3)[0],
        "innovation_autocorrelation": whiteness,
        "nis_fraction_inside_95": nis_frac,
        "nis_bounds": list(nis_bounds),
        "nis_fraction_below_95": nis_below,
        "nis_fraction_above_95": nis_above,
        "nis_fraction_inside_95_used_only": nis_used_frac,
        "nees_fraction_inside_95_run_averaged": nees_avg,
        "nees_bounds_run_averaged": list(nees_avg_bounds),
        "nis_fraction_inside_95_run_averaged": nis_avg,
        "nis_bounds_run_averaged": list(nis_avg_bounds),
        "consistency_note": (
            "nees/nis_fraction_inside_95: fraction of (run, step) values inside the single-run chi-square 95 % "
            "interval (NIS over every measurement offered, those rejected by the gate or the cross-check "
            "included; *_used_only: the used ones); nees_fraction_below/above_95: outside it, too conservative / "
            "overconfident; nees_position/velocity: the 3 x 3 blocks against chi-square(3); "
            "innovation_autocorrelation: of the whitened innovations (Syy^-1 nu, per component) of the used "
            "measurements, pairs within one episode, lags 1 and 10 images, about 0 when the measurement errors "
            "the filter treats as white are white; nis_fraction_below/above_95: NIS outside the interval (all "
            "offered measurements): below, the measurement covariance is too large; above, too small; "
            "*_run_averaged: "
            "Bar-Shalom's N-run average test, which assumes independent runs (these runs share the images)"
        ),
        "measurements": {
            "used": int(np.sum(result.status == "used")),
            "rejected": int(np.sum(result.status == "rejected")),
            "none": int(np.sum(result.status == "none")),
            "rejected_by_cross_check": int(cross_checked),
            "no_measurement_images": int(sum(m is None for m in track.measurements)),
        },
        "reacquisitions": result.reacquisitions,
        "sqrt_fallbacks": result.fallbacks,
        "ms_per_image": {
            "mean": float(np.mean(ms)) if ms.size else float("nan"),
            "median": float(np.median(ms)) if ms.size else float("nan"),
        },
    }


def evaluate(frames: list, methods: list[str], options: EvalOptions, cnn_predictor=None, progress=None) -> dict:
    """Measure, cross-check, filter and summarize; returns ``{"tracks", "results", "summary"}`` per method. The
    measurements too run with one BLAS thread (:mod:`marsopnav.nav.threads`: NumPy's linear algebra, e.g. the
    limb's fits); onnxruntime (the CNN, its default intra-op pool) and OpenCV (HoughCircles, cv2's default pool) keep
    their own thread pools, so the cnn and Hough per-image latencies are multi-threaded wall times."""
    options.check()
    with single_blas_thread():
        tracks = measure_all(frames, methods, options, cnn_predictor, progress)
    gate = float(chi2.ppf(options.gate_probability, 3))
    flags = _cross_check(tracks, frames, gate)
    results, summary = {}, {}
    for m in methods:
        results[m] = run_filter(tracks[m], frames, options, flags[m])
        summary[m] = summarize(tracks[m], results[m], frames, int(flags[m].sum()))
    return {"tracks": tracks, "results": results, "summary": summary}
