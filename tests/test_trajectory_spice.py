"""SPICE trajectories against the same orbit computed here, the IK's camera, the light-time and aberration
correction against its first-order closed form, and a clear message without the optional extra."""

import sys

import numpy as np
import pytest

from marsopnav.datasets.spice import INSTALL_HINT, SpiceError, SpiceSpec, read_spice
from marsopnav.datasets.trajectory import TrajectorySpec, load_trajectory
from marsopnav.scenes.constants import SPEED_OF_LIGHT_M_PER_S
from marsopnav.scenes.frames import dcm_from_mrp

pytest.importorskip("spiceypy")
from trajectory_kernels import EPOCH_UTC, FOV_X_DEG, HEIGHT_PX, STEP_S, WIDTH_PX, write_mission  # noqa: E402

#: SPK type 9 returns its own states at its epochs up to rounding (measured 2e-13 km); 1 mm is a wide margin
#: that still catches a wrong sign, frame or epoch (the spacecraft moves ~2 km per second).
POSITION_TOL_KM = 1e-6
#: CK type 3 at its own epochs: rounding only (measured 2e-16).
ATTITUDE_TOL = 1e-12


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    return write_mission(tmp_path_factory.mktemp("spice"))


def _spec(mission, **kw):
    table = {
        "kernels": mission.kernels,
        "observer": "TESTSAT",
        "aberration": "NONE",
        "start_utc": EPOCH_UTC,
        "stop_utc": "2019-12-12T18:04:00",
        "step_s": STEP_S,
        "camera_frame": "TESTSAT_CAM",
        **kw,
    }
    return SpiceSpec.model_validate(table)


def test_spice_gives_the_orbit_and_attitude_it_was_written_with(mission):
    columns, camera, _ = read_spice(_spec(mission), mission.directory)
    assert camera == {} and len(columns["epoch_utc"]) == 5
    assert columns["epoch_utc"][4] == "2019-12-12T18:04:00.000000"
    np.testing.assert_allclose(columns["position_km"], mission.position_km[:5], rtol=0, atol=POSITION_TOL_KM)
    np.testing.assert_allclose(columns["velocity_km_per_s"], mission.velocity_km_per_s[:5], rtol=0, atol=1e-9)
    for k in range(5):
        np.testing.assert_allclose(dcm_from_mrp(columns["mrp_cn"][k]), mission.dcm_cn[k], atol=ATTITUDE_TOL)


def test_ik_sets_resolution_and_field_of_view(mission):
    loaded = load_trajectory(
        TrajectorySpec(spice=_spec(mission, instrument="TESTSAT_CAM")), mission.directory, EPOCH_UTC
    )
    assert loaded.camera["resolution_px"] == [WIDTH_PX, HEIGHT_PX]
    assert loaded.camera["fov_deg"] == pytest.approx(FOV_X_DEG, abs=1e-9)
    assert len(loaded.trajectory) == 5 and loaded.trajectory.time_s[-1] == 240.0


def test_light_time_and_aberration_shift_the_view_by_the_relative_velocity(mission, tmp_path):
    """LT+S moves the apparent Mars by ``lt v_perp`` across the line of sight, ``v`` the spacecraft's velocity
    relative to Mars (Mars' own heliocentric motion cancels between light time and stellar aberration). Second
    order terms are ``(v/c)^2`` relative: 1e-3 is a loose bound that a sign error (2x) or a missing term fails.
    SPICE differences the observer's state over +-1 s for the aberration of the velocity, so the epochs start one
    step into the SPK's span."""
    from importlib.util import find_spec
    from pathlib import Path

    de421 = Path(list(find_spec("skyfield_data").submodule_search_locations)[0]) / "data" / "de421.bsp"
    spec = _spec(
        mission,
        aberration="LT+S",
        kernels=[*mission.kernels, str(de421)],
        camera_frame=None,
        start_utc="2019-12-12T18:01:00",
        stop_utc="2019-12-12T18:05:00",
    )
    apparent = read_spice(spec, mission.directory)[0]["position_km"]
    r, v = mission.position_km[1:6], mission.velocity_km_per_s[1:6]
    for k in range(5):
        los = r[k] / np.linalg.norm(r[k])
        lt_s = np.linalg.norm(r[k]) / (SPEED_OF_LIGHT_M_PER_S / 1000.0)
        shift = apparent[k] - r[k]
        expected = -lt_s * (v[k] - (v[k] @ los) * los)
        across = shift - (shift @ los) * los
        np.testing.assert_allclose(across, expected, rtol=1e-3, atol=1e-3 * np.linalg.norm(expected))


def test_epochs_outside_the_kernels_name_row_and_epoch(mission):
    spec = _spec(mission, start_utc="2019-12-12T18:07:30", stop_utc="2019-12-12T18:12:00")
    with pytest.raises(
        SpiceError,
        match=r"job.trajectory.spice: row 2, column start_utc/step_s "
        r"\(2019-12-12T18:09:30.000000\): the state of MARS from TESTSAT: SPICE",
    ):
        read_spice(spec, mission.directory)
    with pytest.raises(SpiceError, match="missing.bsp does not exist"):
        read_spice(_spec(mission, kernels=["missing.bsp"]), mission.directory)


def test_without_spiceypy_the_table_says_how_to_install_it(monkeypatch, mission):
    monkeypatch.setitem(sys.modules, "spiceypy", None)  # makes `import spiceypy` raise ImportError
    with pytest.raises(ValueError) as info:
        TrajectorySpec.model_validate({"spice": {"kernels": ["k.bsp"], "observer": "MEX", "epochs_utc": [EPOCH_UTC]}})
    assert INSTALL_HINT in str(info.value)
    assert INSTALL_HINT == "[job.trajectory.spice] needs spiceypy: pip install 'marsopnav[spice]'"


#: The two paths differ only by the SPK's and CK's interpolation rounding (~1e-13 relative): 1e-9 relative keeps
#: a wide margin and still fails on any real difference (a wrong epoch moves the disk by ~2 km per second).
LABEL_RTOL = 1e-9
LABELS = (
    "sample_id",
    "episode",
    "index",
    "time_s",
    "epoch_utc",
    "center_x_px",
    "center_y_px",
    "radius_px",
    "conic_px",
    "range_km",
    "phase_deg",
    "position_km",
    "attitude_mrp",
    "velocity_km_per_s",
    "width_px",
    "height_px",
    "fx_px",
    "pixel_pitch_mm",
    "valid",
)


def test_spice_and_file_jobs_render_the_same_labels(mission, tmp_path):
    """The same trajectory from kernels (SPK, CK, FK, IK) and from a Parquet file (with the IK's camera written
    as config keys) renders the same labels through the factory."""
    import marsopnav
    from marsopnav.datasets.trajectory import write_trajectory
    from marsopnav.scenes.frames import quaternion_from_dcm

    tables = {"scene": {"epoch_utc": EPOCH_UTC, "mesh_level": 3, "albedo_map": "none"}, "render": {"spp": 1}}
    spice = {
        "kernels": [str(mission.directory / k) for k in mission.kernels],
        "observer": "TESTSAT",
        "aberration": "NONE",
        "start_utc": EPOCH_UTC,
        "stop_utc": "2019-12-12T18:02:00",
        "step_s": STEP_S,
        "camera_frame": "TESTSAT_CAM",
        "instrument": "TESTSAT_CAM",
    }
    a = marsopnav.render_job(
        {"job": {"seed": 3, "shard_size": 3, "trajectory": {"spice": spice}}, **tables},
        out=tmp_path / "spice",
        workers=1,
    )
    path = write_trajectory(
        tmp_path / "t.parquet",
        {
            "time_s": mission.time_s[:3],
            "position_km": mission.position_km[:3],
            "velocity_km_per_s": mission.velocity_km_per_s[:3],
            "q_cn": [quaternion_from_dcm(c) for c in mission.dcm_cn[:3]],
        },
    )
    # The IK's camera: 64 x 48 px, 40 deg along x, at the default config's pixel pitch (10 mm / 512 px).
    camera = {"resolution_px": [64, 48], "sensor_size_mm": [1.25, 0.9375], "fov_deg": FOV_X_DEG}
    b = marsopnav.render_job(
        {"job": {"seed": 3, "shard_size": 3, "trajectory": {"file": str(path)}}, **tables, "camera": camera},
        out=tmp_path / "file",
        workers=1,
    )
    assert a.complete and b.complete and a.counts["valid"] == 3
    rows_a = [lab for _, lab in marsopnav.open_dataset(tmp_path / "spice", labels=LABELS)]
    rows_b = [lab for _, lab in marsopnav.open_dataset(tmp_path / "file", labels=LABELS)]
    assert rows_a[0]["width_px"] == WIDTH_PX and rows_a[0]["height_px"] == HEIGHT_PX
    for la, lb in zip(rows_a, rows_b, strict=True):
        for key in LABELS:
            if isinstance(la[key], (str, bool, int)):
                assert la[key] == lb[key], key
            else:
                np.testing.assert_allclose(la[key], lb[key], rtol=LABEL_RTOL, atol=1e-12, err_msg=key)
    # A trajectory dataset is a dataset like any other: verified, summarized and exported with Basilisk's data.csv.
    from marsopnav.datasets.export import export
    from marsopnav.datasets.inspect import summarize, verify

    assert verify(tmp_path / "spice") == []
    assert summarize(tmp_path / "spice")["counts"]["valid"] == 3
    export(tmp_path / "spice", "png", tmp_path / "png")
    assert len((tmp_path / "png" / "data.csv").read_text().splitlines()) == 4


def test_without_spiceypy_a_spice_job_fails_in_one_line(monkeypatch, mission):
    import marsopnav

    monkeypatch.setitem(sys.modules, "spiceypy", None)
    job = {
        "job": {"trajectory": {"spice": {"kernels": mission.kernels, "observer": "TESTSAT", "epochs_utc": [EPOCH_UTC]}}}
    }
    with pytest.raises(marsopnav.UserInputError) as info:
        marsopnav.load_job(job, base_dir=mission.directory)
    assert info.value.exit_code == 2 and INSTALL_HINT in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "edit, needle",
    [
        (
            ("INS-999100_PIXEL_LINES = 48", "INS-999100_PIXEL_LINES = 64"),
            "disagree by more than 2%: marsopnav's pixels",
        ),
        (("INS-999100_PIXEL_LINES = 48", ""), "the IK gives no pixel count INS-999100_PIXEL_LINES"),
        (("BORESIGHT = ( 0.0 0.0 1.0 )", "BORESIGHT = ( 0.0 1.0 0.0 )"), r"is not \+z of TESTSAT_CAM"),
    ],
)
def test_ik_problems_are_named(mission, tmp_path, edit, needle):
    text = (mission.directory / "testsat_cam.ti").read_text()
    assert edit[0] in text
    (tmp_path / "cam.ti").write_text(text.replace(*edit))
    kernels = [str(mission.directory / k) for k in mission.kernels if k != "testsat_cam.ti"]
    kernels.append(str(tmp_path / "cam.ti"))
    with pytest.raises(SpiceError, match="job.trajectory.spice.instrument = 'TESTSAT_CAM': .*" + needle):
        read_spice(_spec(mission, kernels=kernels, instrument="TESTSAT_CAM"), mission.directory)


def test_the_cli_prints_the_install_hint_whole(tmp_path):
    """Without spiceypy, ``marsopnav render`` of a SPICE job exits 2 with the hint, brackets and all."""
    import subprocess

    job = tmp_path / "job.toml"
    job.write_text(
        f'[job]\n[job.trajectory.spice]\nkernels = ["k.bsp"]\nobserver = "MEX"\nepochs_utc = ["{EPOCH_UTC}"]\n'
    )
    code = (
        "import sys; sys.modules['spiceypy'] = None; from marsopnav.cli import main; "
        f"sys.argv = ['marsopnav', 'render', {str(job)!r}, '--out', {str(tmp_path / 'o')!r}]; main()"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 2, r.stderr
    assert INSTALL_HINT in " ".join(r.stderr.split()) and "Traceback" not in r.stderr
