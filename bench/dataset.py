"""Dataset-factory benchmark: end-to-end labelled 512 x 512 images per second of a job (default: the `quick` preset,
the issue-12 headline) with 2 workers on 2 cores, for the old and the new render method side by side
(``render.method = "mitsuba"`` and the default), against the bare render + capture in one process (the factory's
overhead); then shard write and read rates and loader throughput. The load average is printed and stored; on a
shared machine the wall-clock rates drop with it, so each row also has the CPU seconds per image (this process,
its threads and its finished worker processes) and ``cpu_bound_images_per_s`` = cores used / CPU seconds per
image, the rate the same work reaches on otherwise idle cores if it stays CPU-bound.

    .venv/bin/python bench/dataset.py [--preset quick] [--images N] [--one-worker]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import report

from marsopnav.datasets import ShardDataset
from marsopnav.datasets.jobspec import load_job
from marsopnav.datasets.runner import run_job
from marsopnav.datasets.sampling import episode_orbit, plan_sample
from marsopnav.datasets.shards import rows_to_table, write_shard

PAPER_IMAGES = 90_000


def cpu_s() -> float:
    """CPU seconds used so far by this process (all its threads) and its waited-for children."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def bare_render_s(spec, n: int) -> tuple[float, float]:
    """Wall and CPU seconds per image for render + capture alone, in this process, Dr.Jit on all cores."""
    from marsopnav.config import build_setup

    times, cpus = [], []
    orbits: dict = {}
    for sid in range(n):
        ep, idx = spec.locate(sid)
        if ep not in orbits:
            orbits[ep] = episode_orbit(spec, ep)
        plan = plan_sample(spec, ep, idx, orbits[ep])
        setup = build_setup(plan.config, spec.base_dir)
        t0, c0 = time.perf_counter(), cpu_s()
        res = setup.render()
        setup.capture(res, plan.noise_rng)
        if sid > 0:  # the first render compiles the kernel
            times.append(time.perf_counter() - t0)
            cpus.append(cpu_s() - c0)
    return float(np.median(times)), float(np.median(cpus))


def job_sets(images: int, per_ep: int, method: str | None) -> list[str]:
    sets = [
        f"job.episodes={max(1, images // per_ep)}",
        f"job.images_per_episode={per_ep}",
        "job.shard_size=12",
        "job.row_group_size=12",
    ]
    return sets + ([f'render.method="{method}"'] if method else [])


def factory_rows(preset: str, images: int, workers_list, method: str | None, work: Path, label: str) -> list[dict]:
    """Bare and factory rates for one render method (``None``: the preset's own setting)."""
    per_ep = 12
    spec = load_job(preset, job_sets(images, per_ep, method))
    # The smaller job must keep every worker busy too (a whole number of shards per worker), or the difference
    # between the two jobs would not be the steady-state rate of all workers.
    small = load_job(
        preset,
        job_sets(per_ep * max(workers_list) * max(1, images // (2 * per_ep * max(workers_list))), per_ep, method),
    )
    n = spec.job.n_samples
    bare, bare_cpu = bare_render_s(spec, min(n, 12))
    cores = os.cpu_count() or 1
    rows = [
        {
            "method": label,
            "stage": "bare render + capture (1 process, 2 threads)",
            "images": min(n, 12) - 1,
            "images_per_s": 1 / bare,
            "overhead_vs_bare": 0.0,
            "cpu_s_per_image": bare_cpu,
            "cpu_bound_images_per_s": cores / bare_cpu,
            "load_average_1min": os.getloadavg()[0],
        }
    ]
    for workers in workers_list:
        times, cpus = {}, {}
        for name, job in (("small", small), ("full", spec)):
            t0, c0 = time.perf_counter(), cpu_s()
            summary = run_job(
                job, work / f"{label}-w{workers}-{name}", workers=workers, progress=False, on_note=lambda m: None
            )
            times[name], cpus[name] = time.perf_counter() - t0, cpu_s() - c0
        rate = n / times["full"]
        # The marginal rate between the two job sizes leaves out the fixed start-up (spawn, imports, JIT).
        marginal = (n - small.job.n_samples) / (times["full"] - times["small"])
        # CPU seconds per image (workers included once they exit): what the job would cost on idle cores.
        cpu_full = cpus["full"] / n
        cpu_marginal = (cpus["full"] - cpus["small"]) / (n - small.job.n_samples)
        rows.append(
            {
                "method": label,
                "stage": f"factory, {workers} worker(s), incl. start-up",
                "images": n,
                "images_per_s": rate,
                "overhead_vs_bare": (1 / rate) / bare - 1.0,
                "complete": summary.complete,
                "cpu_s_per_image": cpu_full,
                "cpu_bound_images_per_s": min(workers, cores) / cpu_full,
                "load_average_1min": os.getloadavg()[0],
            }
        )
        rows.append(
            {
                "method": label,
                "stage": f"factory, {workers} worker(s), steady state",
                "images": n - small.job.n_samples,
                "images_per_s": marginal,
                "overhead_vs_bare": (1 / marginal) / bare - 1.0,
                "cpu_s_per_image": cpu_marginal,
                "cpu_bound_images_per_s": min(workers, cores) / cpu_marginal,
                "load_average_1min": os.getloadavg()[0],
            }
        )
        print(rows[-2:], flush=True)
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="quick", help="job preset (default quick)")
    ap.add_argument("--images", type=int, default=48, help="images per timed job (default 48)")
    ap.add_argument("--one-worker", action="store_true", help="also time 1 worker (new method)")
    args = ap.parse_args(argv)
    load_start = os.getloadavg()
    work = Path(tempfile.mkdtemp(prefix="marsopnav-bench-"))
    try:
        rows = factory_rows(args.preset, args.images, (2,), "mitsuba", work, "mitsuba (old)")
        rows += factory_rows(args.preset, args.images, (1, 2) if args.one_worker else (2,), None, work, "default (new)")
        ds_dir = work / "default (new)-w2-full"
        # Shard write rate: re-encode and write the rows of one shard.
        import pyarrow.parquet as pq

        table = pq.read_table(sorted(ds_dir.glob("shard-*.parquet"))[0])
        rows_list = table.to_pylist()
        md = {k.decode(): v.decode() for k, v in table.schema.metadata.items()}
        t0 = time.perf_counter()
        reps = 5
        for k in range(reps):
            entry = write_shard(work, 1000 + k, rows_to_table(rows_list, md), 12)
        w_s = (time.perf_counter() - t0) / (reps * len(rows_list))
        rows.append(
            {
                "stage": "shard write (rows -> Parquet, fsync, sha256)",
                "images": reps * len(rows_list),
                "images_per_s": 1 / w_s,
                "mb_per_s": entry["bytes"] / len(rows_list) / w_s / 1e6,
            }
        )
        ds = ShardDataset(ds_dir)
        t0 = time.perf_counter()
        for _ in range(3):
            for i in range(len(ds)):
                ds[i]
        r_s = (time.perf_counter() - t0) / (3 * len(ds))
        rows.append(
            {"stage": "loader: ShardDataset random access (1 core)", "images": 3 * len(ds), "images_per_s": 1 / r_s}
        )
        ds_seq = ShardDataset(ds_dir, cache_row_groups=64)
        t0 = time.perf_counter()
        for i in range(len(ds_seq)):
            ds_seq[i]
        seq = (time.perf_counter() - t0) / len(ds_seq)
        rows.append(
            {"stage": "loader: decode only, row groups cached (1 core)", "images": len(ds_seq), "images_per_s": 1 / seq}
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    two = {r["method"]: r["images_per_s"] for r in rows if r.get("stage") == "factory, 2 worker(s), steady state"}
    new = two["default (new)"]
    scale = {
        "paper_images": PAPER_IMAGES,
        "hours_here_2_workers": PAPER_IMAGES / new / 3600,
        "hours_here_2_workers_old_method": PAPER_IMAGES / two["mitsuba (old)"] / 3600,
        "speed_up_2_workers": new / two["mitsuba (old)"],
        "hours_on_ray_cluster_of_10_such_machines": PAPER_IMAGES / (10 * new) / 3600,
        "note": "the cluster figure assumes linear scaling (shards are independent) and shared storage",
    }
    load_end = os.getloadavg()
    print(scale)
    print(f"load average (1, 5, 15 min): start {load_start}, end {load_end} on {os.cpu_count()} cores")
    report(
        "dataset",
        f"{args.preset} at 512 x 512 (2 cores): old and new render method",
        [
            "method",
            "stage",
            "images",
            "images_per_s",
            "overhead_vs_bare",
            "cpu_s_per_image",
            "cpu_bound_images_per_s",
            "mb_per_s",
            "load_average_1min",
        ],
        rows,
        {"paper_scale": scale, "preset": args.preset, "load_average_start": load_start, "load_average_end": load_end},
    )


if __name__ == "__main__":
    main()
