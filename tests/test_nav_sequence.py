"""Navigation on rendered frames: each method's CAD circle on noise-free images with known truth, the filter's
convergence on a rendered 10-image sequence, the nav-eval command and its errors."""

from __future__ import annotations

import json
from importlib import resources

import numpy as np
import pyarrow.parquet as pq
import pytest
from helpers import setup_from
from typer.testing import CliRunner

from marsopnav.cli import app
from marsopnav.datasets.jobspec import load_job
from marsopnav.datasets.runner import run_job
from marsopnav.nav.cnn import CNNOptions, cnn_measurements, load_cnn, model_available
from marsopnav.nav.evaluate import EvalOptions, evaluate, measure
from marsopnav.nav.limb import limb_measurement
from marsopnav.nav.measurement import CameraModel, to_inertial
from marsopnav.nav.sequences import iter_frames
from marsopnav.nav.ukf import UKFOptions
from marsopnav.scenes.ephemeris import parse_utc
from marsopnav.scenes.orientation import dcm_body_from_inertial

NOISE_FREE = ["sensor.gaussian=0.0", "sensor.hot_dead=0.0", "sensor.blur=0.0", "sensor.cosmic_rays=0.0"]
SEQUENCE = [
    "job.images_per_episode=10",
    "job.cadence_s=600.0",
    "job.shard_size=10",
    "job.row_group_size=10",
    "camera.resolution_px=[256, 256]",
    "render.spp=4",
    "scene.mesh_level=6",
]


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    """The paper's reference orbit, 10 images ten minutes apart (a 90-minute arc that makes the velocity
    observable), 256 px, no sensor (the electron image: noise-free and linear, so the limb needs no edge-offset
    calibration), rendered by the factory with the integrated truth (job.dynamics defaults to full)."""
    root = tmp_path_factory.mktemp("nav")
    text = resources.files("marsopnav.datasets.presets").joinpath("paper-reference.toml").read_text()
    job_file = root / "sequence.toml"
    job_file.write_text(text[: text.index("[sensor]")] + '[sensor]\nmode = "none"\n')
    out = root / "seq"
    spec = load_job(str(job_file), SEQUENCE)
    assert spec.job.resolved_dynamics == "full"
    run_job(spec, out, workers=1, progress=False, on_note=lambda m: None)
    return out


@pytest.fixture(scope="module")
def frame_512():
    """One 512 px frame of the default scene (range 10,400 km, phase 90 deg): the electron image and the paper's
    8-bit noise-free image, with the labels."""
    cfg, setup = setup_from(None, ["render.spp=16", 'sensor.preset="paper-basilisk"', *NOISE_FREE])
    result = setup.render()
    shot = setup.capture(result, np.random.default_rng(0))
    intr = setup.intrinsics
    cam = CameraModel(intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px, intr.width_px, intr.height_px)
    dcm_bn = dcm_body_from_inertial(parse_utc(cfg.scene.epoch_utc).days_tdb_since_j2000)
    return result, shot.image, cam, dcm_bn


def test_limb_position_on_a_noise_free_512px_frame(frame_512):
    """The issue's check: well under 0.1 % position error. Measured 0.016 % (1.7 km at 10,400 km); the tolerance
    0.05 % leaves room for the sub-pixel limb offset that the photometry near the limb causes (about 0.02 px)."""
    result, _, cam, dcm_bn = frame_512
    lab = result.labels
    m = limb_measurement(result.electrons_per_s, cam, lab.dcm_cn, dcm_bn, lab.sun_direction_inertial)
    r_n, cov = to_inertial(m.r_cam_km, m.cov_cam_km2, lab.dcm_cn, 0.0)
    err = r_n - lab.position_km
    assert 100 * np.linalg.norm(err) / lab.range_km < 0.05
    assert normalized_error_squared_ok(err, cov)
    assert np.hypot(*(m.circle_px[:2] - [lab.center_x_px, lab.center_y_px])) < 0.1


def normalized_error_squared_ok(err, cov) -> bool:
    """The error lies inside the 99.9 % ellipsoid of its covariance (chi-square 3 dof: 16.3)."""
    return float(err @ np.linalg.solve(cov, err)) < 16.3


def test_cnn_measurement_when_a_model_is_shipped(frame_512):
    """The CNN method on the paper's 8-bit frame; skipped (with the reason) while the learning layer ships no model."""
    ok, why = model_available()
    if not ok:
        pytest.skip(f"no CNN model available: {why}")
    result, image, cam, _ = frame_512
    lab = result.labels
    m = cnn_measurements(load_cnn(CNNOptions()), [image], cam)[0]
    # The shipped marsnet-lite errs by 3-6 px RMS on held-out Table 6 frames (README): judge the circle by the
    # model's own predicted sigmas, not a fixed pixel bound.
    err = m.circle_px - [lab.center_x_px, lab.center_y_px, lab.radius_px]
    assert normalized_error_squared_ok(err, np.diag(np.square(m.info["sigma_px"])))


def test_each_method_finds_the_cad_circle_on_noise_free_frames(sequence):
    """Tolerances from what each method can do at 256 px (apparent radius ~85 px): Basilisk's Hough votes on a
    binary mask whose lit crescent pulls the circle towards the Sun (measured up to 3.5 px): 6 px; the tuned Hough:
    5 px; the limb fit: 0.4 px (measured below 0.2 px)."""
    frames = list(iter_frames(sequence))
    assert len(frames) == 10 and all(f.valid for f in frames)
    limits = {"hough": 6.0, "hough-tuned": 5.0, "limb": 0.4}
    for method, limit in limits.items():
        for f in frames:
            m = measure(method, f, EvalOptions())
            assert m is not None, method
            assert np.hypot(*(m.circle_px[:2] - f.circle_true_px[:2])) < limit, method
            assert abs(m.circle_px[2] - f.circle_true_px[2]) < limit, method


def test_filter_converges_from_the_table4_error(sequence):
    """From the paper's initial error (17.3 km, 0.1 km/s) the limb-fed filter must cut the position error by a third
    and the velocity error at least two-fold within ten images, its final error inside 3 sigma on every axis. (At
    256 px and 4 spp a frame's limb fix errs by 0.1-0.2 % of the range, with a slowly varying part, so ten images
    cannot do much better; the 600-image bench measures the converged accuracy. The process noise is the
    near-deterministic 1e-12 km^2/s^3 here and the six-state filter: bias states need a longer arc.)"""
    frames = list(iter_frames(sequence))
    ev = evaluate(frames, ["limb"], EvalOptions(runs=1, ukf=UKFOptions(process_noise_km2_per_s3=1e-12)))
    res = ev["results"]["limb"]
    r_err = np.linalg.norm(res.r_est_km[0, -1] - frames[-1].r_true_km)
    v_err = np.linalg.norm(res.v_est_km_per_s[0, -1] - frames[-1].v_true_km_per_s)
    assert r_err < 17.3 / 1.5
    assert v_err < 0.1005 / 2
    assert np.all(np.abs(res.r_est_km[0, -1] - frames[-1].r_true_km) < 3 * np.sqrt(np.diag(res.cov[0, -1])[:3]))
    assert ev["summary"]["limb"]["measurements"]["used"] == 10


def test_filter_with_a_circle_error_model_carries_six_bias_states(sequence):
    """With an error model (here a hand-set one: the limb's own covariance, a 0.5-sigma constant and Gauss-Markov
    bias of 30 min) the filter runs with 12 states, reports NEES on the six orbit states and still converges from
    the Table 4 error within ten images (the bound of the test above)."""
    from marsopnav.nav.errormodel import ErrorModel

    frames = list(iter_frames(sequence))
    quarter = tuple((0.25 * np.eye(3)).ravel())
    model = ErrorModel("limb", quarter, 1800.0, tuple(np.eye(3).ravel()), quarter)
    opts = EvalOptions(runs=1, ukf=UKFOptions(process_noise_km2_per_s3=1e-12), error_models={"limb": model})
    res = evaluate(frames, ["limb"], opts)["results"]["limb"]
    assert np.linalg.norm(res.r_est_km[0, -1] - frames[-1].r_true_km) < 17.3 / 1.5
    assert res.cov.shape[-1] == 6 and np.all(np.isfinite(res.nees))


def test_nis_fraction_counts_the_measurements_the_gate_rejected(sequence):
    """A fix 5 % long in range (thousands of sigma) is rejected by the chi-square gate; its NIS is still recorded and
    counts outside the 95 % interval, so the NIS fraction falls by that measurement's share (it was left out
    before, flattering the model); the used-only fraction is kept beside it."""
    from dataclasses import replace as dc_replace

    from marsopnav.nav.consistency import fraction_inside
    from marsopnav.nav.evaluate import measure_all, run_filter, summarize

    frames = list(iter_frames(sequence))
    opts = EvalOptions(runs=1, ukf=UKFOptions(process_noise_km2_per_s3=1e-12))
    track = measure_all(frames, ["limb"], opts)["limb"]
    bad = track.measurements[6]
    track.measurements[6] = dc_replace(bad, r_cam_km=1.05 * bad.r_cam_km)
    res = run_filter(track, frames, opts, np.zeros(len(frames), bool))
    assert res.status[0, 6] == "rejected" and res.nis[0, 6] > 100.0  # the gate: 21.1 (chi2 3, 0.9999)
    assert np.all(np.isfinite(res.nis[0])) and np.all(np.isfinite(res.innovation[0]))
    s = summarize(track, res, frames, 0)
    inside = fraction_inside(res.nis, 3)[0]
    used = fraction_inside(np.where(res.status == "used", res.nis, np.nan), 3)[0]
    assert s["nis_fraction_inside_95"] == pytest.approx(inside)
    assert s["nis_fraction_inside_95_used_only"] == pytest.approx(used)
    assert inside == pytest.approx(used * 9 / 10)
    assert s["nis_fraction_above_95"] >= 1 / 10  # the rejected fix lies above the interval
    assert s["nis_fraction_below_95"] + s["nis_fraction_above_95"] == pytest.approx(1 - inside)


def test_calibration_datasets_pool_with_distinct_episodes(sequence):
    """Two calibration datasets pooled (here the same one twice) keep every frame and never share an episode
    number, so the error-model fit never pairs frames of two arcs."""
    from marsopnav.nav.sequences import calibration_frames

    frames = calibration_frames([sequence, sequence])
    assert len(frames) == 20
    assert [f.episode for f in frames] == [0] * 10 + [1] * 10


def test_calibration_sets_of_another_cadence_camera_or_sensor_are_refused(sequence, tmp_path):
    """A calibration set must share the evaluated sequence's sensor, intrinsics and cadence: a copy of the fixture
    whose job says 60 s instead of 600 s is refused, pooled with the fixture and as the only calibration set of
    nav-eval (exit 2, both directories and the key named); differing intrinsics or bit depth are named too."""
    import shutil

    from marsopnav.nav.sequences import SequenceError, calibration_frames, dataset_setup, setup_difference

    other = tmp_path / "other-cadence"
    shutil.copytree(sequence, other)
    manifest = json.loads((other / "manifest.json").read_text())
    job = manifest["job"]["job"] if "job" in manifest["job"] else manifest["job"]
    job["cadence_s"] = 60.0
    (other / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(SequenceError, match=r"other-cadence.*seq.*cadence_s: 600.0 vs 60.0"):
        calibration_frames([sequence, other])
    res = CliRunner().invoke(
        app,
        ["nav-eval", str(sequence), "--method", "hough", "--calibration", str(other), "--report", str(tmp_path / "r")],
    )
    assert res.exit_code == 2 and "cadence_s" in res.output and "other-cadence" in res.output, res.output
    setup = dataset_setup(sequence)
    assert setup["sensor_mode"] == "none" and setup["cadence_s"] == 600.0 and setup["width_px"] == 256
    assert setup_difference(setup, dict(setup, fx_px=setup["fx_px"] * (1 + 1e-12))) is None
    assert setup_difference(setup, dict(setup, fx_px=setup["fx_px"] + 1.0)).startswith("fx_px")
    assert setup_difference(setup, dict(setup, bit_depth=12)) == "bit_depth: None vs 12"


def test_nav_eval_command_writes_the_report(sequence, tmp_path):
    report = tmp_path / "report"
    res = CliRunner().invoke(
        app,
        ["nav-eval", str(sequence), "--method", "hough,hough-paper,limb", "--runs", "2", "--report", str(report), "-q"],
    )
    assert res.exit_code == 0, res.output
    summary = json.loads((report / "summary.json").read_text())
    assert set(summary["methods"]) == {"hough", "hough-paper", "limb"}
    assert (
        summary["methods"]["hough-paper"]["cad_center_error_px"] == summary["methods"]["hough"]["cad_center_error_px"]
    )
    assert summary["methods"]["limb"]["position_rms_percent"] < summary["methods"]["hough"]["position_rms_percent"]
    table = pq.read_table(report / "estimates.parquet")
    for col in (
        "method",
        "run",
        "sample_id",
        "episode",
        "time_s",
        "r_est_km",
        "r_true_km",
        "v_est_km_per_s",
        "v_true_km_per_s",
        "sigma_r_km",
        "sigma_v_km_per_s",
        "measurement",
    ):
        assert col in table.column_names
    assert table.num_rows == 3 * 2 * 10
    assert set(table.column("measurement").to_pylist()) <= {"used", "rejected", "none"}
    for name in ("summary.md", "cad_errors.png", "errors_limb.png", "errors_hough.png"):
        assert (report / name).exists()


def test_nav_eval_bad_inputs(sequence, tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["nav-eval", str(tmp_path), "--report", str(tmp_path / "r")])
    assert res.exit_code == 2 and "no manifest.json" in res.output
    single = tmp_path / "single"
    single.mkdir()
    (single / "manifest.json").write_text(json.dumps({"job": {"job": {"images_per_episode": 1}}}))
    res = runner.invoke(app, ["nav-eval", str(single), "--report", str(tmp_path / "r")])
    assert res.exit_code == 2 and "needs sequences" in res.output
    res = runner.invoke(app, ["nav-eval", str(sequence), "--method", "sextant", "--report", str(tmp_path / "r")])
    assert res.exit_code == 2 and "unknown method sextant" in res.output
    res = runner.invoke(
        app,
        [
            "nav-eval",
            str(sequence),
            "--method",
            "cnn",
            "--model",
            str(tmp_path / "none.onnx"),
            "--report",
            str(tmp_path / "r"),
        ],
    )
    assert res.exit_code == 2 and "none.onnx" in res.output


def test_nav_eval_python_call_matches_the_command(sequence, tmp_path):
    """marsopnav.nav.api.nav_eval is what the command runs: the same summary for the same options."""
    from marsopnav.nav.api import nav_eval

    summary = nav_eval(sequence, tmp_path / "api", method="limb", limit=4)
    res = CliRunner().invoke(
        app, ["nav-eval", str(sequence), "--method", "limb", "--limit", "4", "--report", str(tmp_path / "cli"), "-q"]
    )
    assert res.exit_code == 0, res.output
    from_cli = json.loads((tmp_path / "cli" / "summary.json").read_text())
    assert summary["methods"]["limb"]["position_rms_percent"] == from_cli["methods"]["limb"]["position_rms_percent"]
    assert summary["methods"]["limb"]["images"] == 4


def test_cnn_refuses_frames_of_another_sensor_than_its_model(sequence, tmp_path):
    """The shipped model is trained on 8-bit Basilisk frames; the fixture's frames are the electron image (sensor
    mode none): --method cnn exits 2 naming both sensors, --method all skips the cnn row and says why."""
    ok, why = model_available()
    if not ok:
        pytest.skip(f"no CNN model available: {why}")
    predictor = load_cnn(CNNOptions())
    if predictor.config.sensor_mode in (None, "none"):
        pytest.skip("the shipped model records no other sensor than the fixture's")
    res = CliRunner().invoke(app, ["nav-eval", str(sequence), "--method", "cnn", "--report", str(tmp_path / "r")])
    assert res.exit_code == 2 and "trained on" in res.output
    from marsopnav.nav.api import nav_eval

    summary = nav_eval(sequence, tmp_path / "all", method="all", limit=3)
    assert "cnn" not in summary["methods"] and summary["cnn"].startswith("skipped: ")
