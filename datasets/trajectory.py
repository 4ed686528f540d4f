"""Trajectories from outside the factory: one row per image, from a Parquet or CSV file or SPICE kernels.

A trajectory replaces the job's Keplerian orbits: each row gives the camera's position (and optionally its velocity
and attitude) at one instant, and one image is rendered there. Frames and conventions are those of
:mod:`marsopnav.scenes.frames`: frame N is ICRF/J2000 with its origin at Mars' centre, km and km/s; the attitude is
inertial -> camera (``dcm_CN``: Basilisk's ``sigma_CN``), camera +z along the boresight, +x right, +y down.

Columns (Parquet holds a vector as one list column or as its components; CSV as its components):

=================  ==========================================  ===============================================
quantity           Parquet                                     CSV
=================  ==========================================  ===============================================
time (one of)      ``epoch_utc`` (ISO 8601 string or a         ``epoch_utc`` (ISO 8601), or ``time_s``
                   timestamp), or ``time_s`` (float)           (s after ``scene.epoch_utc``)
position           ``position_km`` (3)                         ``x_km, y_km, z_km``
velocity (opt.)    ``velocity_km_per_s`` (3)                   ``vx_km_per_s, vy_km_per_s, vz_km_per_s``
attitude (opt.)    ``q_cn`` (4, scalar first) or ``mrp_cn``    ``q_cn_0 .. q_cn_3`` or ``mrp_cn_1 .. mrp_cn_3``
episode (opt.)     ``episode`` (integer >= 0)                  ``episode``
=================  ==========================================  ===============================================

Without an attitude the job's pointing applies; without an ``episode`` column the file is one episode. Rows keep
their order and gaps; within an episode the times must increase. Rows count from 0 (the sample id of the image
rendered there); CSV messages give the line too. Every error names the file, the row and the column
(:class:`TrajectoryError`, exit status 2).

Time arithmetic between ``epoch_utc`` and ``time_s`` is civil (:func:`marsopnav.scenes.ephemeris.utc_plus_seconds`),
as the job's cadence is.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import erfa
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from marsopnav.scenes.constants import MARS_RADII_KM
from marsopnav.scenes.ephemeris import (
    EphemerisError,
    parse_utc,
    sun_direction_and_distance,
    utc_datetime,
    utc_plus_seconds,
)
from marsopnav.scenes.errors import UserInputError
from marsopnav.scenes.frames import dcm_from_mrp, mrp_from_dcm, mrp_from_quaternion

from .spice import SpiceSpec

#: Vector quantities and their component columns (CSV, or flat Parquet).
VECTOR_COLUMNS: dict[str, tuple[str, ...]] = {
    "position_km": ("x_km", "y_km", "z_km"),
    "velocity_km_per_s": ("vx_km_per_s", "vy_km_per_s", "vz_km_per_s"),
    "q_cn": ("q_cn_0", "q_cn_1", "q_cn_2", "q_cn_3"),
    "mrp_cn": ("mrp_cn_1", "mrp_cn_2", "mrp_cn_3"),
}
SCALAR_COLUMNS = ("epoch_utc", "time_s", "episode")
#: A unit quaternion read back from float32 or six-decimal text has a norm within about 1e-6 of 1; 1e-5 accepts
#: that rounding and still rejects an unnormalized set or angles written in degrees.
QUATERNION_NORM_TOLERANCE = 1e-5
FORMATS = (".parquet", ".csv")


class TrajectoryError(UserInputError):
    """A trajectory that cannot be used; the message names the file (or table), row and column."""


@dataclass(frozen=True)
class Trajectory:
    """A validated trajectory, ``N`` rows.

    ``episode`` ``(N,)`` int; ``index`` ``(N,)`` int, the row's position within its episode; ``time_s`` ``(N,)``,
    civil seconds after ``reference_epoch_utc`` (the job's ``scene.epoch_utc``); ``epoch_utc`` the rows' ISO UTC
    instants; ``position_km`` ``(N, 3)`` and ``velocity_km_per_s`` ``(N, 3)`` or None, frame N; ``attitude_mrp``
    ``(N, 3)`` (``sigma_CN``, short rotation) or None.
    """

    source: str
    reference_epoch_utc: str
    episode: np.ndarray
    index: np.ndarray
    time_s: np.ndarray
    epoch_utc: tuple[str, ...]
    position_km: np.ndarray
    velocity_km_per_s: np.ndarray | None
    attitude_mrp: np.ndarray | None

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def episodes(self) -> list[int]:
        """Episode numbers in order of first appearance."""
        return list(dict.fromkeys(int(e) for e in self.episode))

    def sha256(self) -> str:
        """Fingerprint of the content (not of the file's bytes): equal fingerprints render equal datasets."""
        h = hashlib.sha256()
        for a in (self.episode, self.time_s, self.position_km, self.velocity_km_per_s, self.attitude_mrp):
            h.update(b"-" if a is None else np.ascontiguousarray(a, dtype=float).tobytes())
        h.update(json.dumps([self.reference_epoch_utc, *self.epoch_utc]).encode())
        return h.hexdigest()


# ---------------------------------------------------------------------------------------------------------------
# Reading raw columns


@dataclass
class _Raw:
    """Columns as read: ``float`` arrays ``(N,)`` or ``(N, k)`` for numbers, lists of strings for text."""

    source: str
    n_rows: int
    columns: dict
    lines: list[int] | None = None  # CSV: the file line of each row

    def where(self, row: int, column: str) -> str:
        line = f" (line {self.lines[row]})" if self.lines is not None else ""
        return f"{self.source}: row {row}{line}, column {column}"


def _read_parquet(path: Path) -> _Raw:
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise TrajectoryError(f"{path}: not a readable Parquet file ({exc})") from None
    raw = _Raw(str(path), table.num_rows, {})
    for name in table.column_names:
        col = table.column(name).combine_chunks()
        nulls = np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))
        if len(nulls):
            raise TrajectoryError(f"{raw.where(int(nulls[0]), name)}: empty (null)")
        kind = col.type
        if pa.types.is_list(kind) or pa.types.is_large_list(kind) or pa.types.is_fixed_size_list(kind):
            lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False)
            width = int(lengths[0]) if len(lengths) else 0
            bad = np.flatnonzero(lengths != width)
            if len(bad):
                raise TrajectoryError(
                    f"{raw.where(int(bad[0]), name)}: {int(lengths[bad[0]])} values, the rows above have {width}"
                )
            flat = pc.list_flatten(col)
            if not (pa.types.is_integer(flat.type) or pa.types.is_floating(flat.type)):
                raise TrajectoryError(f"{path}: column {name} holds {flat.type}, expected numbers")
            raw.columns[name] = flat.to_numpy(zero_copy_only=False).astype(float).reshape(raw.n_rows, width)
        elif pa.types.is_timestamp(kind):
            raw.columns[name] = [t.isoformat() for t in col.to_pylist()]
        elif pa.types.is_string(kind) or pa.types.is_large_string(kind):
            raw.columns[name] = col.to_pylist()
        elif pa.types.is_integer(kind) or pa.types.is_floating(kind):
            raw.columns[name] = col.to_numpy(zero_copy_only=False).astype(float)
        else:
            raise TrajectoryError(f"{path}: column {name} holds {kind}, expected numbers, lists of numbers or text")
    return raw


def _read_csv(path: Path) -> _Raw:
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise TrajectoryError(f"{path}: cannot be read ({exc})") from None
    rows, lines, header = [], [], None
    for line_no, cells in enumerate(csv.reader(text.splitlines()), start=1):
        if not cells or not "".join(cells).strip() or cells[0].lstrip().startswith("#"):
            continue
        cells = [c.strip() for c in cells]
        if header is None:
            header = cells
            continue
        if len(cells) != len(header):
            raise TrajectoryError(f"{path}: line {line_no} has {len(cells)} values, the header {len(header)}")
        rows.append(cells)
        lines.append(line_no)
    if header is None:
        raise TrajectoryError(f"{path}: no header line")
    raw = _Raw(str(path), len(rows), {}, lines)
    for k, name in enumerate(header):
        values = [r[k] for r in rows]
        for row, v in enumerate(values):
            if v == "":
                raise TrajectoryError(f"{raw.where(row, name)}: empty")
        if name == "epoch_utc":
            raw.columns[name] = values
            continue
        out = np.empty(len(values))
        for row, v in enumerate(values):
            try:
                out[row] = float(v)
            except ValueError:
                raise TrajectoryError(f"{raw.where(row, name)}: {v!r} is not a number") from None
        raw.columns[name] = out
    return raw


# ---------------------------------------------------------------------------------------------------------------
# Validation


def _vector(raw: _Raw, name: str, required: bool) -> np.ndarray | None:
    """``(N, k)`` values of a vector quantity, from its list column or its component columns."""
    parts = VECTOR_COLUMNS[name]
    present = [p for p in parts if p in raw.columns]
    if name in raw.columns:
        if present:
            raise TrajectoryError(f"{raw.source}: give {name} or {', '.join(parts)}, not both")
        values = np.asarray(raw.columns[name], dtype=float)
        if values.ndim != 2 or values.shape[1] != len(parts):
            raise TrajectoryError(f"{raw.source}: column {name} must hold {len(parts)} numbers per row")
        labels = [f"{name}[{k}]" for k in range(len(parts))]
    elif present:
        missing = [p for p in parts if p not in raw.columns]
        if missing:
            raise TrajectoryError(f"{raw.source}: missing column {', '.join(missing)} (with {', '.join(present)})")
        values = np.stack([np.asarray(raw.columns[p], dtype=float) for p in parts], axis=1)
        labels = list(parts)
    elif required:
        raise TrajectoryError(f"{raw.source}: missing column {name} (CSV: {', '.join(parts)})")
    else:
        return None
    bad = np.argwhere(~np.isfinite(values))
    if len(bad):
        row, k = (int(x) for x in bad[0])
        raise TrajectoryError(f"{raw.where(row, labels[k])}: not a finite number ({values[row, k]})")
    return values


def _numeric(raw: _Raw, name: str) -> np.ndarray:
    values = raw.columns[name]
    if not isinstance(values, np.ndarray):
        raise TrajectoryError(f"{raw.source}: column {name} must hold numbers")
    bad = np.flatnonzero(~np.isfinite(values))
    if len(bad):
        raise TrajectoryError(f"{raw.where(int(bad[0]), name)}: not a finite number ({values[bad[0]]})")
    return values


def _assemble(raw: _Raw, reference_epoch_utc: str, radii_km, ephemeris: str) -> Trajectory:
    """Validate raw columns into a :class:`Trajectory` (see the module docstring for the rules)."""
    known = set(SCALAR_COLUMNS) | set(VECTOR_COLUMNS) | {p for parts in VECTOR_COLUMNS.values() for p in parts}
    unknown = [c for c in raw.columns if c not in known]
    if unknown:
        raise TrajectoryError(
            f"{raw.source}: unknown column {', '.join(unknown)}; expected epoch_utc or time_s, "
            "position_km (x_km, y_km, z_km), and optionally velocity_km_per_s, q_cn or mrp_cn, "
            "episode"
        )
    if raw.n_rows == 0:
        raise TrajectoryError(f"{raw.source}: no rows")
    n = raw.n_rows

    if ("epoch_utc" in raw.columns) == ("time_s" in raw.columns):
        raise TrajectoryError(
            f"{raw.source}: give exactly one time column, epoch_utc (ISO 8601 UTC) or time_s "
            f"(s after scene.epoch_utc = {reference_epoch_utc})"
        )
    try:
        reference = utc_datetime(reference_epoch_utc)
    except EphemerisError as exc:
        raise TrajectoryError(f"scene.epoch_utc: {exc}") from None
    if "time_s" in raw.columns:
        time_column = "time_s"
        time_s = _numeric(raw, "time_s")
        epochs = tuple(utc_plus_seconds(reference_epoch_utc, t) for t in time_s)
    else:
        time_column = "epoch_utc"
        texts = raw.columns["epoch_utc"]
        if isinstance(texts, np.ndarray):
            raise TrajectoryError(
                f"{raw.source}: column epoch_utc must hold ISO 8601 UTC text, e.g. 2019-12-12T18:00:00"
            )
        time_s = np.empty(n)
        instants = []
        for row, text in enumerate(texts):
            try:
                instants.append(utc_datetime(text))
            except EphemerisError as exc:
                raise TrajectoryError(f"{raw.where(row, 'epoch_utc')}: {exc}") from None
            time_s[row] = (instants[-1] - reference).total_seconds()
        # One spelling for every source (the form utc_plus_seconds writes), whatever the file's ("Z", offsets).
        epochs = tuple(t.isoformat(timespec="microseconds") for t in instants)

    if "episode" in raw.columns:
        episode_f = _numeric(raw, "episode")
        bad = np.flatnonzero((episode_f < 0) | (episode_f != np.round(episode_f)))
        if len(bad):
            raise TrajectoryError(f"{raw.where(int(bad[0]), 'episode')}: {episode_f[bad[0]]} is not an integer >= 0")
        episode = episode_f.astype(np.int64)
    else:
        episode = np.zeros(n, dtype=np.int64)
    index = np.empty(n, dtype=np.int64)
    last: dict[int, int] = {}
    for row, ep in enumerate(episode.tolist()):
        prev = last.get(ep)
        if prev is not None and not time_s[row] > time_s[prev]:
            raise TrajectoryError(
                f"{raw.where(row, time_column)}: {epochs[row]} ({time_s[row]:.6g} s) is not after row {prev} "
                f"({epochs[prev]}) of episode {ep}; the times of an episode must increase"
            )
        index[row] = index[prev] + 1 if prev is not None else 0
        last[ep] = row

    # The ephemeris' span is an interval: its earliest and latest rows decide. ERFA's "dubious year" warning for
    # such epochs would only precede the error.
    for row in {int(np.argmin(time_s)), int(np.argmax(time_s))}:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", erfa.ErfaWarning)
                sun_direction_and_distance(parse_utc(epochs[row]), ephemeris)
        except EphemerisError as exc:
            raise TrajectoryError(f"{raw.where(row, time_column)}: {exc}") from None

    position = _vector(raw, "position_km", required=True)
    inside = np.flatnonzero(np.sum((position / np.asarray(radii_km, dtype=float)) ** 2, axis=1) <= 1.0)
    if len(inside):
        row = int(inside[0])
        column = "position_km" if "position_km" in raw.columns else "x_km, y_km, z_km"
        raise TrajectoryError(f"{raw.where(row, column)}: {np.round(position[row], 3).tolist()} km is inside Mars")
    velocity = _vector(raw, "velocity_km_per_s", required=False)

    q = _vector(raw, "q_cn", required=False)
    mrp = _vector(raw, "mrp_cn", required=False)
    if q is not None and mrp is not None:
        raise TrajectoryError(f"{raw.source}: give one attitude, q_cn or mrp_cn, not both")
    if q is not None:
        norm = np.linalg.norm(q, axis=1)
        bad = np.flatnonzero(np.abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE)
        if len(bad):
            row = int(bad[0])
            column = "q_cn" if "q_cn" in raw.columns else "q_cn_0 .. q_cn_3"
            raise TrajectoryError(
                f"{raw.where(row, column)}: {q[row].tolist()} has norm {norm[row]:.9g}, not a unit "
                "quaternion (scalar first, inertial -> camera; tolerance "
                f"{QUATERNION_NORM_TOLERANCE:g})"
            )
        mrp = mrp_from_quaternion(q)
    elif mrp is not None:
        # The short rotation, as from a quaternion: through the MRP's Euler parameters (the inverse of Schaub and
        # Junkins eq. 3.150: b0 = (1 - s^2) / (1 + s^2), b = 2 s / (1 + s^2)).
        s2 = np.sum(mrp**2, axis=1, keepdims=True)
        mrp = mrp_from_quaternion(np.hstack([1.0 - s2, 2.0 * mrp]) / (1.0 + s2))
    return Trajectory(
        raw.source,
        reference_epoch_utc,
        episode,
        index,
        np.asarray(time_s, dtype=float),
        epochs,
        position,
        velocity,
        mrp,
    )


def trajectory_from_columns(
    columns: Mapping, source: str, reference_epoch_utc: str, radii_km=MARS_RADII_KM, ephemeris: str = "de421"
) -> Trajectory:
    """Validate in-memory columns (names as in a Parquet file; vectors ``(N, k)``) into a :class:`Trajectory`."""
    cols = {}
    n = None
    for name, values in columns.items():
        if name == "epoch_utc":
            cols[name] = [str(v) for v in values]
        else:
            cols[name] = np.asarray(values, dtype=float)
        n = len(cols[name]) if n is None else n
        if len(cols[name]) != n:
            raise TrajectoryError(f"{source}: column {name} has {len(cols[name])} rows, the others {n}")
    return _assemble(_Raw(source, n or 0, cols), reference_epoch_utc, radii_km, ephemeris)


def read_trajectory(path, reference_epoch_utc: str, radii_km=MARS_RADII_KM, ephemeris: str = "de421") -> Trajectory:
    """Read and validate a trajectory file (``.parquet`` or ``.csv``; see the module docstring)."""
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise TrajectoryError(f"{path}: a trajectory file is .parquet or .csv")
    if not path.is_file():
        raise TrajectoryError(f"trajectory file {path} does not exist")
    raw = _read_parquet(path) if path.suffix.lower() == ".parquet" else _read_csv(path)
    return _assemble(raw, reference_epoch_utc, radii_km, ephemeris)


def write_trajectory(path, columns: Mapping) -> Path:
    """Write trajectory columns (``time_s`` or ``epoch_utc``, ``position_km`` ``(N, 3)``, ...) as Parquet (vectors
    as fixed-size list columns) or CSV (vectors as their component columns, 17 significant digits)."""
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise TrajectoryError(f"{path}: a trajectory file is .parquet or .csv")
    flat: dict[str, list] = {}
    lists: dict[str, np.ndarray] = {}
    for name, values in columns.items():
        if name in VECTOR_COLUMNS:
            arr = np.asarray(values, dtype=float).reshape(-1, len(VECTOR_COLUMNS[name]))
            lists[name] = arr
            for k, part in enumerate(VECTOR_COLUMNS[name]):
                flat[part] = arr[:, k].tolist()
        else:
            flat[name] = [str(v) for v in values] if name == "epoch_utc" else np.asarray(values).tolist()
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".csv":
        names = list(flat)
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            for row in zip(*(flat[n] for n in names), strict=True):
                w.writerow([repr(float(v)) if isinstance(v, float) else v for v in row])
        return path
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = {}
    for name in columns:
        if name in lists:
            arr = lists[name]
            arrays[name] = pa.FixedSizeListArray.from_arrays(pa.array(arr.ravel()), arr.shape[1])
        else:
            arrays[name] = pa.array(flat[name])
    pq.write_table(pa.table(arrays), path)
    return path


# ---------------------------------------------------------------------------------------------------------------
# Basilisk recordings


def columns_from_basilisk(times_ns, r_bn_n_m, sigma_bn, sigma_cb=(0.0, 0.0, 0.0), v_bn_n_m_per_s=None) -> dict:
    """Trajectory columns from a Basilisk scenario's recorded messages.

    ``times_ns`` ``(N,)``: the recorder's times (ns after the scenario start, which is ``scene.epoch_utc``);
    ``r_bn_n_m`` ``(N, 3)`` and ``v_bn_n_m_per_s`` ``(N, 3)``: the spacecraft's ``r_BN_N`` and ``v_BN_N`` (m, m/s;
    Mars must be the scenario's central body, so N is Mars-centred with J2000 axes); ``sigma_bn`` ``(N, 3)``: the
    body attitude MRP; ``sigma_cb`` ``(3,)`` or ``(N, 3)``: the camera's MRP relative to the body (the camera
    module's ``sigma_CB``). ``dcm_CN = dcm(sigma_CB) dcm(sigma_BN)``, and Basilisk's camera frame is marsopnav's:
    its ``pixelLineConverter`` composes the same product and takes the direction of pixel (column, row) as
    ``(x, y, 1)`` in frame C, x along the columns and y along the rows, +z the boresight.
    """
    t = np.asarray(times_ns, dtype=float) / 1e9
    r = np.asarray(r_bn_n_m, dtype=float).reshape(-1, 3) / 1e3
    s_bn = np.asarray(sigma_bn, dtype=float).reshape(-1, 3)
    s_cb = np.broadcast_to(np.asarray(sigma_cb, dtype=float), s_bn.shape)
    if not len(t) == len(r) == len(s_bn):
        raise TrajectoryError(f"Basilisk recording: {len(t)} times, {len(r)} positions and {len(s_bn)} attitudes")
    mrp = np.array([mrp_from_dcm(dcm_from_mrp(cb) @ dcm_from_mrp(bn)) for cb, bn in zip(s_cb, s_bn, strict=True)])
    out = {"time_s": t, "position_km": r, "mrp_cn": mrp}
    if v_bn_n_m_per_s is not None:
        out["velocity_km_per_s"] = np.asarray(v_bn_n_m_per_s, dtype=float).reshape(-1, 3) / 1e3
    return out


# ---------------------------------------------------------------------------------------------------------------
# The job's [job.trajectory] table


class TrajectorySpec(BaseModel):
    """``[job.trajectory]``: ``file = "PATH.parquet" | "PATH.csv"`` (relative to the job file), or a
    ``[job.trajectory.spice]`` table (:class:`marsopnav.datasets.spice.SpiceSpec`).

    ``sha256`` pins the trajectory's content (:meth:`Trajectory.sha256`); unset, the job fills it in when loaded, so
    a file or kernel changed during a job (or before a resume) is an error, not a different dataset.
    """

    model_config = ConfigDict(extra="forbid")
    file: str | None = None
    spice: SpiceSpec | None = None
    sha256: str | None = Field(default=None, pattern=r"^[0-9a-f]{64}$")

    @model_validator(mode="after")
    def _one_source(self):
        if (self.file is None) == (self.spice is None):
            raise ValueError("give [job.trajectory] file = PATH or a [job.trajectory.spice] table (exactly one)")
        return self


@dataclass(frozen=True)
class Loaded:
    """A job's trajectory and the camera keys its source sets (from a SPICE IK; empty for a file)."""

    trajectory: Trajectory
    camera: dict


def load_trajectory(
    spec: TrajectorySpec, base_dir, reference_epoch_utc: str, radii_km=MARS_RADII_KM, ephemeris: str = "de421"
) -> Loaded:
    """Read the trajectory of ``[job.trajectory]`` (relative paths resolve against ``base_dir``); checks
    ``spec.sha256`` when set. Cached per process (workers read it once) while the files keep their size and
    modification time."""
    files = [spec.file] if spec.file is not None else spec.spice.kernels
    stamps = []
    for name in files:
        path = _resolve(name, base_dir)
        stat = path.stat() if path.is_file() else None
        stamps.append((str(path), stat and stat.st_mtime_ns, stat and stat.st_size))
    return _load(
        spec.model_dump_json(),
        str(base_dir),
        reference_epoch_utc,
        tuple(float(r) for r in radii_km),
        ephemeris,
        tuple(stamps),
    )


def _resolve(name: str, base_dir) -> Path:
    return Path(name) if Path(name).is_absolute() else Path(base_dir) / name


@functools.lru_cache(maxsize=4)
def _load(
    spec_json: str, base_dir: str, reference_epoch_utc: str, radii_km: tuple, ephemeris: str, stamps: tuple
) -> Loaded:
    spec = TrajectorySpec.model_validate_json(spec_json)
    if spec.file is not None:
        path = _resolve(spec.file, base_dir)
        loaded = Loaded(read_trajectory(path, reference_epoch_utc, radii_km, ephemeris), {})
    else:
        from .spice import read_spice

        columns, camera, source = read_spice(spec.spice, Path(base_dir))
        loaded = Loaded(trajectory_from_columns(columns, source, reference_epoch_utc, radii_km, ephemeris), camera)
    if spec.sha256 is not None and loaded.trajectory.sha256() != spec.sha256:
        raise TrajectoryError(
            f"{loaded.trajectory.source}: its content changed since the job was set up "
            f"(job.trajectory.sha256 {spec.sha256[:12]}..., now "
            f"{loaded.trajectory.sha256()[:12]}...); "
            "restore it, or start a new job"
        )
    return loaded
