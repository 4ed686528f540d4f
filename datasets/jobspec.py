"""Job specifications: a population of orbits, pointings, cameras and noise, in one TOML file.

A job file holds the base render-image configuration (its ``[scene]``, ``[camera]``, ``[render]``, ``[sensor]``
and ``[optics]`` tables, as ``marsopnav render-image`` reads them) and a ``[job]`` table:

.. code-block:: toml

    [job]
    seed = 6
    episodes = 40               # one dispersed orbit each
    images_per_episode = 100    # one image every cadence_s along it
    cadence_s = 60.0
    dynamics = "full"           # or "kepler"; unset: "full" when images_per_episode > 1
    shard_size = 32             # samples per Parquet file
    row_group_size = 16

    [job.orbit]                 # classical elements at the job epoch (scene.epoch_utc), drawn per episode
    a_km = {dist = "normal", mean = 18000.0, std = 1000.0}
    e = {dist = "uniform", low = 0.1, high = 0.5}
    ...

    [job.attitude]              # the camera points at Mars' centre, then is rotated by an off-pointing MRP
    off_pointing_mrp = {dist = "uniform", low = -0.01, high = 0.01}   # per image, each component
    star_tracker_sigma_deg = 2.7778e-4                               # attitude knowledge noise (1 arcsec)

    [job.dispersions]           # any render-config key, drawn per image
    "sensor.gaussian" = {dist = "uniform", low = 0.0, high = 3.0}

    [job.episode_dispersions]   # any render-config key, drawn per episode

Instead of ``episodes``, ``images_per_episode`` and ``[job.orbit]``, a ``[job.trajectory]`` (``file = "PATH"``, or a
``[job.trajectory.spice]`` table: :mod:`marsopnav.datasets.trajectory`) gives one image per row, its episodes and
times; sample ``k`` is row ``k``.

Rules, counted in the manifest and never silent: an orbit whose periapsis lies below
``min_periapsis_altitude_km`` above the equator or whose apoapsis lies beyond ``max_apoapsis_km`` (or that is not
bound) is redrawn, up to ``orbit_resample_limit`` times; an image with Mars out of the frame, in eclipse or
unlit is kept with ``valid = false``.

Randomness: every draw comes from ``numpy.random.SeedSequence(job.seed, spawn_key=...)`` keyed by
(episode, attempt) for orbits, by the episode for per-episode dispersions and by (episode, image index) for images,
so a job's samples are the same whatever
the number of workers, the order of completion or a resume.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import Field, PrivateAttr, ValidationError, field_validator, model_validator

from marsopnav.renderer.config_load import (
    RENDER_TABLES,
    apply_overrides,
    format_validation_error,
    merge_tables,
    read_toml,
    set_key,
)
from marsopnav.renderer.config_schema import CameraConfig, ConfigError, SceneConfig, Strict
from marsopnav.renderer.variants import VariantUnavailable, resolve_variant

from .distributions import Distribution, as_distribution_input
from .sampling import check_job
from .shards import SCHEMA_VERSION
from .trajectory import Loaded, TrajectorySpec, load_trajectory

__all__ = ["SCHEMA_VERSION", "RENDER_TABLES", "JobSpec", "JobTable", "load_job", "preset_names"]
ORBIT_KEYS = ("a_km", "e", "i_deg", "raan_deg", "argp_deg", "true_anomaly_deg")
_Strict = Strict


class OrbitDispersion(_Strict):
    """Distributions of the classical elements (frame N, at the job epoch), drawn once per episode."""

    a_km: Distribution
    e: Distribution
    i_deg: Distribution
    raan_deg: Distribution
    argp_deg: Distribution
    true_anomaly_deg: Distribution

    @field_validator(*ORBIT_KEYS, mode="before")
    @classmethod
    def _bare(cls, v):
        return as_distribution_input(v)

    @field_validator(*ORBIT_KEYS)
    @classmethod
    def _numbers(cls, v, info):
        for x in v.support():
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise ValueError(f"job.orbit.{info.field_name} draws {x!r}: expected a number")
        return v

    @field_validator("e")
    @classmethod
    def _bound_orbits(cls, v):
        # Orbits outside the periapsis and apoapsis limits are redrawn (documented); these can never be bound.
        lo, hi = v.bounds()
        if hi is not None and hi >= 1.0:
            raise ValueError(f"reaches e = {hi} >= 1: the orbits would not be bound to Mars")
        if lo is not None and lo < 0.0:
            raise ValueError(f"reaches e = {lo} < 0")
        return v

    @field_validator("a_km")
    @classmethod
    def _positive_a(cls, v):
        _, hi = v.bounds()
        if hi is not None and hi <= 0:
            raise ValueError("semi-major axes must be positive")
        return v


class AttitudeSpec(_Strict):
    """Pointing: Mars-centre tracking with a dispersed off-pointing and star-tracker knowledge noise."""

    off_pointing_mrp: Distribution = Field(
        default_factory=lambda: {"dist": "fixed", "value": 0.0}, validate_default=True
    )
    star_tracker_sigma_deg: float = Field(default=1.0 / 3600.0, ge=0.0)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    @field_validator("off_pointing_mrp", mode="before")
    @classmethod
    def _bare(cls, v):
        return as_distribution_input(v)

    @field_validator("off_pointing_mrp")
    @classmethod
    def _vector(cls, v):
        if v.dist == "fixed" and isinstance(v.value, list) and len(v.value) != 3:
            raise ValueError("a fixed off-pointing MRP is one number (each component) or three")
        return v

    @field_validator("up")
    @classmethod
    def _up(cls, v):
        if not any(v):
            raise ValueError("the up direction must be non-zero")
        return v


class JobTable(_Strict):
    """The ``[job]`` table."""

    name: str = "job"
    description: str = ""
    seed: int = Field(default=0, ge=0, lt=1 << 63)
    episodes: int | None = Field(default=None, ge=1, le=10_000_000)
    images_per_episode: int | None = Field(default=None, ge=1, le=10_000_000)
    cadence_s: float = Field(default=60.0, gt=0.0)
    #: Truth motion along an episode: ``kepler`` (two-body) or ``full`` (integrated: J2, Sun, Earth, Jupiter;
    #: :mod:`marsopnav.scenes.dynamics`). Unset: ``full`` for episodes of several images, else ``kepler``.
    dynamics: Literal["kepler", "full"] | None = None
    shard_size: int = Field(default=32, ge=1, le=100_000)
    row_group_size: int = Field(default=16, ge=1, le=100_000)
    store_electrons: bool = False
    orbit_resample_limit: int = Field(default=100, ge=0)
    min_periapsis_altitude_km: float = Field(default=100.0, ge=0.0)
    max_apoapsis_km: float = Field(default=500_000.0, gt=0.0)
    orbit: OrbitDispersion | None = None
    trajectory: TrajectorySpec | None = None
    attitude: AttitudeSpec = Field(default_factory=AttitudeSpec)
    dispersions: dict[str, Distribution] = Field(default_factory=dict)
    episode_dispersions: dict[str, Distribution] = Field(default_factory=dict)
    #: A trajectory job's row count (set by :class:`JobSpec` once it has read the trajectory).
    _trajectory_rows: int | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _orbits_or_trajectory(self):
        given = [k for k in ("episodes", "images_per_episode", "orbit", "dynamics") if getattr(self, k) is not None]
        if self.trajectory is not None and given:
            raise ValueError(
                f"job.{given[0]}: a [job.trajectory] gives the images (its rows, episodes and states); "
                "remove job.episodes, job.images_per_episode, job.dynamics and [job.orbit]"
            )
        if self.trajectory is None:
            missing = [k for k in ("episodes", "images_per_episode", "orbit") if getattr(self, k) is None]
            if missing:
                raise ValueError(
                    f"job.{missing[0]} is missing: a job needs episodes, images_per_episode and "
                    "[job.orbit], or a [job.trajectory]"
                )
        return self

    @field_validator("dispersions", "episode_dispersions", mode="before")
    @classmethod
    def _bare(cls, v):
        return {k: as_distribution_input(x) for k, x in (v or {}).items()}

    @model_validator(mode="after")
    def _keys(self):
        for table in ("dispersions", "episode_dispersions"):
            for key in getattr(self, table):
                head = key.split(".")[0]
                if head not in RENDER_TABLES:
                    raise ValueError(
                        f"job.{table} key {key!r} must start with one of {', '.join(RENDER_TABLES)} "
                        "(a render-config key)"
                    )
                if (
                    key.split(".")[1]
                    in ("position_km", "attitude_mrp", "attitude_quaternion", "orbit", "look_at_km", "up")
                    and head == "camera"
                ):
                    raise ValueError(f"job.{table} key {key!r}: the camera pose comes from job.orbit and job.attitude")
                if key in ("render.seed", "scene.epoch_utc"):
                    raise ValueError(f"job.{table} key {key!r} is set per sample by the job (seed stream, cadence)")
        return self

    @property
    def resolved_dynamics(self) -> str:
        """``dynamics``, or its default: ``full`` when an episode holds several images, else ``kepler``."""
        if self.dynamics is not None:
            return self.dynamics
        return "full" if (self.images_per_episode or 1) > 1 else "kepler"

    @property
    def n_samples(self) -> int:
        if self.trajectory is not None:
            return self._trajectory_rows
        return self.episodes * self.images_per_episode

    @property
    def n_shards(self) -> int:
        return -(-self.n_samples // self.shard_size)


class JobSpec:
    """A validated job: the ``[job]`` table and the base render config (a raw dict, validated per sample)."""

    def __init__(self, job: JobTable, base: dict, source: str, base_dir: Path):
        self.job = job
        self.base = base
        self.source = source
        self.base_dir = base_dir
        self._rows: dict[tuple[int, int], int] = {}
        if job.trajectory is not None:
            self._attach_trajectory()

    def _attach_trajectory(self) -> None:
        """Read ``[job.trajectory]``: pin its content (``sha256``), count its rows, and take the camera keys its
        source sets (a SPICE IK's pixel counts and field of view; the pixel pitch stays the config's)."""
        loaded = self.trajectory()
        traj = loaded.trajectory
        if self.job.trajectory.sha256 is None:
            self.job.trajectory = self.job.trajectory.model_copy(update={"sha256": traj.sha256()})
        self.job._trajectory_rows = len(traj)
        self._rows = {(int(e), int(i)): row for row, (e, i) in enumerate(zip(traj.episode, traj.index))}
        if loaded.camera:
            cam = self._base_table(CameraConfig, "camera")
            pitch_mm = cam.sensor_size_mm[0] / cam.resolution_px[0]
            width, height = loaded.camera["resolution_px"]
            for key, value in (
                ("resolution_px", [width, height]),
                ("sensor_size_mm", [pitch_mm * width, pitch_mm * height]),
                ("fov_deg", loaded.camera["fov_deg"]),
            ):
                set_key(self.base, f"camera.{key}", value, f"{traj.source} (IK)")

    def _base_table(self, model, table: str):
        try:
            return model.model_validate(self.base.get(table, {}))
        except ValidationError as exc:
            raise ConfigError(format_validation_error(exc, self.source, prefix=(table,))) from None

    def trajectory(self) -> Loaded:
        """The job's trajectory (``[job.trajectory]``), read once per process."""
        scene = self._base_table(SceneConfig, "scene")
        return load_trajectory(self.job.trajectory, self.base_dir, scene.epoch_utc, scene.radii_km, scene.ephemeris)

    def locate(self, sample_id: int) -> tuple[int, int]:
        """``(episode, index)`` of a sample: consecutive images of equal episodes, or the trajectory's row."""
        if self.job.trajectory is None:
            return divmod(sample_id, self.job.images_per_episode)
        traj = self.trajectory().trajectory
        return int(traj.episode[sample_id]), int(traj.index[sample_id])

    def row_of(self, episode: int, index: int) -> int:
        """The trajectory row (= sample id) of image ``index`` of ``episode``."""
        try:
            return self._rows[(episode, index)]
        except KeyError:
            raise ConfigError(f"{self.source}: the trajectory has no image {index} in episode {episode}") from None

    def describe(self) -> str:
        """How the job's images are laid out, in words."""
        j = self.job
        if j.trajectory is None:
            return f"{j.episodes} episodes x {j.images_per_episode} images"
        traj = self.trajectory().trajectory
        return f"trajectory {traj.source}, {len(traj.episodes)} episode(s)"

    def to_dict(self) -> dict:
        """Canonical JSON-ready form: what goes into the manifest and the Parquet metadata."""
        return {"job": self.job.model_dump(mode="json"), "base": self.base}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))

    @property
    def fingerprint(self) -> str:
        """sha256 of the canonical job: equal fingerprints render equal datasets."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()

    @classmethod
    def from_dict(cls, data: dict, source: str = "job", base_dir: Path | None = None) -> JobSpec:
        data = dict(data)
        if "job" not in data:
            raise ConfigError(f"{source}: no [job] table; a job file needs [job] with episodes and images_per_episode")
        job_data = data.pop("job")
        unknown = sorted(set(data) - set(RENDER_TABLES) - {"base"})
        if unknown:
            raise ConfigError(
                f"{source}: unknown table(s) {', '.join(unknown)}; expected [job] and {', '.join(RENDER_TABLES)}"
            )
        try:
            job = JobTable.model_validate(job_data)
        except ValidationError as exc:
            raise ConfigError(format_validation_error(exc, source, prefix=("job",))) from None
        base = {k: v for k, v in data.items() if k in RENDER_TABLES}
        spec = cls(job, base, source, base_dir or Path.cwd())
        check_job(spec)
        return spec

    @classmethod
    def from_json(cls, text: str, base_dir: Path | None = None) -> JobSpec:
        d = json.loads(text)
        return cls(JobTable.model_validate(d["job"]), d["base"], "job", base_dir or Path.cwd())


def preset_names() -> list[str]:
    """Job presets shipped with the project."""
    return sorted(
        p.name.removesuffix(".toml")
        for p in resources.files("marsopnav.datasets.presets").iterdir()
        if p.name.endswith(".toml")
    )


def load_job(name_or_path, overrides=None, base_dir: Path | None = None) -> JobSpec:
    """A job from a preset name, a TOML path or an already-parsed dict (its relative paths resolve against
    ``base_dir``, default the working directory), with overrides: ``--set`` strings (``job.episodes=2``) or a
    mapping of Python values (:func:`marsopnav.renderer.config_load.apply_overrides`)."""
    if isinstance(name_or_path, dict):
        data, source = json.loads(json.dumps(name_or_path)), "job"  # a deep copy: the caller's dict stays as given
        base_dir = Path(base_dir).resolve() if base_dir is not None else Path.cwd()
        return _finish_job(data, source, base_dir, overrides)
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        data = read_toml(path)
        source, base_dir = str(path), path.resolve().parent
    elif name_or_path in preset_names():
        text = resources.files("marsopnav.datasets.presets").joinpath(f"{name_or_path}.toml").read_text()
        data, source, base_dir = tomllib.loads(text), f"preset {name_or_path}", Path.cwd()
    else:
        raise ConfigError(f"{name_or_path!r} is neither a job file nor a preset; presets: {', '.join(preset_names())}")
    return _finish_job(data, source, base_dir, overrides)


def _finish_job(data: dict, source: str, base_dir: Path, overrides) -> JobSpec:
    data = _resolve_base(data, base_dir)
    data = apply_overrides(data, overrides or [])
    # Resolve "auto" here, once: every worker (and every resume) then renders with the same variant, and the
    # variant is part of the job's fingerprint.
    render = data.setdefault("render", {})
    try:
        render["variant"] = resolve_variant(render.get("variant", "auto"))
    except VariantUnavailable as exc:
        raise ConfigError(str(exc)) from None
    return JobSpec.from_dict(data, source, base_dir)


def _resolve_base(data: dict, base_dir: Path) -> dict:
    """``base = "render.toml"`` pulls the render tables from another file; the job file's keys win, merged key by
    key (exclusive pairs such as ``fov_deg``/``focal_length_mm`` swap as with ``--set``). Relative paths inside
    the base file resolve against the job file's directory."""
    if "base" not in data:
        return data
    ref = Path(data.pop("base"))
    base = read_toml(ref if ref.is_absolute() else base_dir / ref)
    return merge_tables(base, data)
