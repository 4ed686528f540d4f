"""Trajectory files: Parquet and CSV read back exactly; bad rows are named by file, row and column; Basilisk's
recorded attitudes compose as Schaub and Junkins' MRP addition says."""

import datetime as dt

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from marsopnav.datasets.trajectory import (
    TrajectoryError,
    TrajectorySpec,
    columns_from_basilisk,
    read_trajectory,
    write_trajectory,
)
from marsopnav.scenes.frames import dcm_from_mrp, dcm_look_at, quaternion_from_dcm
from marsopnav.scenes.orbits import OrbitalElements, propagate_kepler

EPOCH = "2019-12-12T18:00:00"
ORBIT = OrbitalElements(18000.0, 0.6, 10.0, 25.0, 190.0, 80.0)


def _columns(n=5, step_s=60.0):
    t = np.arange(n) * step_s
    r, v = propagate_kepler(ORBIT, t)
    q = np.array([quaternion_from_dcm(dcm_look_at(ri, np.zeros(3), [0.0, 0.0, 1.0])) for ri in r])
    return {"time_s": t, "position_km": r, "velocity_km_per_s": v, "q_cn": q}


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_files_read_back_exactly(tmp_path, suffix):
    cols = _columns()
    traj = read_trajectory(write_trajectory(tmp_path / f"t{suffix}", cols), EPOCH)
    # CSV is written with repr (17 significant digits): floats survive bit for bit.
    np.testing.assert_array_equal(traj.position_km, cols["position_km"])
    np.testing.assert_array_equal(traj.velocity_km_per_s, cols["velocity_km_per_s"])
    assert traj.epoch_utc[1] == "2019-12-12T18:01:00.000000" and list(traj.index) == [0, 1, 2, 3, 4]
    # q -> MRP: the short rotation, and the same attitude (dcm from the MRP equals dcm_look_at).
    np.testing.assert_allclose(
        dcm_from_mrp(traj.attitude_mrp[2]), dcm_look_at(cols["position_km"][2], np.zeros(3), [0, 0, 1]), atol=1e-14
    )


def test_csv_and_parquet_agree_and_flat_parquet_and_timestamps_are_read(tmp_path):
    cols = _columns()
    a = read_trajectory(write_trajectory(tmp_path / "a.csv", cols), EPOCH)
    b = read_trajectory(write_trajectory(tmp_path / "b.parquet", cols), EPOCH)
    assert a.sha256() == b.sha256()
    # A pandas-style file: flat component columns and a timestamp column.
    r = cols["position_km"]
    stamps = [dt.datetime(2019, 12, 12, 18) + dt.timedelta(seconds=float(s)) for s in cols["time_s"]]
    pq.write_table(
        pa.table(
            {"epoch_utc": pa.array(stamps, pa.timestamp("us")), "x_km": r[:, 0], "y_km": r[:, 1], "z_km": r[:, 2]}
        ),
        tmp_path / "flat.parquet",
    )
    c = read_trajectory(tmp_path / "flat.parquet", EPOCH)
    np.testing.assert_array_equal(c.time_s, cols["time_s"])
    assert c.epoch_utc == a.epoch_utc  # one spelling of the instants, whatever the source
    np.testing.assert_array_equal(c.position_km, r)
    assert c.attitude_mrp is None and c.velocity_km_per_s is None


def test_episodes_keep_row_order_and_gaps(tmp_path):
    r, _ = propagate_kepler(ORBIT, [0.0, 60.0, 600.0])
    path = tmp_path / "e.csv"
    path.write_text(
        "episode,time_s,x_km,y_km,z_km\n"
        + "".join(
            f"{e},{t},{p[0]},{p[1]},{p[2]}\n"
            for e, t, p in [(3, 0.0, r[0]), (0, 0.0, r[0]), (3, 600.0, r[2]), (0, 60.0, r[1])]
        )
    )
    traj = read_trajectory(path, EPOCH)
    assert traj.episode.tolist() == [3, 0, 3, 0] and traj.index.tolist() == [0, 0, 1, 1]
    assert traj.time_s.tolist() == [0.0, 0.0, 600.0, 60.0] and traj.episodes == [3, 0]


def _edit_csv(path, line, column, value):
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[line].split(",")
    cells[header.index(column)] = value
    lines[line] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    "edit, needle",
    [
        (("drop", "z_km"), "missing column z_km"),
        ((3, "time_s", "30.0"), "row 2 (line 4), column time_s: 2019-12-12T18:00:30.000000 (30 s) is not after row 1"),
        (("inside", 3), "row 2 (line 4), column x_km, y_km, z_km: [1000.0, 0.0, 0.0] km is inside Mars"),
        ((4, "q_cn_0", "0.9"), "row 3 (line 5), column q_cn_0 .. q_cn_3:"),
        ((5, "time_s", "3.0e9"), "row 4 (line 6), column time_s: epoch 2115"),
        ((2, "y_km", "nan"), "row 1 (line 3), column y_km: not a finite number (nan)"),
        ((2, "vx_km_per_s", "fast"), "row 1 (line 3), column vx_km_per_s: 'fast' is not a number"),
        (("rename", "q_cn_3", "q_nc_3"), "unknown column q_nc_3"),
    ],
)
def test_bad_rows_name_file_row_and_column(tmp_path, edit, needle):
    path = write_trajectory(tmp_path / "bad.csv", _columns())
    if edit[0] == "drop":
        lines = [",".join(c for k, c in enumerate(line.split(",")) if k != 3) for line in path.read_text().splitlines()]
        path.write_text("\n".join(lines) + "\n")
    elif edit[0] == "inside":
        for column, value in (("x_km", "1000.0"), ("y_km", "0.0"), ("z_km", "0.0")):
            _edit_csv(path, edit[1], column, value)
    elif edit[0] == "rename":
        path.write_text(path.read_text().replace(edit[1], edit[2], 1))
    else:
        _edit_csv(path, *edit)
    with pytest.raises(TrajectoryError) as info:
        read_trajectory(path, EPOCH)
    message = str(info.value)
    assert message.startswith(str(path)) and needle in message and "\n" not in message
    if edit[1] == "q_cn_0":
        assert "not a unit quaternion" in message
    if edit[1] == "time_s" and "e9" in edit[2]:
        assert "DE421" in message


def test_parquet_errors_name_row_and_column(tmp_path):
    cols = _columns()
    cols["q_cn"] = cols["q_cn"] * np.array([[1.0], [1.0], [2.0], [1.0], [1.0]])
    path = write_trajectory(tmp_path / "bad.parquet", cols)
    with pytest.raises(TrajectoryError, match=r"bad.parquet: row 2, column q_cn: .* has norm 2, not a unit"):
        read_trajectory(path, EPOCH)
    del cols["time_s"]
    with pytest.raises(TrajectoryError, match="exactly one time column, epoch_utc .* or time_s"):
        read_trajectory(write_trajectory(tmp_path / "none.parquet", cols), EPOCH)


def test_trajectory_table_needs_exactly_one_source():
    with pytest.raises(ValueError, match="exactly one"):
        TrajectorySpec.model_validate({})
    with pytest.raises(ValueError, match="sha256"):
        TrajectorySpec.model_validate({"file": "t.csv", "sha256": "abc"})


def _add_mrp(s1, s2):
    """Schaub and Junkins eq. (3.158): the MRP of the rotation s1 followed by s2 (``[s2] [s1]``)."""
    s1, s2 = np.asarray(s1), np.asarray(s2)
    n1, n2 = s1 @ s1, s2 @ s2
    return ((1 - n1) * s2 + (1 - n2) * s1 - 2 * np.cross(s2, s1)) / (1 + n1 * n2 - 2 * s1 @ s2)


def test_basilisk_recording_composes_body_and_camera_attitudes(tmp_path):
    rng = np.random.default_rng(4)
    t = np.arange(4) * 60.0
    r, v = propagate_kepler(ORBIT, t)
    sigma_bn = rng.uniform(-0.3, 0.3, (4, 3))
    sigma_cb = np.array([0.05, -0.1, 0.02])
    cols = columns_from_basilisk((t * 1e9).astype(np.int64), r * 1e3, sigma_bn, sigma_cb, v * 1e3)
    traj = read_trajectory(write_trajectory(tmp_path / "bsk.parquet", cols), EPOCH)
    np.testing.assert_allclose(traj.position_km, r, rtol=1e-15)
    np.testing.assert_allclose(traj.velocity_km_per_s, v, rtol=1e-15)
    np.testing.assert_array_equal(traj.time_s, t)
    for k in range(4):
        # Both small MRPs compose to |sigma| < 1, so the direct addition formula gives the short rotation too.
        np.testing.assert_allclose(traj.attitude_mrp[k], _add_mrp(sigma_bn[k], sigma_cb), atol=1e-14)


def test_cli_exits_2_naming_the_trajectory_file_row_and_column(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    cols = _columns()
    cols["position_km"][3] = [0.0, 0.0, 3000.0]
    write_trajectory(tmp_path / "traj.csv", cols)
    (tmp_path / "job.toml").write_text('[job]\nname = "t"\n[job.trajectory]\nfile = "traj.csv"\n')
    cli = str(Path(sys.executable).with_name("marsopnav"))
    r = subprocess.run(
        [cli, "render", str(tmp_path / "job.toml"), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    message = " ".join(r.stderr.split())
    assert "traj.csv: row 3 (line 5), column x_km, y_km, z_km: [0.0, 0.0, 3000.0] km is inside Mars" in message
    assert "Traceback" not in r.stderr and not (tmp_path / "o").exists()


def test_jobs_pin_the_trajectory_and_refuse_orbit_keys(tmp_path):
    from marsopnav.datasets.jobspec import JobSpec, load_job
    from marsopnav.scenes.errors import UserInputError

    write_trajectory(tmp_path / "t.csv", _columns(3))
    job = {"job": {"trajectory": {"file": "t.csv"}}, "camera": {"resolution_px": [32, 32]}}
    spec = load_job(job, base_dir=tmp_path)
    assert spec.job.n_samples == 3 and spec.locate(2) == (0, 2) and len(spec.job.trajectory.sha256) == 64
    with pytest.raises(UserInputError, match="job.episodes: a \\[job.trajectory\\] gives the images"):
        load_job(job, {"job.episodes": 2}, base_dir=tmp_path)
    # A file changed after the job was set up (a resume, or a worker reading it) is refused, not rendered.
    write_trajectory(tmp_path / "t.csv", _columns(4))  # another size: the cache sees it whatever the clock
    with pytest.raises(TrajectoryError, match="t.csv: its content changed since the job was set up"):
        JobSpec.from_json(spec.to_json(), tmp_path)
