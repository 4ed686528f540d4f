"""Image sequences from a factory dataset: the frames of each episode with what the spacecraft knows and the truth.

Known on board: the image, the camera intrinsics, the time, the star tracker's attitude (``attitude_mrp_estimated``,
inertial -> camera), and from the epoch the Sun's direction (the scene's ephemeris) and Mars' IAU orientation.
Truth (for scoring only): ``position_km``, ``velocity_km_per_s``, ``attitude_mrp`` and the CAD circle labels.
Frames: :mod:`marsopnav.scenes.frames`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from marsopnav.datasets.shards import ShardError, dataset_shards, read_manifest
from marsopnav.scenes.ephemeris import parse_utc, sun_direction_and_distance
from marsopnav.scenes.errors import UserInputError
from marsopnav.scenes.frames import dcm_from_mrp
from marsopnav.scenes.orientation import dcm_body_from_inertial

from .measurement import CameraModel

COLUMNS = (
    "sample_id",
    "episode",
    "index",
    "time_s",
    "epoch_utc",
    "image",
    "image_shape",
    "image_dtype",
    "position_km",
    "velocity_km_per_s",
    "attitude_mrp",
    "attitude_mrp_estimated",
    "valid",
    "center_x_px",
    "center_y_px",
    "radius_px",
    "fx_px",
    "fy_px",
    "cx_px",
    "cy_px",
    "width_px",
    "height_px",
)


class SequenceError(UserInputError):
    """A directory that holds no image sequences nav-eval can filter."""


@dataclass
class Frame:
    """One image of a sequence, what is known on board and the truth (frame N, km, km/s, px)."""

    sample_id: int
    episode: int
    index: int
    time_s: float
    epoch_utc: str
    image: np.ndarray
    camera: CameraModel
    dcm_cn_estimated: np.ndarray
    dcm_cn_true: np.ndarray
    dcm_bn: np.ndarray
    sun_direction_inertial: np.ndarray
    r_true_km: np.ndarray
    v_true_km_per_s: np.ndarray
    valid: bool
    circle_true_px: np.ndarray


def dataset_job(directory: Path) -> dict:
    """The job of a dataset directory (its manifest), or :class:`SequenceError` naming what is wrong."""
    d = Path(directory)
    if not d.is_dir():
        raise SequenceError(f"{d}: no such directory")
    try:
        manifest = read_manifest(d)
    except ShardError as exc:
        raise SequenceError(str(exc)) from None
    if manifest is None:
        raise SequenceError(f"{d} is not a marsopnav dataset (no manifest.json)")
    job = manifest.get("job", {})
    job = json.loads(job) if isinstance(job, str) else job
    return job.get("job", job)


def check_sequences(directory: Path) -> dict:
    """The job table, after checking the dataset holds episodes of more than one image and at least one shard.

    A trajectory job (``[job.trajectory]``) has no ``images_per_episode``: its episodes are the rows' ``episode``
    column, of any length, so the check is left to the frames (:func:`check_episode_start`)."""
    job = dataset_job(directory)
    per_episode = int(job.get("images_per_episode") or 0)
    if job.get("trajectory") is None and per_episode < 2:
        raise SequenceError(
            f"{directory}: images_per_episode = {per_episode}; nav-eval needs sequences (episodes of "
            "more than one image, e.g. the paper-reference preset)"
        )
    dataset_shards(Path(directory))  # a missing or unlisted shard is named here (ShardError, exit 1)
    return job


def check_episode_start(frame: Frame, n_images: int) -> None:
    """Refuse an episode the filter cannot start: a single image, or no truth velocity (a trajectory file without
    ``velocity_km_per_s``), from which the initial state and the velocity errors are taken."""
    if n_images < 2:
        raise SequenceError(
            f"episode {frame.episode} has {n_images} image; nav-eval needs sequences (episodes of more than one image)"
        )
    if not np.all(np.isfinite(frame.v_true_km_per_s)):
        raise SequenceError(
            f"episode {frame.episode} (sample {frame.sample_id}) has no truth velocity: give velocity_km_per_s in "
            "the trajectory file, from which nav-eval starts the filter and measures velocity errors"
        )


def _frame(row: dict, image: np.ndarray) -> Frame:
    cam = CameraModel(
        row["fx_px"], row["fy_px"], row["cx_px"], row["cy_px"], int(row["width_px"]), int(row["height_px"])
    )
    epoch = parse_utc(row["epoch_utc"])
    sun, _ = sun_direction_and_distance(epoch)
    return Frame(
        sample_id=int(row["sample_id"]),
        episode=int(row["episode"]),
        index=int(row["index"]),
        time_s=float(row["time_s"]),
        epoch_utc=row["epoch_utc"],
        image=image,
        camera=cam,
        dcm_cn_estimated=dcm_from_mrp(row["attitude_mrp_estimated"]),
        dcm_cn_true=dcm_from_mrp(row["attitude_mrp"]),
        dcm_bn=dcm_body_from_inertial(epoch.days_tdb_since_j2000),
        sun_direction_inertial=sun,
        r_true_km=np.asarray(row["position_km"], dtype=float),
        v_true_km_per_s=np.asarray(row["velocity_km_per_s"]),
        valid=bool(row["valid"]),
        circle_true_px=np.array([row["center_x_px"], row["center_y_px"], row["radius_px"]], dtype=float),
    )


def dataset_sensor(directory: Path) -> tuple[str, str | None]:
    """The ``sensor_mode`` and ``sensor`` (JSON; None when the shards have no such column, as without a sensor)
    columns of the dataset's first sample (one job, one sensor)."""
    for reader in dataset_shards(Path(directory)).readers():
        columns = [c for c in ("sensor_mode", "sensor") if c in reader.schema().names]
        row = reader.read(0, columns=columns).slice(0, 1).to_pylist()
        if row:
            return str(row[0].get("sensor_mode", "none")), row[0].get("sensor")
    raise SequenceError(f"{directory}: no samples")


def count_frames(directory: Path) -> int:
    """Number of samples in the dataset's shards (as the manifest lists them)."""
    return sum(reader.num_rows for reader in dataset_shards(Path(directory)).readers())


def iter_frames(directory: Path, limit: int | None = None):
    """Frames in sample order, decoded one row group at a time with page checksums verified (``limit``: stop after
    that many). A missing, corrupt or foreign shard raises ``ShardError`` naming the file and the samples."""
    seen = 0
    for reader in dataset_shards(Path(directory)).readers():
        missing = sorted(set(COLUMNS) - set(reader.schema().names))
        if missing:
            raise SequenceError(f"{reader.path}: lacks the columns {', '.join(missing)} that nav-eval needs")
        for group in range(reader.num_row_groups):
            for row in reader.read(group, columns=list(COLUMNS)).to_pylist():
                if limit is not None and seen >= limit:
                    return
                seen += 1
                yield _frame(row, reader.decode(row))


#: Camera intrinsics that a calibration set must share with the evaluated sequence (px).
SETUP_INTRINSICS = ("fx_px", "fy_px", "cx_px", "cy_px", "width_px", "height_px")


def dataset_setup(directory: Path) -> dict:
    """What a calibration set must share with the sequence it calibrates: the sensor (``sensor_mode``, the
    sensor's ``bit_depth`` when it records one, the stored ``image_dtype``), the camera intrinsics of the first
    sample (:data:`SETUP_INTRINSICS`, px) and the cadence (s: the job's ``cadence_s``; a trajectory job has none,
    so the median step between consecutive images of one episode)."""
    d = Path(directory)
    job = dataset_job(d)
    mode, sensor = dataset_sensor(d)
    sensor = json.loads(sensor) if isinstance(sensor, str) else (sensor or {})
    setup = {"sensor_mode": mode, "bit_depth": sensor.get("bit_depth")}
    episodes, times = [], []
    for reader in dataset_shards(d).readers():  # each reader is open only inside the loop
        if "image_dtype" not in setup:
            setup.update(reader.read(0, columns=["image_dtype", *SETUP_INTRINSICS]).slice(0, 1).to_pylist()[0])
        if job.get("cadence_s") is not None:
            return {**setup, "cadence_s": float(job["cadence_s"])}
        for group in range(reader.num_row_groups):
            cols = reader.read(group, columns=["episode", "time_s"])
            episodes += cols.column("episode").to_pylist()
            times += cols.column("time_s").to_pylist()
    return {**setup, "cadence_s": median_cadence_s(episodes, times)}


def median_cadence_s(episodes, times_s) -> float | None:
    """The median step (s) between consecutive images of one episode, in sample order; None when no episode
    holds two images."""
    steps = np.diff(np.asarray(times_s, dtype=float))[np.diff(np.asarray(episodes)) == 0]
    return float(np.median(steps)) if steps.size else None


def setup_difference(a: dict, b: dict) -> str | None:
    """The first key of :func:`dataset_setup` on which two datasets differ, ``"key: a vs b"`` (numbers compared to
    a relative 1e-9: the same camera written twice may differ in the last bit), or None."""
    for key in [*a, *(k for k in b if k not in a)]:
        va, vb = a.get(key), b.get(key)
        if isinstance(va, (int, float)) and isinstance(vb, (int, float)):
            if np.isclose(float(va), float(vb), rtol=1e-9, atol=0.0):
                continue
        elif va == vb:
            continue
        return f"{key}: {va!r} vs {vb!r}"
    return None


def check_calibration_setup(directories, evaluated: Path | None = None) -> None:
    """Refuse calibration sets that do not share one sensor, camera and cadence with each other and with the
    ``evaluated`` sequence (:func:`dataset_setup`): an error model fitted on a CMOS set says nothing about a
    Basilisk 8-bit sequence. :class:`SequenceError` (exit 2) names both directories and the differing key."""
    dirs = ([Path(evaluated)] if evaluated is not None else []) + [Path(d) for d in directories]
    setups = [dataset_setup(d) for d in dirs]
    for d, s in zip(dirs[1:], setups[1:]):
        diff = setup_difference(setups[0], s)
        if diff:
            role = "the evaluated sequence" if evaluated is not None else "calibration set"
            raise SequenceError(
                f"calibration set {d} and {role} {dirs[0]} differ in {diff}; a calibration set must share the "
                "sensor, the camera intrinsics and the cadence of the sequence it calibrates"
            )


def calibration_frames(directories, evaluated: Path | None = None) -> list[Frame]:
    """The frames of one or several calibration datasets (sequences of other orbits, known truth), pooled: each
    dataset's episodes are renumbered after the previous dataset's so that no two arcs share an episode number
    (the error-model fit pairs frames of one episode only). The sets are checked against each other and against
    the ``evaluated`` sequence first (:func:`check_calibration_setup`)."""
    directories = [Path(d) for d in directories]
    check_calibration_setup(directories, evaluated)
    frames: list[Frame] = []
    for directory in directories:
        first = 1 + max((f.episode for f in frames), default=-1)
        for f in iter_frames(Path(directory)):
            f.episode += first
            frames.append(f)
    return frames
