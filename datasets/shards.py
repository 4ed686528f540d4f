"""Parquet shards and the manifest: writing them atomically, reading them back, verifying them.

Layout of a dataset directory::

    DIR/manifest.json           the job, its fingerprint, one entry per finished shard (rows, sha256), counts
    DIR/shard-00000.parquet     samples [0, shard_size), zstd, row groups of job.row_group_size, page checksums
    DIR/.shard-00001.parquet.partial-<pid>   a shard being written (removed on resume)

A shard is written under a temporary name, flushed to disk and renamed: a reader never sees half a shard. The
manifest is rewritten the same way after each finished shard. Images are byte-shuffled zstd blobs
(:mod:`marsopnav.datasets.codec`) in a column stored without further compression, with ``image_shape`` and
``image_dtype`` beside them. The Parquet key-value metadata carries ``marsopnav.schema_version``,
``marsopnav.job`` (the canonical job JSON), ``marsopnav.job_sha256``, ``marsopnav.code_version`` and
``marsopnav.code_commit`` (the git commit that wrote the shard, also in its manifest entry: a resumed dataset can mix
commits, and this says which shard came from which).
"""

from __future__ import annotations

import hashlib
import json
import re
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from marsopnav import __version__, git_commit
from marsopnav.renderer.imageio import atomic_path
from marsopnav.scenes.errors import DataError

from . import codec

#: Version of the shard layout, written into every shard and manifest.
SCHEMA_VERSION = "1"

MANIFEST = "manifest.json"
SHARD_RE = re.compile(r"^shard-(\d{5,})\.parquet$")
PARTIAL_RE = re.compile(r"^\.shard-\d{5,}\.parquet\.partial-\d+$")
IMAGE_COLUMNS = ("image", "electrons")


class ShardError(DataError):
    """A shard or manifest that is missing, corrupt or belongs to another job."""


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.parquet"


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _arrow_type(value):
    if isinstance(value, (bool, np.bool_)):
        return pa.bool_()
    if isinstance(value, (int, np.integer)):
        return pa.int64()
    if isinstance(value, (float, np.floating)):
        return pa.float64()
    if isinstance(value, str):
        return pa.string()
    if isinstance(value, (bytes, bytearray)):
        return pa.binary()
    if isinstance(value, (list, tuple, np.ndarray)):
        items = list(value)
        if all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) for x in items):
            return pa.list_(pa.int32())
        return pa.list_(pa.float64())
    if value is None:
        return pa.null()
    raise TypeError(f"cannot store {type(value).__name__} in a shard")


def invalid_reason(row: dict) -> str | None:
    """Why a sample is invalid, one reason in priority order (None when valid): the manifest and inspect agree."""
    if row["valid"]:
        return None
    if row["in_shadow"]:
        return "in shadow"
    if row["disk_in_frame"] == "none":
        return "Mars out of frame"
    return "unlit"


def rows_to_table(rows: list[dict], metadata: dict[str, str]) -> pa.Table:
    """A Parquet-ready table of sample rows (all rows share their keys) with the dataset metadata."""
    names = list(dict.fromkeys(k for r in rows for k in r))  # every key of every row, in first-seen order
    fields = []
    for name in names:
        types = [_arrow_type(r[name]) for r in rows if r.get(name) is not None]
        t = types[0] if types else pa.null()
        if any(x != t for x in types):
            t = pa.float64() if all(x in (pa.int64(), pa.float64()) for x in types) else pa.string()
        if name.startswith("drawn.") and t == pa.int64():
            t = pa.float64()  # a drawn number is a float in every shard, whatever this shard's draws were
        if name in ("image_shape", "electrons_shape"):
            t = pa.list_(pa.int32())
        fields.append(pa.field(name, t))
    schema = pa.schema(fields, metadata={k.encode(): v.encode() for k, v in metadata.items()})
    columns = {}
    for f in fields:
        vals = [r.get(f.name) for r in rows]
        if f.type == pa.string():
            vals = [None if v is None else (v if isinstance(v, str) else json.dumps(v)) for v in vals]
        columns[f.name] = pa.array([v.tolist() if isinstance(v, np.ndarray) else v for v in vals], type=f.type)
    return pa.table(columns, schema=schema)


def dataset_metadata(job_json: str, job_sha256: str) -> dict[str, str]:
    return {
        "marsopnav.schema_version": SCHEMA_VERSION,
        "marsopnav.job": job_json,
        "marsopnav.job_sha256": job_sha256,
        "marsopnav.code_version": __version__,
        "marsopnav.code_commit": git_commit() or "unknown",
        "marsopnav.image_codec": codec.CODEC_NAME,
    }


def write_shard(directory: Path, index: int, table: pa.Table, row_group_size: int) -> dict:
    """Write ``table`` as shard ``index`` atomically; returns its manifest entry (name, rows, sha256, bytes)."""
    final = Path(directory) / shard_name(index)
    compression = {name: ("NONE" if name in IMAGE_COLUMNS else "ZSTD") for name in table.column_names}
    # No min/max statistics of image blobs: they would copy two images into every page header and the footer.
    stats = [name for name in table.column_names if name not in IMAGE_COLUMNS]
    with atomic_path(final, durable=True) as tmp:
        with pq.ParquetWriter(
            tmp,
            table.schema,
            compression=compression,
            write_page_checksum=True,
            use_dictionary=False,
            write_statistics=stats,
        ) as writer:
            writer.write_table(table, row_group_size=row_group_size)
    return {
        "file": final.name,
        "index": index,
        "rows": table.num_rows,
        "sha256": sha256_file(final),
        "bytes": final.stat().st_size,
        "code_commit": git_commit(),
    }


# ---------------------------------------------------------------------------------------------------------
# Manifest


def read_manifest(directory: Path) -> dict | None:
    path = Path(directory) / MANIFEST
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ShardError(f"{path} is not a readable manifest: {exc}") from None


def write_manifest(directory: Path, manifest: dict) -> None:
    """Rewrite the manifest atomically (temporary file, fsync, rename)."""
    manifest = dict(manifest, updated=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    with atomic_path(Path(directory) / MANIFEST, durable=True) as tmp:
        tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))


def new_manifest(job_json: str, job_sha256: str, n_samples: int, n_shards: int) -> dict:
    return {
        "schema_version": SCHEMA_VERSION,
        "code_version": __version__,
        "job_sha256": job_sha256,
        "job": json.loads(job_json),
        "n_samples": n_samples,
        "n_shards": n_shards,
        "shards": {},
        "counts": {},
        "complete": False,
    }


def summarize_counts(manifest: dict) -> dict:
    """Totals over the finished shards: rendered, valid, invalid (by reason) and resampled orbits."""
    totals = {
        "rendered": 0,
        "valid": 0,
        "invalid": 0,
        "in_shadow": 0,
        "out_of_frame": 0,
        "unlit": 0,
        "orbit_redraws": 0,
        "render_s": 0.0,
    }
    episodes_seen = {}
    for entry in manifest["shards"].values():
        st = entry.get("stats", {})
        for k in ("rendered", "valid", "invalid", "in_shadow", "out_of_frame", "unlit"):
            totals[k] += int(st.get(k, 0))
        totals["render_s"] += float(st.get("render_s", 0.0))
        episodes_seen.update(st.get("orbit_attempts", {}))
    totals["orbit_redraws"] = int(sum(v - 1 for v in episodes_seen.values()))
    totals["episodes_with_redraws"] = int(sum(1 for v in episodes_seen.values() if v > 1))
    return totals


# ---------------------------------------------------------------------------------------------------------
# Reading and verification


def shard_files(directory: Path) -> list[Path]:
    """Every file named like a shard in ``directory`` (listed by the manifest or not); readers use
    :func:`dataset_shards`."""
    return sorted(p for p in Path(directory).iterdir() if SHARD_RE.match(p.name))


@dataclass
class DatasetShards:
    """The shards of a dataset as its manifest lists them, in sample order.

    ``paths[k]`` holds ``rows[k]`` samples from ``first_sample[k]``; ``missing`` names the job's shards that are
    not there (unrendered, deleted, or on disk without a manifest entry); ``unlisted`` the shard-named files the
    manifest does not list (ignored)."""

    directory: Path
    manifest: dict
    paths: list[Path] = field(default_factory=list)
    first_sample: list[int] = field(default_factory=list)
    rows: list[int] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    unlisted: list[str] = field(default_factory=list)

    def open(self, k: int) -> ShardReader:
        """Shard ``k``, checked against its manifest entry: this job's fingerprint and the listed row count (a
        shard of another job copied under a listed name is an error, not extra samples)."""
        reader = ShardReader(self.paths[k], self.first_sample[k])
        meta = reader.schema().metadata or {}
        job = meta.get(b"marsopnav.job_sha256", b"").decode()
        problem = None
        if job != self.manifest.get("job_sha256"):
            problem = f"belongs to another job (job_sha256 {job[:12] or '?'}...)"
        elif reader.num_rows != self.rows[k]:
            problem = f"holds {reader.num_rows} rows, the manifest says {self.rows[k]}"
        if problem is not None:
            reader.close()
            raise ShardError(f"{self.paths[k]}: {problem}; run marsopnav inspect --verify")
        return reader

    def readers(self):
        """A checked :class:`ShardReader` (:meth:`open`) for each shard in sample order, each closed once the next
        is asked for."""
        for k in range(len(self.paths)):
            reader = self.open(k)
            try:
                yield reader
            finally:
                reader.close()


def dataset_shards(directory: Path, allow_missing: bool = False, warn: bool = True) -> DatasetShards:
    """The manifest's shards of ``directory``; :class:`ShardError` when one is missing unless ``allow_missing``
    (then a warning gives the count). Files the manifest does not list are ignored, with a warning."""
    directory = Path(directory)
    manifest = read_manifest(directory)
    if manifest is None:
        raise ShardError(f"{directory} is not a marsopnav dataset (no {MANIFEST})")
    try:
        shard_size = int(manifest["job"]["job"]["shard_size"])
        n_shards = int(manifest["n_shards"])
        entries = sorted(manifest["shards"].values(), key=lambda e: e["index"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ShardError(f"{directory / MANIFEST} lacks {exc}: not a manifest of this marsopnav version") from None
    out = DatasetShards(directory, manifest)
    for e in entries:
        path = directory / e["file"]
        if path.exists():
            out.paths.append(path)
            out.first_sample.append(int(e["index"]) * shard_size)
            out.rows.append(int(e["rows"]))
    present = {p.name for p in out.paths}
    out.missing = [shard_name(k) for k in range(n_shards) if shard_name(k) not in present]
    out.unlisted = sorted(p.name for p in shard_files(directory) if p.name not in manifest["shards"])
    if out.unlisted and warn:
        warnings.warn(
            f"{directory}: ignoring {len(out.unlisted)} shard file(s) the manifest does not list "
            f"({', '.join(out.unlisted[:3])}{', ...' if len(out.unlisted) > 3 else ''}); --resume adopts "
            "or redoes them",
            stacklevel=2,
        )
    if out.missing:
        shown = ", ".join(out.missing[:3]) + (", ..." if len(out.missing) > 3 else "")
        if not allow_missing:
            raise ShardError(
                f"{directory}: {len(out.missing)} of {n_shards} shards missing ({shown}); complete or "
                "repair the job with marsopnav render --resume, or read with allow_missing=True"
            )
        if warn:
            warnings.warn(
                f"{directory}: reading without {len(out.missing)} of {n_shards} missing shards ({shown})", stacklevel=2
            )
    if not out.paths:
        raise ShardError(f"{directory} holds no shards")
    return out


class ShardReader:
    """One shard opened for reading with its page checksums verified (pyarrow ``page_checksum_verification``).

    Every failure (a bad checksum, a truncated file, an undecodable image) raises :class:`ShardError` naming the
    file and the samples concerned; ``first_sample`` is the sample id of the shard's first row.
    """

    def __init__(self, path: Path, first_sample: int = 0):
        self.path, self.first_sample = Path(path), int(first_sample)
        try:
            self.file = pq.ParquetFile(self.path, page_checksum_verification=True)
        except (OSError, pa.ArrowException) as exc:
            raise ShardError(
                f"{self.path}: not a readable Parquet shard ({type(exc).__name__}: {exc}); "
                "run marsopnav inspect --verify"
            ) from None
        md = self.file.metadata
        self.group_rows = [md.row_group(g).num_rows for g in range(md.num_row_groups)]
        self.group_start = np.concatenate([[0], np.cumsum(self.group_rows)]).astype(int).tolist()

    @property
    def num_row_groups(self) -> int:
        return len(self.group_rows)

    @property
    def num_rows(self) -> int:
        return self.group_start[-1]

    def samples(self, group: int) -> str:
        """``samples A-B``: the sample ids of row group ``group``."""
        a = self.first_sample + self.group_start[group]
        return f"sample {a}" if self.group_rows[group] == 1 else f"samples {a}-{a + self.group_rows[group] - 1}"

    def read(self, group: int, columns: list[str] | None = None) -> pa.Table:
        """Row group ``group`` (checksums verified)."""
        try:
            return self.file.read_row_group(group, columns=columns)
        except (OSError, pa.ArrowException) as exc:
            raise ShardError(
                f"{self.path}: {self.samples(group)} unreadable ({type(exc).__name__}: {exc}); "
                "run marsopnav inspect --verify"
            ) from None

    def schema(self) -> pa.Schema:
        return self.file.schema_arrow

    def decode(self, row: dict, name: str = "image") -> np.ndarray:
        """The image ``name`` of a row read from this shard; a corrupt blob names the file and the sample."""
        try:
            return decode_column(row, name)
        except codec.CodecError as exc:
            raise ShardError(f"{self.path}: sample {row.get('sample_id', '?')} {name}: {exc}") from None

    def close(self) -> None:
        self.file.close()


def decode_column(table_or_row: dict, name: str = "image") -> np.ndarray:
    """The image stored in ``name`` of a row dict (from :func:`pyarrow.Table.to_pylist`)."""
    return codec.decode(table_or_row[name], table_or_row[f"{name}_shape"], table_or_row[f"{name}_dtype"])


def verify_shard(path: Path, entry: dict | None, job_sha256: str | None) -> list[str]:
    """Problems with one shard (empty list when good): sha256, metadata, page checksums, every image decodes."""
    problems = []
    if not path.exists():
        return [f"{path.name}: missing"]
    if entry is not None:
        digest = sha256_file(path)
        if digest != entry["sha256"]:
            problems.append(
                f"{path.name}: sha256 {digest[:12]}... differs from the manifest's {entry['sha256'][:12]}..."
            )
    try:
        pf = pq.ParquetFile(path, page_checksum_verification=True)
        meta = {k.decode(): v.decode() for k, v in (pf.schema_arrow.metadata or {}).items()}
        if job_sha256 is not None and meta.get("marsopnav.job_sha256") != job_sha256:
            problems.append(f"{path.name}: belongs to another job (job_sha256 {meta.get('marsopnav.job_sha256')})")
        rows = 0
        for rg in range(pf.num_row_groups):
            t = pf.read_row_group(rg)
            rows += t.num_rows
            cols = [c for c in IMAGE_COLUMNS if c in t.column_names]
            for row in t.select([x for c in cols for x in (c, f"{c}_shape", f"{c}_dtype")] + ["sample_id"]).to_pylist():
                for c in cols:
                    if row[c] is None:
                        continue
                    try:
                        decode_column(row, c)
                    except codec.CodecError as exc:
                        problems.append(f"{path.name}: sample {row['sample_id']} {c}: {exc}")
        if entry is not None and rows != entry["rows"]:
            problems.append(f"{path.name}: {rows} rows, the manifest says {entry['rows']}")
    except (OSError, pa.ArrowException) as exc:
        problems.append(f"{path.name}: unreadable Parquet ({type(exc).__name__}: {exc})")
    return problems
