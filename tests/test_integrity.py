"""Datasets that cannot be read wrong (issue 11, items 1-5, 16, 20): damaged, missing and extra shards are named by
every reader, resume checks content rather than sizes and rebuilds a lost manifest, exports appear whole or not at
all, and reading shards imports only what reading needs. One tiny job (6 samples of 32 x 32 px in 3 shards) is
rendered once; each test damages its own copy."""

import json
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from helpers import TINY_JOB as TINY
from helpers import cli

from marsopnav.datasets import ShardDataset, iterable
from marsopnav.datasets.shards import ShardError

SETS = [a for s in TINY for a in ("--set", s)]


def hashes(directory: Path) -> dict:
    return {n: e["sha256"] for n, e in json.loads((directory / "manifest.json").read_text())["shards"].items()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("integrity") / "ref"
    r = cli("render", "quick", "--out", str(out), "--workers", "1", "--quiet", *SETS)
    assert r.returncode == 0, r.stderr
    assert "first shard: 2 samples in" in r.stdout and "the dataset of 6 samples will take about" in r.stdout
    return out


@pytest.fixture
def copy(reference, tmp_path):
    target = tmp_path / "copy"
    shutil.copytree(reference, target)
    return target


def flip_image_byte(path: Path, row_group: int = 0) -> None:
    """Flip one byte three quarters into the image column chunk, inside the last image blob (the page data a
    Parquet page CRC covers; the page header before it is not covered)."""
    md = pq.ParquetFile(path).metadata
    names = [md.schema.column(i).name for i in range(md.num_columns)]
    col = md.row_group(row_group).column(names.index("image"))
    start = col.dictionary_page_offset or col.data_page_offset
    data = bytearray(path.read_bytes())
    data[start + col.total_compressed_size * 3 // 4] ^= 0x01
    path.write_bytes(bytes(data))


def test_a_flipped_image_byte_is_caught_by_every_reader(reference, copy, tmp_path):
    shard = copy / "shard-00001.parquet"
    flip_image_byte(shard)
    # The issue: without page checksums this reads silently, and the image differs.
    unchecked = pq.ParquetFile(shard).read(columns=["image"]).column(0).to_pylist()
    assert unchecked != pq.ParquetFile(reference / shard.name).read(columns=["image"]).column(0).to_pylist()
    ds = ShardDataset(copy)
    assert ds[0][1]["sample_id"] == 0  # other shards still read
    with pytest.raises(ShardError, match=r"shard-00001\.parquet: samples 2-3 unreadable.*(CRC|checksum)"):
        ds[2]
    with pytest.raises(ShardError, match=r"shard-00001\.parquet"):
        list(iterable(copy))
    r = cli("export", str(copy), "--format", "png", "--out", str(tmp_path / "png"))
    assert r.returncode == 1 and "shard-00001.parquet" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "png").exists() and not list(tmp_path.glob(".png.partial-*"))


def test_resume_re_renders_a_same_size_corruption(reference, copy):
    shard = copy / "shard-00001.parquet"
    size = shard.stat().st_size
    flip_image_byte(shard)
    assert shard.stat().st_size == size
    r = cli("render", "quick", "--out", str(copy), "--resume", "--workers", "1", "--quiet", *SETS)
    assert r.returncode == 0, r.stderr
    assert "shard-00001.parquet differs from its sha256 in the manifest: rendering it again" in r.stdout
    assert "rendered 2 samples" in r.stdout and "complete=True" in r.stdout
    assert hashes(copy) == hashes(reference)


def test_a_missing_shard_is_an_error_unless_allowed(copy, tmp_path):
    (copy / "shard-00002.parquet").unlink()
    with pytest.raises(ShardError, match=r"1 of 3 shards missing \(shard-00002\.parquet\).*allow_missing=True"):
        ShardDataset(copy)
    with pytest.raises(ShardError, match="shards missing"):
        iterable(copy)
    with pytest.warns(UserWarning, match="without 1 of 3 missing shards"):
        ds = ShardDataset(copy, allow_missing=True)
    assert len(ds) == 4
    r = cli("export", str(copy), "--format", "hf", "--out", str(tmp_path / "hf"))
    assert r.returncode == 1 and "shard-00002.parquet" in r.stderr and not (tmp_path / "hf").exists(), r.stderr
    r = cli("inspect", str(copy), "--json")
    summary = json.loads(r.stdout[: r.stdout.rindex("}") + 1])
    assert summary["complete"] is False and summary["shards_missing"] == ["shard-00002.parquet"]
    assert summary["samples_present"] == 4


def test_files_the_manifest_does_not_list_are_ignored(copy, tmp_path):
    shutil.copy(copy / "shard-00000.parquet", copy / "shard-00007.parquet")
    with pytest.warns(UserWarning, match=r"ignoring 1 shard file\(s\) the manifest does not list \(shard-00007"):
        ds = ShardDataset(copy)
    assert len(ds) == 6 and [ds[i][1]["sample_id"] for i in range(6)] == list(range(6))
    r = cli("export", str(copy), "--format", "png", "--out", str(tmp_path / "png"))
    assert r.returncode == 0 and r.stderr.startswith("warning: ") and len(r.stderr.strip().splitlines()) == 1
    assert len(list((tmp_path / "png" / "images").glob("*.png"))) == 6


def test_a_truncated_shard_fails_export_whole_and_names_the_shard(copy, tmp_path):
    shard = copy / "shard-00001.parquet"
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    for fmt in ("png", "hf"):
        r = cli("export", str(copy), "--format", fmt, "--out", str(tmp_path / fmt))
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        assert "shard-00001.parquet" in r.stderr and len(r.stderr.strip().splitlines()) == 1
        assert not (tmp_path / fmt).exists()
    with pytest.raises(ShardError, match=r"shard-00001\.parquet: not a readable Parquet shard"):
        ShardDataset(copy)


def test_resume_rebuilds_a_deleted_manifest_from_the_shards(reference, copy):
    (copy / "manifest.json").unlink()
    r = cli("render", "quick", "--out", str(copy), "--resume", "--workers", "1", "--quiet", *SETS)
    assert r.returncode == 0, r.stderr
    assert "rebuilding it from the 3 shards" in r.stdout and "not written by marsopnav" not in r.stdout + r.stderr
    assert "rendered 0 samples" in r.stdout and "complete=True" in r.stdout
    assert hashes(copy) == hashes(reference)
    rebuilt = json.loads((copy / "manifest.json").read_text())["shards"]
    for name, entry in rebuilt.items():  # the rebuilt entries keep each shard's own commit, as written
        written = pq.read_schema(copy / name).metadata[b"marsopnav.code_commit"].decode()
        assert "code_commit" in entry and entry["code_commit"] == (None if written == "unknown" else written), name
    r = cli("render", "quick", "--out", str(copy), "--resume", "--quiet", *SETS, "--set", "job.seed=5")
    assert r.returncode == 2 and "holds another job" in r.stderr


def test_reading_shards_imports_only_what_reading_needs(tmp_path):
    code = (
        "import sys, json; import marsopnav.datasets.loader; "
        "print(json.dumps(sorted(m for m in sys.modules if m.startswith('marsopnav') or m in "
        "('erfa', 'pydantic', 'mitsuba', 'drjit', 'torch', 'cv2', 'scipy'))))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == [
        "marsopnav",
        "marsopnav.datasets",
        "marsopnav.datasets.codec",
        "marsopnav.datasets.loader",
        "marsopnav.datasets.shards",
        "marsopnav.renderer",
        "marsopnav.renderer.imageio",
        "marsopnav.scenes",
        "marsopnav.scenes.errors",
    ]


def test_loader_reads_without_warnings_when_whole(reference):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = ShardDataset(reference)
        assert len(ds) == 6 and ds[5][1]["sample_id"] == 5


def test_a_shard_of_another_job_under_a_listed_name_is_named(copy):
    t = pq.read_table(copy / "shard-00001.parquet")
    meta = {**t.schema.metadata, b"marsopnav.job_sha256": b"0" * 64}
    pq.write_table(t.replace_schema_metadata(meta), copy / "shard-00001.parquet")
    with pytest.raises(ShardError, match=r"shard-00001\.parquet: belongs to another job"):
        ShardDataset(copy)
