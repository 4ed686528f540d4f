"""The dataset factory end to end: engines agree, kill -9 and resume, verification, export, loaders, bad specs."""

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from helpers import CLI, cli
from helpers import TINY_JOB as TINY

from marsopnav import git_commit
from marsopnav.datasets import ShardDataset, iterable
from marsopnav.datasets.codec import decode
from marsopnav.datasets.jobspec import load_job
from marsopnav.datasets.runner import RunError, run_job


def shard_hashes(directory: Path) -> dict:
    m = json.loads((directory / "manifest.json").read_text())
    return {name: e["sha256"] for name, e in m["shards"].items()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny job rendered once through the CLI with the local engine and two workers."""
    out = tmp_path_factory.mktemp("ds") / "ref"
    sets = [x for s in TINY for x in ("--set", s)]
    r = cli("render", "quick", "--out", str(out), "--workers", "2", "--quiet", *sets)
    assert r.returncode == 0, r.stderr + r.stdout
    return out


def test_manifest_counts_and_shards(reference):
    m = json.loads((reference / "manifest.json").read_text())
    assert m["complete"] and len(m["shards"]) == 3 and m["n_samples"] == 6
    assert m["counts"]["rendered"] == 6
    assert m["counts"]["valid"] + m["counts"]["invalid"] == 6
    pf = pq.ParquetFile(reference / "shard-00000.parquet")
    meta = pf.schema_arrow.metadata
    assert meta[b"marsopnav.schema_version"] == b"1" and b"marsopnav.job" in meta
    # Provenance: the commit that wrote each shard ("unknown" outside a git checkout) and the resolved method.
    commit = git_commit()
    assert commit is None or len(commit.split("+")[0]) == 40
    assert meta[b"marsopnav.code_commit"].decode() == (commit or "unknown")
    assert m["shards"]["shard-00000.parquet"]["code_commit"] == commit
    assert pf.metadata.num_rows == 2 and pf.metadata.row_group(0).column(0).compression == "ZSTD"
    row = pf.read().to_pylist()[0]
    img = decode(row["image"], row["image_shape"], row["image_dtype"])
    assert img.shape == (32, 32) and img.dtype == np.uint8  # paper-basilisk mode: 8-bit
    for key in (
        "sample_id",
        "episode",
        "index",
        "time_s",
        "center_x_px",
        "radius_px",
        "ellipse_semi_major_px",
        "r_cam_km",
        "range_km",
        "phase_deg",
        "valid",
        "fx_px",
        "spectral_response",
        "drawn.sensor.gaussian",
    ):
        assert key in row
    assert row["render_method"] == "convex"  # "auto" on the bare ellipsoid in an LLVM variant


def test_ray_engine_gives_identical_shards(reference, tmp_path):
    """A real local Ray cluster, joined by its GCS address from another process as a cluster would be (the CLI in
    a subprocess: the runner's gRPC probe of the address and its ``ray.init(address=...)`` run, not a reuse of this
    process's connection), renders the same shards as the local pool."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        address = ray.get_runtime_context().gcs_address
        sets = [x for s in TINY for x in ("--set", s)]
        out = tmp_path / "ray"
        r = cli("render", "quick", "--out", str(out), "--engine", "ray", "--ray-address", address, "--quiet", *sets)
    finally:
        ray.shutdown()
    assert r.returncode == 0, r.stderr + r.stdout
    assert json.loads((out / "manifest.json").read_text())["complete"]
    assert shard_hashes(out) == shard_hashes(reference)


def test_one_worker_gives_identical_shards(reference, tmp_path):
    spec = load_job("quick", TINY)
    run_job(spec, tmp_path / "one", workers=1, progress=False, on_note=lambda m: None)
    assert shard_hashes(tmp_path / "one") == shard_hashes(reference)


def test_refuses_a_non_empty_directory_and_another_job(reference, tmp_path):
    spec = load_job("quick", TINY)
    with pytest.raises(RunError, match="not empty.*--resume"):
        run_job(spec, reference, progress=False)
    other = load_job("quick", TINY + ["job.seed=99"])
    with pytest.raises(RunError, match="holds another job"):
        run_job(other, reference, resume=True, progress=False)
    done = run_job(spec, reference, resume=True, progress=False, on_note=lambda m: None)
    assert done.complete and done.shards_rendered == 0


def test_kill_9_then_resume_gives_the_same_samples(tmp_path):
    # Twelve one-sample shards: the kill after the first lands with most of the job still to do.
    job = TINY + ["job.images_per_episode=6", "job.shard_size=1", "job.row_group_size=1"]
    sets = [x for s in job for x in ("--set", s)]
    reference = tmp_path / "uninterrupted"
    assert cli("render", "quick", "--out", str(reference), "--quiet", *sets).returncode == 0
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [CLI, "render", "quick", "--out", str(out), "--workers", "1", "--quiet", *sets],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.time() + 300
    while time.time() < deadline:
        try:
            m = json.loads((out / "manifest.json").read_text())
            if len(m["shards"]) >= 1:
                break
        except (OSError, json.JSONDecodeError):
            pass
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    m = json.loads((out / "manifest.json").read_text())
    assert not m["complete"], "the job finished before it could be killed"
    r = cli("render", "quick", "--out", str(out), "--workers", "1", "--quiet", *sets)
    assert r.returncode != 0 and "--resume" in r.stderr  # refuses without --resume
    r = cli("render", "quick", "--out", str(out), "--workers", "2", "--resume", "--quiet", *sets)
    assert r.returncode == 0, r.stderr
    assert shard_hashes(out) == shard_hashes(reference)
    assert not [p for p in out.iterdir() if ".partial" in p.name]


def test_verify_names_a_flipped_byte(reference, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(reference, copy)
    assert cli("inspect", str(copy), "--verify").returncode == 0
    victim = copy / "shard-00001.parquet"
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    victim.write_bytes(bytes(data))
    r = cli("inspect", str(copy), "--verify")
    assert r.returncode == 1
    assert "shard-00001.parquet" in r.stderr and "sha256" in r.stderr
    assert "shard-00000.parquet" not in r.stderr


def test_inspect_json_and_contact_sheet(reference, tmp_path):
    sheet = tmp_path / "sheet.png"
    r = cli("inspect", str(reference), "--json", "--contact-sheet", str(sheet), "--plots", str(tmp_path / "plots"))
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout[: r.stdout.rindex("}") + 1])
    assert summary["samples_present"] == 6 and "range_km" in summary["columns"]
    assert sheet.stat().st_size > 1000 and len(list((tmp_path / "plots").glob("*.png"))) >= 5


def test_export_png_and_hf_read_back(reference, tmp_path):
    import cv2

    assert cli("export", str(reference), "--format", "png", "--out", str(tmp_path / "png")).returncode == 0
    header = (tmp_path / "png" / "data.csv").read_text().splitlines()[0]
    assert header == "Filename,Valid,X_p,Y_p,rho_p,r_BN_N_1,r_BN_N_2,r_BN_N_3"
    ds = ShardDataset(reference)
    img0, lab0 = ds[0]
    assert np.array_equal(cv2.imread(str(tmp_path / "png" / "images" / "00000000.png"), cv2.IMREAD_UNCHANGED), img0)
    assert cli("export", str(reference), "--format", "hf", "--out", str(tmp_path / "hf")).returncode == 0
    t = pq.read_table(sorted((tmp_path / "hf" / "data").glob("*.parquet"))[0])
    first = t.to_pylist()[0]
    assert np.array_equal(cv2.imdecode(np.frombuffer(first["image"]["bytes"], np.uint8), cv2.IMREAD_UNCHANGED), img0)
    assert first["center_x_px"] == pytest.approx(lab0["center_x_px"])
    hf = pytest.importorskip("datasets")
    if not hasattr(hf, "load_dataset"):
        pytest.skip("the datasets module here is not Hugging Face's")
    d = hf.load_dataset("parquet", data_files=str(tmp_path / "hf" / "data" / "*.parquet"), split="train")
    assert len(d) == 6


def test_loaders_map_style_and_streaming(reference):
    import torch.utils.data as tud

    ds = ShardDataset(reference)
    assert len(ds) == 6
    ids = [ds[i][1]["sample_id"] for i in (5, 0, 3)]
    assert ids == [5, 0, 3]
    loader = tud.DataLoader(iterable(reference, shuffle=True, seed=1), batch_size=2, num_workers=2)
    seen = sorted(int(x) for batch in loader for x in batch[1]["sample_id"])
    assert seen == list(range(6))


@pytest.mark.parametrize(
    "setting, needle",
    [
        ("job.bogus=1", "job.bogus"),
        ("job.orbit.e={dist='uniform',low=0.5,high=1.2}", "job.orbit.e: reaches e = 1.2 >= 1"),
        ("job.episodes=-1", "job.episodes = -1"),
        ("job.dispersions={'camera.wobble'={dist='fixed',value=1}}", "camera.wobble"),
        ("job.dispersions={'sensor.gaussian'={dist='uniform',low=3,high=1}}", "low = 3.0 is above high = 1.0"),
        ("job.dispersions={'camera.up'={dist='fixed',value=[1,0,0]}}", "the camera pose comes from job.orbit"),
        ("job.attitude.up=[0,0,0]", "the up direction must be non-zero"),
    ],
)
def test_bad_job_specs_exit_with_a_message(setting, needle, tmp_path):
    r = cli("render", "quick", "--out", str(tmp_path / "x"), "--set", setting)
    assert r.returncode == 2, r.stdout + r.stderr
    assert needle in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()


def test_a_fixed_off_pointing_vector_is_used_as_is():
    from marsopnav.datasets.sampling import plan_sample

    spec = load_job("quick", TINY + ["job.attitude.off_pointing_mrp=[0.01, 0.0, -0.02]"])
    plan = plan_sample(spec, 0, 1)
    assert plan.off_pointing_mrp.tolist() == [0.01, 0.0, -0.02]
    assert spec.to_dict()["base"]["render"]["variant"] in ("llvm_ad_spectral", "scalar_spectral")  # pinned


def test_a_full_disk_leaves_earlier_shards_intact(reference, tmp_path):
    import resource

    out = tmp_path / "full"
    shutil.copytree(reference, out)
    m = json.loads((out / "manifest.json").read_text())
    for name in ("shard-00001.parquet", "shard-00002.parquet"):
        (out / name).unlink()
        del m["shards"][name]
    m["complete"] = False
    (out / "manifest.json").write_text(json.dumps(m))

    def limit():  # files may not grow past 6 kB: the next shard cannot be written, as on a full disk
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (6000, 6000))

    sets = [x for s in TINY for x in ("--set", s)]
    r = subprocess.run(
        [CLI, "render", "quick", "--out", str(out), "--resume", "--workers", "1", "--quiet", *sets],
        capture_output=True,
        text=True,
        timeout=600,
        preexec_fn=limit,
    )
    assert r.returncode == 1, r.stderr  # data on disk (a failed write), not the user's input (2)
    assert "File too large" in r.stderr or "No space" in r.stderr, r.stderr
    assert cli("inspect", str(out), "--verify").returncode == 1  # incomplete, but ...
    kept = json.loads((out / "manifest.json").read_text())
    assert list(kept["shards"]) == ["shard-00000.parquet"]
    assert shard_hashes(out)["shard-00000.parquet"] == shard_hashes(reference)["shard-00000.parquet"]
    r = cli("render", "quick", "--out", str(out), "--resume", "--quiet", *sets)
    assert r.returncode == 0, r.stderr
    assert shard_hashes(out) == shard_hashes(reference)
