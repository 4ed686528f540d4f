"""The worker function: render every sample of one shard and write the shard. Used by both engines.

A worker is a fresh process (spawn, or a Ray worker): Dr.Jit's thread count is set once per process
(:func:`init_process`), and the Mitsuba scene is cached between samples with the same static settings.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from marsopnav.renderer.setup import build_setup

from . import codec
from .jobspec import JobSpec
from .sampling import episode_orbit, plan_sample, sample_ids_of_shard
from .shards import dataset_metadata, invalid_reason, rows_to_table, write_shard

_STATE: dict = {"progress": None, "spec": None}


def init_process(threads: int | None, progress_queue=None, ignore_sigint: bool = False) -> None:
    """Per-process set-up: Dr.Jit's thread count (it ignores OMP_NUM_THREADS), the progress queue and, in a local
    pool, Ctrl-C left to the driver (which stops the pool and says how to resume) instead of a traceback per worker."""
    import signal

    import drjit as dr

    if ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    if threads:
        dr.set_thread_count(int(threads))
    _STATE["progress"] = progress_queue


def _spec(job_json: str, base_dir: str) -> JobSpec:
    cached = _STATE.get("spec")
    if cached is not None and cached[0] == job_json:
        return cached[1]
    spec = JobSpec.from_json(job_json, Path(base_dir))
    _STATE["spec"] = (job_json, spec)
    return spec


def sample_row(spec: JobSpec, plan, store_electrons: bool) -> dict:
    """Render and capture one planned sample; its shard row (labels, calibration, drawn parameters, image)."""
    setup = build_setup(plan.config, spec.base_dir)  # the config carries the sample's render seed
    result = setup.render()
    shot = setup.capture(result, plan.noise_rng)
    lab = result.labels.to_dict()
    intr = setup.intrinsics
    row = {
        "sample_id": plan.sample_id,
        "episode": plan.episode,
        "index": plan.index,
        "time_s": plan.time_s,
        "epoch_utc": plan.config.scene.epoch_utc,
        "image": codec.encode(shot.image),
        "image_shape": list(shot.image.shape),
        "image_dtype": shot.image.dtype.name,
        "electrons": codec.encode(result.electrons_per_s) if store_electrons else None,
        "electrons_shape": list(result.electrons_per_s.shape) if store_electrons else None,
        "electrons_dtype": "float32" if store_electrons else None,
    }
    row.update({k: v for k, v in lab.items()})
    row["conic_px"] = np.asarray(lab["conic_px"]).ravel().tolist()
    row["dcm_cn"] = np.asarray(lab["dcm_cn"]).ravel().tolist()
    row.update(
        {
            "velocity_km_per_s": plan.velocity_km_per_s.tolist(),
            "attitude_mrp_estimated": plan.attitude_mrp_estimated.tolist(),
            "off_pointing_mrp": plan.off_pointing_mrp.tolist(),
            "orbit_attempts": plan.orbit.attempts,
            **{f"orbit_{k}": float(v) for k, v in vars(plan.orbit.elements).items()},
            "fx_px": intr.fx_px,
            "fy_px": intr.fy_px,
            "cx_px": intr.cx_px,
            "cy_px": intr.cy_px,
            "width_px": intr.width_px,
            "height_px": intr.height_px,
            "pixel_pitch_mm": intr.pixel_pitch_mm,
            "focal_length_mm": intr.focal_length_mm,
            "aperture_area_m2": setup.aperture_area_m2,
            "spectral_response": plan.config.camera.spectral_response,
            "render_seed": plan.render_seed,
            "mitsuba_variant": result.variant,
            "render_method": setup.inputs.spec.method,  # render.method resolved ("auto" -> "convex" or "mitsuba")
        }
    )
    row.update(shot.columns)
    for key, value in plan.drawn.items():
        row[f"drawn.{key}"] = value
    return row


def shard_stats(rows: list[dict]) -> dict:
    """Counts the manifest keeps per shard (the same function serves resumed shards read back from disk)."""
    reasons = [invalid_reason(r) for r in rows]
    return {
        "rendered": len(rows),
        "valid": int(sum(x is None for x in reasons)),
        "invalid": int(sum(x is not None for x in reasons)),
        "in_shadow": int(sum(x == "in shadow" for x in reasons)),
        "out_of_frame": int(sum(x == "Mars out of frame" for x in reasons)),
        "unlit": int(sum(x == "unlit" for x in reasons)),
        "orbit_attempts": {str(r["episode"]): int(r["orbit_attempts"]) for r in rows},
    }


def render_shard(job_json: str, base_dir: str, shard: int, out_dir: str) -> dict:
    """Render shard ``shard`` of the job into ``out_dir``; returns its manifest entry."""
    spec = _spec(job_json, base_dir)
    j = spec.job
    t0 = time.perf_counter()
    rows = []
    orbits: dict[int, object] = {}
    queue = _STATE.get("progress")
    for sid in sample_ids_of_shard(spec, shard):
        episode, index = spec.locate(sid)
        if j.trajectory is None and episode not in orbits:
            orbits[episode] = episode_orbit(spec, episode)
        rows.append(sample_row(spec, plan_sample(spec, episode, index, orbits.get(episode)), j.store_electrons))
        if queue is not None:
            queue.put(1)
    table = rows_to_table(rows, dataset_metadata(job_json, spec.fingerprint))
    entry = write_shard(Path(out_dir), shard, table, j.row_group_size)
    entry["stats"] = dict(shard_stats(rows), render_s=time.perf_counter() - t0)
    return entry


def render_shard_task(args: tuple) -> dict:
    """``multiprocessing`` entry point (a picklable wrapper)."""
    return render_shard(*args)
