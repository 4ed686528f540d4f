"""MarsNet: shapes, learning, the augmentation's labels, resume, ONNX parity across engines, bad inputs.

One tiny Table 6-like dataset (64 x 64 px, 2 spp, Basilisk noise) is rendered per module by the factory itself;
everything else trains on it for a few epochs.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import cli

from marsopnav.model.config import model_config
from marsopnav.model.data import dihedral_count, dihedral_image, dihedral_labels, dihedral_params, load_samples, to_grey
from marsopnav.model.network import MarsNet

#: Off-pointing widened from Table 6's 0.01 to 0.03 (about 7 deg, 7 px at 64 px) so the centres spread.
TINY = [
    "job.episodes=4",
    "job.images_per_episode=5",
    "job.shard_size=10",
    "job.row_group_size=5",
    "camera.resolution_px=[64,64]",
    "render.spp=2",
    "scene.mesh_level=4",
    "scene.albedo_map=none",
    "job.attitude.off_pointing_mrp={dist='uniform',low=-0.03,high=0.03}",
]
#: Engines compute in float32 with different operation orders: about 1e-5 px apart at these magnitudes (issue 8
#: asks for 1e-3 px on the mean and 1e-3 on the log-variance).
PARITY_PX = 1e-3


def invoke(*args):
    """A model command in this process (no interpreter and torch start-up per call): ``(exit code, stdout,
    stderr)``."""
    from typer.testing import CliRunner

    from marsopnav.cli import app

    r = CliRunner().invoke(app, [str(a) for a in args])
    return r.exit_code, r.stdout, r.stderr


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("model") / "tiny"
    r = cli("render", "quick", "--out", out, "--workers", "1", "--quiet", *[a for s in TINY for a in ("--set", s)])
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def run(tiny, tmp_path_factory):
    """A 4-epoch CLI run on the tiny set (exports ONNX, int8, card)."""
    out = tmp_path_factory.mktemp("model") / "run"
    code, _, err = invoke(
        "train", tiny, "--out", out, "--epochs", "4", "--val-fraction", "0.25", "--quiet", "--workers", "1"
    )
    assert code == 0, err[-3000:]
    return out


def rewrite_dataset(src: Path, dst: Path, change) -> Path:
    """Copy a dataset, passing every row through ``change(row) -> row``; shards and manifest rewritten consistently."""
    import pyarrow.parquet as pq

    from marsopnav.datasets.shards import read_manifest, rows_to_table, write_manifest, write_shard

    shutil.copytree(src, dst)
    manifest = read_manifest(dst)
    for name, entry in manifest["shards"].items():
        pf = pq.ParquetFile(dst / name)
        meta = {k.decode(): v.decode() for k, v in pf.schema_arrow.metadata.items()}
        rows = [change(r) for r in pf.read().to_pylist()]
        (dst / name).unlink()
        manifest["shards"][name] = {**entry, **write_shard(dst, entry["index"], rows_to_table(rows, meta), 5)}
    write_manifest(dst, manifest)
    return dst


# ---------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(64, 64), (64, 96), (128, 128), (480, 640)])
def test_output_shapes_for_several_input_sizes(shape):
    model = MarsNet(model_config("marsnet-lite", shape, scale_dn=255.0)).eval()
    with torch.no_grad():
        mean, log_var = model(torch.rand(3, 1, *shape) * 255)
    assert mean.shape == (3, 3) and log_var.shape == (3, 3)
    assert torch.isfinite(mean).all() and torch.isfinite(log_var).all()
    # An untrained head starts at the frame centre, (W - 1) / 2 and (H - 1) / 2.
    assert abs(float(mean[0, 0]) - (shape[1] - 1) / 2) < 0.1 * shape[1]


def test_the_paper_net_takes_full_frames_and_bad_sizes_are_refused():
    from marsopnav.model.errors import ModelConfigError

    model = MarsNet(model_config("marsnet", (64, 64))).eval()
    with torch.no_grad():
        assert model(torch.zeros(2, 1, 64, 64))[0].shape == (2, 3)
    with pytest.raises(ModelConfigError, match="total stride 32"):
        model_config("marsnet-lite", (100, 100))
    with pytest.raises(ModelConfigError, match="unknown model 'resnet'"):
        model_config("resnet", (64, 64))


def test_blocks_per_stage_and_pruning_a_trained_net():
    """Per-stage block counts build the net they name; pruning keeps each stage's first blocks, so a net whose dropped
    block is the identity (its last BatchNorm zeroed: the body adds nothing) gives the same outputs once pruned."""
    import dataclasses

    from marsopnav.model.errors import ModelConfigError
    from marsopnav.model.network import prunable, prune_state_dict

    source = model_config("marsnet-lite", (64, 64), blocks_per_stage=(2, 1, 1))
    target = dataclasses.replace(source, blocks_per_stage=(1, 1, 1))
    torch.manual_seed(0)
    net = MarsNet(source).eval()
    assert len(net.features) == 3 * 3 + 4
    with torch.no_grad():
        for p in net.parameters():  # a non-trivial net: the head and every layer random
            p.normal_(0.0, 0.3)
        last_bn = [m for m in net.features[4].body if isinstance(m, torch.nn.BatchNorm2d)][-1]
        last_bn.weight.zero_()  # stage 1's second block -> the identity
        last_bn.bias.zero_()
    assert prunable(source, target) and not prunable(target, source)
    small = MarsNet(target).eval()
    small.load_state_dict(prune_state_dict(net.state_dict(), source, target))
    x = torch.rand(2, 1, 64, 64) * 200
    with torch.no_grad():
        a, b = net.forward_prepared(net.prepare(x)), small.forward_prepared(small.prepare(x))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert abs(float(a[0][0, 0]) - 31.5) > 1.0  # the head is not at its start, so the check compares something
    for bad in ((1, 2), (1, -1, 1)):
        with pytest.raises(ModelConfigError, match="blocks_per_stage"):
            model_config("marsnet-lite", (64, 64), blocks_per_stage=bad)


def test_flips_and_rotations_move_the_labels_with_the_disk(tiny):
    """On a rendered frame: each dihedral transform moves the disk's intensity centroid exactly where
    ``dihedral_labels`` moves a point (the pixel convention: x spans [-0.5, W - 0.5]), and the training path
    (transforming the pooled image) equals pooling the transformed frame."""
    from marsopnav.model.train import _augment, prepare_images

    samples = load_samples([tiny])
    image, label = samples.images[0].astype(np.float64), samples.labels[0]

    def centroid(im):
        jj, ii = np.indices(im.shape)
        return np.array([(im * ii).sum(), (im * jj).sum()]) / im.sum()

    c0 = centroid(image)
    assert np.hypot(*(c0 - label[:2])) < label[2], "the frame shows the labelled disk"
    model = MarsNet(model_config("marsnet-lite", image.shape, scale_dn=255.0))
    pooled = prepare_images(model, [image])
    seen = set()
    for code in range(dihedral_count(image.shape)):
        mirror, turns = dihedral_params(code, image.shape)
        moved = np.ascontiguousarray(dihedral_image(image, mirror, turns))
        seen.add(moved.tobytes())
        np.testing.assert_allclose(centroid(moved), dihedral_labels(c0, mirror, turns, image.shape), atol=1e-9)
        x, y = _augment(pooled, label[None].copy(), np.array([code]), image.shape)
        np.testing.assert_allclose(x[0].numpy(), prepare_images(model, [moved])[0].numpy(), atol=1e-6)
        np.testing.assert_allclose(y[0, :2], dihedral_labels(label[:2], mirror, turns, image.shape), atol=1e-12)
        assert y[0, 2] == label[2]
    assert len(seen) == 8, "the eight transforms of a square frame are distinct"
    # Non-square frames keep their shape: only the mirror and the half turn.
    assert dihedral_count((48, 64)) == 4
    assert dihedral_labels([0.0, 0.0], False, 2, (48, 64)).tolist() == [63.0, 47.0]


def test_a_short_run_learns(tiny, tmp_path):
    """Without augmentation or dropout, 40 epochs on 15 frames bring the training Huber loss to a tenth of what
    predicting the mean label would score (learning happens, not just a constant fit)."""
    from marsopnav.model.train import TrainOptions, train

    samples = load_samples([tiny])
    mean_label = np.repeat(samples.labels.mean(0)[None], len(samples.labels), axis=0)
    base = (
        torch.nn.functional.huber_loss(torch.from_numpy(samples.labels), torch.from_numpy(mean_label), reduction="none")
        .sum(1)
        .mean()
        .item()
    )
    res = train(
        TrainOptions(
            data_dirs=(str(tiny),),
            out_dir=str(tmp_path / "learn"),
            epochs=40,
            lr=3e-3,
            val_fraction=0.25,
            augment=False,
            export=False,
            progress=False,
            workers=1,
            model_overrides={"dropout": 0.0},
        )
    )
    first, last = res.metrics[0]["train_huber"], res.metrics[-1]["train_huber"]
    assert last < base / 10, (base, first, last)
    assert last < first / 10, (first, last)


def test_resume_equals_an_uninterrupted_run(tiny, tmp_path):
    from marsopnav.model.train import CHECKPOINT, TrainOptions, train

    common = dict(data_dirs=(str(tiny),), val_fraction=0.25, export=False, progress=False, workers=1, seed=3)
    train(TrainOptions(out_dir=str(tmp_path / "a"), epochs=3, **common))
    train(TrainOptions(out_dir=str(tmp_path / "b"), epochs=1, **common))
    train(TrainOptions(out_dir=str(tmp_path / "b"), epochs=3, resume=True, **common))
    a = torch.load(tmp_path / "a" / CHECKPOINT, weights_only=False)
    b = torch.load(tmp_path / "b" / CHECKPOINT, weights_only=False)
    assert a["epoch"] == b["epoch"] == 3
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    assert [m["val_loss"] for m in a["metrics"]] == [m["val_loss"] for m in b["metrics"]]


def test_run_directory_and_three_engines_agree(run, tiny):
    for name in (
        "model.onnx",
        "model-int8.onnx",
        "model.pt",
        "metrics.jsonl",
        "curves.png",
        "model_card.json",
        "checkpoints/last.pt",
    ):
        assert (run / name).is_file(), name
    card = json.loads((run / "model_card.json").read_text())
    assert card["datasets"][0]["manifest_sha256"] and card["split"]["val_episodes"]
    assert card["export"]["opset"] >= 17 and card["export"]["parity"]["ok"]
    # The int8 model is graded on every validation frame, not the parity subset.
    assert card["export"]["int8"]["graded_images"] == card["split"]["val_samples"]
    assert not card["export"]["int8"]["graded_in_sample"]
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 4

    from marsopnav.model.inference import load_predictor

    samples = load_samples([tiny])
    images = np.stack(samples.images)
    out = {
        e: load_predictor(run / "model.onnx", engine=e).predict(images, coarse=True)
        for e in ("torch", "onnxruntime", "opencv")
    }
    assert "coarse_center_x_px" in out["torch"], "the tiny run refines its circle (the shards carry intrinsics)"
    for e in ("onnxruntime", "opencv"):
        for k, v in out[e].items():
            # 1e-3 in log-variance is 5e-4 relative in sigma.
            tol = 5e-4 * out["torch"][k] if "sigma" in k else PARITY_PX
            assert np.all(np.abs(v - out["torch"][k]) <= tol), (e, k)
    assert out["torch"]["center_x_px"].shape == (len(images),)
    # A colour frame (R, G, B) is its channel mean.
    rgb = np.repeat(samples.images[0][:, :, None], 3, axis=2)
    p = load_predictor(run / "model.onnx").predict(rgb)
    assert abs(p["center_x_px"][0] - out["onnxruntime"]["center_x_px"][0]) < 1e-4
    assert np.array_equal(to_grey(rgb), samples.images[0].astype(np.float32))


def test_export_model_writes_the_same_model_from_a_checkpoint(run, tiny, tmp_path):
    """``export-model`` turns a run's ``model.pt`` into the same ONNX model without training (its config carries the
    calibration), checks the three engines, writes the int8 model graded on every valid frame of ``--data``, and
    copies the run's card with the new export section."""
    from marsopnav.model import load_predictor

    out = tmp_path / "exported"
    code, _, err = invoke("export-model", run / "model.pt", "--out", out, "--data", tiny)
    assert code == 0, err[-3000:]
    for name in ("model.onnx", "model-int8.onnx", "model.pt", "model_card.json"):
        assert (out / name).is_file(), name
    card = json.loads((out / "model_card.json").read_text())
    assert card["export"]["parity"]["ok"] and card["export"]["source_checkpoint"] == "model.pt"
    assert card["export"]["int8"]["graded_images"] == len(load_samples([tiny]).labels)
    assert card["export"]["int8"]["graded_in_sample"] and "in sample" in card["export"]["int8"]["graded_on"]
    assert card["split"] == json.loads((run / "model_card.json").read_text())["split"]
    x = np.stack(load_samples([tiny]).images[:8]).astype(np.float32)[:, None]
    a = load_predictor(run / "model.onnx").predict_raw(x)
    b = load_predictor(out / "model.onnx").predict_raw(x)
    np.testing.assert_allclose(b[0], a[0], atol=PARITY_PX)
    np.testing.assert_allclose(b[1], a[1], atol=PARITY_PX)


def test_export_model_refuses_bad_inputs_before_writing_anything(run, tiny, tmp_path):
    """Exit 2 with the file named, and no output directory: a missing file, a file that is no checkpoint (text, a
    list, a dict without a config), a training checkpoint (saved before the calibration: the message points to the
    run's model.pt), a data directory without shards, frames of another sensor, a missing --card."""
    text = tmp_path / "notes.pt"
    text.write_text("# not a checkpoint\n")
    torch.save([1, 2, 3], tmp_path / "list.pt")
    torch.save({"model": {}}, tmp_path / "noconfig.pt")
    noshards = tmp_path / "noshards"
    noshards.mkdir()
    shutil.copyfile(tiny / "manifest.json", noshards / "manifest.json")

    def physical(row):
        return {**row, "sensor_mode": "physical", "sensor": json.dumps({"bit_depth": 12, "black_offset_dn": 64})}

    other = rewrite_dataset(tiny, tmp_path / "cmos", physical)
    pt = run / "model.pt"
    checks = [
        ((tmp_path / "missing.pt", "--data", tiny), "missing.pt: no such checkpoint file"),
        ((text, "--data", tiny), "notes.pt: not a marsopnav checkpoint"),
        ((tmp_path / "list.pt", "--data", tiny), "got list"),
        ((tmp_path / "noconfig.pt", "--data", tiny), "got a dict with keys ['model']"),
        ((run / "checkpoints" / "last.pt", "--data", tiny), "a training checkpoint (epoch 4"),
        ((run / "checkpoints" / "last.pt", "--data", tiny), f"export the run's model.pt ({run / 'model.pt'})"),
        ((pt, "--data", noshards), "no shards"),
        ((pt, "--data", other), "physical sensor mode, 12-bit"),
        ((pt, "--data", tiny, "--card", tmp_path / "nocard.json"), "--card"),
        ((pt, "--data", tiny, "--calibration-frames", 0), "--calibration-frames 0"),
    ]
    for k, (args, needle) in enumerate(checks):
        out = tmp_path / f"out{k}"
        code, _, err = invoke("export-model", *args, "--out", out)
        assert code == 2, (args, code, err[-2000:])
        assert needle in " ".join(err.split()), (args, err[-2000:])
        assert not out.exists(), args


def test_a_failed_parity_check_is_an_error(run, tiny, tmp_path, monkeypatch):
    """Engines that disagree beyond the tolerance (here a tolerance no graph can meet) fail the export: exit 1, and
    the exported file is removed."""
    from marsopnav.model import export

    monkeypatch.setattr(export, "PARITY_TOL", {"mean_px": -1.0, "log_var_px2": -1.0})
    out = tmp_path / "exported"
    code, _, err = invoke("export-model", run / "model.pt", "--out", out, "--data", tiny, "--calibration-frames", 8)
    assert code == 1, err[-2000:]
    assert "disagree with torch beyond the tolerance" in " ".join(err.split()) and "8 --data frames" in " ".join(
        err.split()
    )
    assert not (out / "model.onnx").exists() and not (out / "model-int8.onnx").exists()


def test_the_int8_model_keeps_the_first_conv_and_the_head_in_float(run):
    """In the run's int8 model the first convolution and the head's Gemm read float32 initializers (not the output of
    a DequantizeLinear), and every other convolution reads dequantized int8 weights."""
    import onnx

    from marsopnav.model.export import float_nodes

    keep = float_nodes(run / "model.onnx")
    graph = onnx.load(str(run / "model-int8.onnx")).graph
    inits = {i.name: i for i in graph.initializer}
    producer = {o: n for n in graph.node for o in n.output}
    nodes = {n.name: n for n in graph.node}
    assert len(keep) == 2 and {nodes[k].op_type for k in keep} == {"Conv", "Gemm"}
    for k in keep:
        w = nodes[k].input[1]
        assert w in inits and w not in producer and inits[w].data_type == onnx.TensorProto.FLOAT, k
    others = [n for n in graph.node if n.op_type == "Conv" and n.name not in keep]
    assert others and all(producer[n.input[1]].op_type == "DequantizeLinear" for n in others)


def test_predict_and_evaluate_commands(run, tiny, tmp_path):
    import cv2
    import pyarrow.parquet as pq

    code, _, err = invoke("predict", tiny, "--model", run / "model.onnx", "--out", tmp_path / "p.parquet")
    assert code == 0, err
    t = pq.read_table(tmp_path / "p.parquet").to_pydict()
    assert len(t["sample_id"]) == 20 and set(t["engine"]) == {"onnxruntime"}
    for k in (
        "center_x_px",
        "center_y_px",
        "radius_px",
        "sigma_center_x_px",
        "sigma_center_y_px",
        "sigma_radius_px",
        "latency_ms",
    ):
        assert np.isfinite(t[k]).all(), k
    samples = load_samples([tiny])
    cv2.imwrite(str(tmp_path / "f.png"), samples.images[0])
    code, out, err = invoke("predict", tmp_path / "f.png", "--model", run, "--engine", "opencv", "--json")
    assert code == 0, err
    row = json.loads(out)
    assert abs(row["center_x_px"] - t["center_x_px"][0]) < 1e-3 and row["engine"] == "opencv"
    code, _, err = invoke("evaluate", tiny, "--model", run / "model.onnx", "--report", tmp_path / "rep")
    assert code == 0, err
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert rep["samples"] == 20 and len(rep["calibration"]["within_1_sigma"]) == 3
    assert "drawn.sensor.gaussian" in rep["binned"] and (tmp_path / "rep" / "z_histogram.png").is_file()
    # The refining model's report also gives the backbone's own circle, which the refinement changed.
    assert rep["coarse"] and rep["coarse"]["rmse_px"] != rep["rmse_px"]
    assert (tmp_path / "rep" / "summary.md").read_text().startswith("# MarsNet evaluation")


def test_bad_inputs_exit_2_with_a_message(run, tiny, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    checks = [
        (("train", empty, "--out", tmp_path / "r1"), "no manifest.json"),
        (("train", tiny, "--out", tmp_path / "r2", "--model", "resnet"), "--model 'resnet'"),
        (("train", tiny, "--out", run, "--resume", "--model", "marsnet"), "another configuration"),
        # The input normalisation is part of the run: a resume with the fixed black level is refused.
        (("train", tiny, "--out", run, "--resume", "--fixed-black"), "differs in estimate_black"),
        (("train", tiny, "--out", run), "already holds a run"),
        (("train", tiny, "--out", tmp_path / "r6", "--blocks-per-stage", "1,x,3"), "expected integers"),
        (("train", tiny, "--out", tmp_path / "r7", "--blocks-per-stage", "1,2"), "one per width (3 widths)"),
    ]
    invalid = rewrite_dataset(tiny, tmp_path / "invalid", lambda row: {**row, "valid": False})
    checks.append((("train", invalid, "--out", tmp_path / "r3"), "no valid samples (20 invalid"))

    def shrink(row):
        from marsopnav.datasets import codec

        small = np.ascontiguousarray(codec.decode(row["image"], row["image_shape"], row["image_dtype"])[::2, ::2])
        return {**row, "image": codec.encode(small), "image_shape": [32, 32]}

    small = rewrite_dataset(tiny, tmp_path / "small", shrink)
    checks.append((("train", tiny, small, "--out", tmp_path / "r4"), "32 x 32 px (W x H), expected 64 x 64"))
    checks.append((("evaluate", small, "--model", run, "--report", tmp_path / "e"), "takes 64 x 64 px"))
    for args, needle in checks:
        code, _, err = invoke(*args)
        assert code == 2, (args, code, err[-2000:])
        assert needle in " ".join(err.split()), (args, err[-2000:])
    # The installed script maps the error to exit 2 the same way.
    r = cli("train", empty, "--out", tmp_path / "r5")
    assert r.returncode == 2 and "no manifest.json" in r.stderr


@pytest.fixture(scope="module")
def limb_frame():
    """One 128 x 128 Basilisk-mode frame of the default scene (phase 90 deg, radius 42 px) and its labels."""
    import marsopnav

    over = {
        "camera.resolution_px": [128, 128],
        "render.spp": 4,
        "scene.mesh_level": 5,
        "scene.albedo_map": "none",
        "sensor.preset": "paper-basilisk",
        "sensor.gaussian": 1.0,
        "sensor.blur": 3.0,
    }
    frame = marsopnav.render_image(None, overrides=over)
    return frame.raw, frame.labels


def test_the_limb_refinement_finds_the_rendered_limb(limb_frame):
    """From a coarse circle 3-4 px off, the horizon fit lands on the labelled CAD circle of a rendered frame within
    0.8 px (x) and 0.4 px (y, r): what is left is the systematic error the learned bias correction removes in a
    trained model (the oblate limb against the spherical label, 0.25 px here, and Basilisk's zeroing of faint
    values, which eats the outer half of the dim limb near the cusps and pulls the edge inwards there), while the
    coarse circle was 3-4 px off. The fit's covariance is that of a well-lit half limb: sub-pixel."""
    import math

    from marsopnav.model.refine import LimbRefiner

    raw, labels = limb_frame
    f = 64 / math.tan(math.radians(27.5))  # the default camera: 55 deg across 128 px
    ref = LimbRefiner((128, 128), (f, f, 63.5, 63.5), (8.0, 4.0, 2.5), 2)
    truth = torch.tensor([[labels["center_x_px"], labels["center_y_px"], labels["radius_px"]]], dtype=torch.float32)
    pooled = torch.nn.functional.avg_pool2d((torch.from_numpy(raw.astype(np.float32)) - 15.0)[None, None] / 240, 2)
    for offset in ([3.0, -2.0, 2.0], [-4.0, 3.0, -3.0]):
        coarse = truth + torch.tensor([offset])
        mean, cov, fit, _ = ref(pooled, coarse, torch.log(torch.full((1, 3), 16.0)))
        err = (fit - truth)[0].numpy()
        assert abs(err[0]) < 0.8 and abs(err[1]) < 0.4 and abs(err[2]) < 0.4, err
        sigma = torch.sqrt(torch.diagonal(cov, dim1=1, dim2=2))[0].numpy()
        assert np.all(sigma < 0.5) and np.all(np.abs((mean - fit)[0].numpy()) < 0.05), (sigma, mean, fit)
    # An empty frame: no evidence, so the refinement adds nothing: the coarse circle and its sigmas come back.
    mean, cov, fit, _ = ref(torch.zeros_like(pooled), truth, torch.log(torch.full((1, 3), 16.0)))
    assert torch.isfinite(mean).all() and torch.isfinite(cov).all() and torch.isfinite(fit).all()
    np.testing.assert_allclose(mean.numpy(), truth.numpy(), atol=1e-3)
    np.testing.assert_allclose(torch.diagonal(cov, dim1=1, dim2=2).numpy(), 16.0, rtol=1e-3)


def test_a_model_refuses_frames_of_another_sensor(run, tiny, tmp_path):
    """A model trained on 8-bit Basilisk-mode shards refuses (exit 2, naming the sensor mode and bit depth)
    shards of the physical 12-bit sensor in evaluate and predict."""

    def physical(row):
        return {**row, "sensor_mode": "physical", "sensor": json.dumps({"bit_depth": 12, "black_offset_dn": 64})}

    other = rewrite_dataset(tiny, tmp_path / "cmos", physical)
    for args in (("evaluate", other, "--model", run, "--report", tmp_path / "e"), ("predict", other, "--model", run)):
        code, _, err = invoke(*args)
        text = " ".join(err.split())
        assert code == 2 and "physical sensor mode, 12-bit" in text and "basilisk sensor mode, 8-bit" in text, err


def test_the_shipped_default_model():
    """The packaged marsnet-lite loads on every engine, takes 512 x 512 DN, and its card names its training data."""
    from marsopnav.model import default_model_path, load_predictor

    path = default_model_path()
    assert path.is_file() and path.stat().st_size < 10e6
    card = json.loads(path.with_name(path.stem + ".model_card.json").read_text())
    assert card["model"] == "marsnet-lite" and card["datasets"][0]["manifest_sha256"]
    frame = np.full((512, 512), 15, np.uint8)
    frame[200:300, 180:320] = 200
    out = {e: load_predictor(engine=e).predict(frame, coarse=True) for e in ("onnxruntime", "opencv", "torch")}
    assert load_predictor().input_shape_px == (512, 512) and load_predictor().refines
    for e in ("opencv", "torch"):
        assert abs(out[e]["center_x_px"][0] - out["onnxruntime"]["center_x_px"][0]) < PARITY_PX
    assert all(np.isfinite(v).all() and v.shape == (1,) for v in out["onnxruntime"].values())
    # The black level comes from the image itself: another dark pedestal (here +10 DN) changes nothing.
    lifted = load_predictor().predict(frame + np.uint8(10))
    assert all(abs(lifted[k][0] - out["onnxruntime"][k][0]) < 1e-4 for k in lifted), (lifted, out["onnxruntime"])
