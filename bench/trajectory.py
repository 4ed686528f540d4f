"""Trajectory reading speed: CSV and Parquet files and SPICE kernels, rows per second including validation.

Every render worker reads a job's whole trajectory once (and checks its sha256), so this is a per-worker start-up
cost. The SPICE case uses the synthetic mission of the tests (SPK type 9, CK type 3, FK, IK), evaluated at
every second of its span.

    .venv/bin/python bench/trajectory.py [--rows 100000]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from common import report  # noqa: E402

from marsopnav.datasets.spice import SpiceSpec, read_spice  # noqa: E402
from marsopnav.datasets.trajectory import read_trajectory, trajectory_from_columns, write_trajectory  # noqa: E402
from marsopnav.scenes.frames import dcm_look_at, quaternion_from_dcm  # noqa: E402
from marsopnav.scenes.orbits import OrbitalElements, propagate_kepler  # noqa: E402

EPOCH = "2019-12-12T18:00:00"


def _timed(fn, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=100_000, help="rows of the file trajectories")
    args = parser.parse_args()
    n = args.rows
    t = np.arange(n) * 1.0
    # One orbit sampled and repeated (propagating 100k states is not what is measured here).
    r1, v1 = propagate_kepler(OrbitalElements(18000.0, 0.6, 10.0, 25.0, 190.0, 80.0), np.arange(1000) * 60.0)
    r, v = np.resize(r1, (n, 3)), np.resize(v1, (n, 3))
    q = np.resize(np.array([quaternion_from_dcm(dcm_look_at(x, np.zeros(3), [0, 0, 1])) for x in r1]), (n, 4))
    columns = {"time_s": t, "position_km": r, "velocity_km_per_s": v, "q_cn": q}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for suffix in (".csv", ".parquet"):
            path = write_trajectory(Path(tmp) / f"t{suffix}", columns)
            seconds = _timed(lambda p=path: read_trajectory(p, EPOCH))
            rows.append(
                {
                    "source": f"{suffix[1:]} file, {path.stat().st_size / 1e6:.1f} MB",
                    "rows": n,
                    "seconds": seconds,
                    "rows_per_s": n / seconds,
                }
            )
        from trajectory_kernels import EPOCH_UTC, write_mission

        mission = write_mission(Path(tmp) / "spice")
        spec = SpiceSpec(
            kernels=mission.kernels,
            observer="TESTSAT",
            aberration="NONE",
            start_utc=EPOCH_UTC,
            stop_utc="2019-12-12T18:08:59",
            step_s=1.0,
            camera_frame="TESTSAT_CAM",
            instrument="TESTSAT_CAM",
        )
        count = len(spec.epochs())

        def spice():
            cols, _, source = read_spice(spec, mission.directory)
            trajectory_from_columns(cols, source, EPOCH_UTC)

        seconds = _timed(spice)
        rows.append(
            {"source": "SPICE (SPK 9, CK 3, FK, IK)", "rows": count, "seconds": seconds, "rows_per_s": count / seconds}
        )
    report(
        "trajectory",
        "trajectory reading with validation (best of 3)",
        ["source", "rows", "seconds", "rows_per_s"],
        rows,
    )


if __name__ == "__main__":
    main()
