"""The scripts in examples/ run, at tiny sizes, and do what their docstrings say (so they cannot rot)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
#: 32 px, 2 spp, a coarse mesh and no albedo map: each render takes a fraction of a second.
TINY = [
    "camera.resolution_px=[32,32]",
    "camera.sensor_size_mm=[10.0,10.0]",
    "render.spp=2",
    "scene.mesh_level=3",
    "scene.albedo_map=none",
]


def run(script: str, *args, cwd: Path) -> str:
    r = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args], capture_output=True, text=True, cwd=cwd, timeout=300
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def _sets(extra=()):
    return [x for s in [*TINY, *extra] for x in ("--set", s)]


def test_render_frame_plots_the_frame(tmp_path):
    stdout = run("render_frame.py", "--out", str(tmp_path / "frame.png"), *_sets(), cwd=tmp_path)
    assert "radius" in stdout and "valid=True" in stdout
    assert (tmp_path / "frame.png").stat().st_size > 1000


def test_small_job_reads_back_into_torch(tmp_path):
    stdout = run(
        "small_job_torch.py",
        "--out",
        str(tmp_path / "job"),
        "--workers",
        "1",
        *_sets(["job.images_per_episode=2", "job.shard_size=4"]),
        cwd=tmp_path,
    )
    assert "4 samples" in stdout
    assert "batch: images (4, 1, 32, 32) torch.float32, targets (4, 3)" in stdout


def test_trajectory_file_renders_as_a_sequence(tmp_path):
    stdout = run(
        "trajectory_sequence.py",
        "--out",
        str(tmp_path / "seq"),
        "--images",
        "3",
        "--workers",
        "1",
        *_sets(),
        cwd=tmp_path,
    )
    assert "3 images" in stdout
    times = [line.split("t =")[1].split("s:")[0].strip() for line in stdout.splitlines() if "t =" in line]
    assert times == ["0", "60", "120"]


def test_basilisk_recording_becomes_a_trajectory(tmp_path):
    from marsopnav.datasets.trajectory import read_trajectory
    from marsopnav.scenes.orbits import OrbitalElements, propagate_kepler

    t = np.arange(6) * 30.0
    r, v = propagate_kepler(OrbitalElements(18000.0, 0.6, 10.0, 25.0, 190.0, 80.0), t)
    np.savez(
        tmp_path / "recording.npz",
        times_ns=(t * 1e9).astype(np.int64),
        r_BN_N=r * 1e3,
        v_BN_N=v * 1e3,
        sigma_BN=np.full((6, 3), 0.1),
        sigma_CB=np.zeros(3),
    )
    stdout = run(
        "basilisk_to_trajectory.py",
        str(tmp_path / "recording.npz"),
        "--out",
        str(tmp_path / "t.csv"),
        "--every",
        "2",
        cwd=tmp_path,
    )
    assert "3 rows (0-120 s)" in stdout
    traj = read_trajectory(tmp_path / "t.csv", "2019-12-12T18:00:00")
    np.testing.assert_allclose(traj.position_km, r[::2], rtol=1e-15)
    np.testing.assert_allclose(traj.attitude_mrp, np.full((3, 3), 0.1), rtol=1e-14)


@pytest.mark.parametrize("script", sorted(p.name for p in EXAMPLES.glob("*.py")))
def test_every_example_is_tested_here(script):
    assert script in Path(__file__).read_text()
