"""Turn a Basilisk scenario's recording into a trajectory file that marsopnav renders, image by image.

In the Basilisk scenario (Mars its central body, so ``r_BN_N`` is Mars-centred with J2000 axes), record the
spacecraft state and save the arrays with the camera's mounting ``sigma_CB``:

    rec = scObject.scStateOutMsg.recorder(macros.sec2nano(60.0))
    ...  # scSim.AddModelToTask(taskName, rec); run the scenario
    np.savez("recording.npz", times_ns=rec.times(), r_BN_N=rec.r_BN_N, v_BN_N=rec.v_BN_N,
             sigma_BN=rec.sigma_BN, sigma_CB=camera.sigma_CB)

Then write the trajectory (one row per recorded step: ``time_s`` after the scenario's start epoch, which is the job's
``scene.epoch_utc``), and render it with ``[job.trajectory] file = "trajectory.parquet"``:

    .venv/bin/python examples/basilisk_to_trajectory.py recording.npz --out trajectory.parquet
"""

import argparse
from pathlib import Path

import numpy as np

from marsopnav.datasets.trajectory import columns_from_basilisk, write_trajectory


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path, help=".npz with times_ns, r_BN_N (m), sigma_BN, sigma_CB, v_BN_N (m/s)")
    parser.add_argument("--out", type=Path, required=True, help="trajectory file to write (.parquet or .csv)")
    parser.add_argument("--every", type=int, default=1, help="keep every n-th recorded step")
    args = parser.parse_args()

    rec = np.load(args.recording)
    keep = slice(None, None, args.every)
    columns = columns_from_basilisk(
        rec["times_ns"][keep],
        rec["r_BN_N"][keep],
        rec["sigma_BN"][keep],
        rec["sigma_CB"] if "sigma_CB" in rec else np.zeros(3),
        rec["v_BN_N"][keep] if "v_BN_N" in rec else None,
    )
    path = write_trajectory(args.out, columns)
    print(f"{len(columns['time_s'])} rows ({columns['time_s'][0]:.0f}-{columns['time_s'][-1]:.0f} s) -> {path}")


if __name__ == "__main__":
    main()
