"""Render a trajectory file as an image sequence: one image at each row's position, read back with its labels.

The example writes an arc of the paper's reference orbit to Parquet (put your simulator's output there: see
basilisk_to_trajectory.py and the README's trajectory section), renders it through a job whose
``[job.trajectory]`` names the file, and prints the labels of the sequence.

    .venv/bin/python examples/trajectory_sequence.py --out out/examples/sequence
"""

import argparse
from pathlib import Path

import numpy as np

import marsopnav
from marsopnav.datasets.trajectory import write_trajectory
from marsopnav.scenes.orbits import OrbitalElements, propagate_kepler

REFERENCE_ORBIT = OrbitalElements(18000.0, 0.6, 10.0, 25.0, 190.0, 80.0)  # the paper's Table 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/examples/sequence"), help="output directory (empty)")
    parser.add_argument("--images", type=int, default=8, help="rows of the trajectory")
    parser.add_argument("--cadence-s", type=float, default=60.0, help="seconds between rows")
    parser.add_argument("--workers", type=int, default=None, help="render workers (default: one per core)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="job override")
    args = parser.parse_args()

    time_s = np.arange(args.images) * args.cadence_s
    position_km, velocity_km_per_s = propagate_kepler(REFERENCE_ORBIT, time_s)
    path = write_trajectory(
        args.out / "trajectory.parquet",
        {"time_s": time_s, "position_km": position_km, "velocity_km_per_s": velocity_km_per_s},
    )
    job = {
        "job": {"name": "sequence", "trajectory": {"file": path.name}, "shard_size": 16, "row_group_size": 16},
        "scene": {"epoch_utc": "2019-12-12T18:00:00"},
        "camera": {"resolution_px": [256, 256], "sensor_size_mm": [10.0, 10.0], "fov_deg": 55.0},
        "render": {"spp": 16},
    }
    summary = marsopnav.render_job(
        job, out=args.out / "dataset", overrides=args.set, workers=args.workers, base_dir=args.out
    )
    print(f"{summary.counts['rendered']} images in {summary.elapsed_s:.1f} s -> {summary.directory}")
    labels = ("sample_id", "time_s", "center_x_px", "center_y_px", "radius_px", "range_km", "valid")
    for image, lab in marsopnav.open_dataset(summary.directory, labels=labels):
        print(
            f"  t = {lab['time_s']:6.0f} s: range {lab['range_km']:8.1f} km, centre ({lab['center_x_px']:.2f}, "
            f"{lab['center_y_px']:.2f}) px, radius {lab['radius_px']:.2f} px, image {image.shape} {image.dtype}"
        )


if __name__ == "__main__":
    main()
