"""ONNX export of a trained MarsNet, the three-engine parity check, and the int8 model.

Export (REFERENCE section 6, torch 2.13): eval mode, ``torch.onnx.export(dynamo=True, external_data=False)``, opset
18, only the batch dimension dynamic. One input ``image_dn`` ``(B, 1, H, W)`` float32 raw DN; two outputs
``mean_px`` ``(B, 3)`` and ``log_var_px2`` ``(B, 3)`` (x, y, r), and for a model with the limb refinement also
the backbone's own ``coarse_mean_px`` and ``coarse_log_var_px2``. The model's configuration (input size, the
normalisation, the calibration) travels in the file's metadata under :data:`METADATA_KEY`, so a predictor needs only
the ``.onnx``.

Parity: torch, onnxruntime and OpenCV DNN must agree within :data:`PARITY_TOL` (1e-3 px on the mean, 1e-3 on the
log-variance: float32 arithmetic in a different operation order differs by about 1e-5 px at these magnitudes, so
1e-3 is loose enough for any correct graph and far below anything that matters to navigation).

The int8 model is onnxruntime's static quantization (QDQ, per-channel int8 weights of the backbone's convolutions,
uint8 activations, min-max ranges), calibrated on training-like images; the first convolution and the head stay
float32 (:func:`float_nodes`), and so does the limb refinement (its Sobel gradient and its moment products need the
digits: an 8-bit gradient or moment would cost the fit its sub-pixel accuracy; it has no Conv or Gemm, the only
operators quantized). Why those two: the head's six outputs share one per-tensor activation scale, so an 8-bit
output step is 1/255 of the range spanned by the centre, the radius and the log-variances together (several px);
and the first convolution's input is the normalised image itself, whose min-max range one unusual calibration frame
can stretch (with all 166 frames of a 40-episode paper-table6 render the held-out radius RMSE was 51 px, with 64 of
them 4 px, with the first convolution in float32 3.8 px against fp32's 3.7). Its accuracy change is measured and
reported. It runs in onnxruntime only (OpenCV DNN does not load every QDQ pattern).
"""

from __future__ import annotations

import json
import os
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from .errors import CheckpointError, ModelConfigError, ModelFileError, ParityError
from .network import MarsNet

METADATA_KEY = "marsopnav.model_config"
INPUT_NAME = "image_dn"
OUTPUT_NAMES = ("mean_px", "log_var_px2")
#: The backbone's outputs, also exported by a model with the limb refinement.
COARSE_OUTPUT_NAMES = ("coarse_mean_px", "coarse_log_var_px2")
OPSET = 18
PARITY_TOL = {"mean_px": 1e-3, "log_var_px2": 1e-3}
#: Operators given int8 weights; BatchNorm follows a LeakyReLU here, so it cannot fold into a convolution and stays
#: float. (The refinement's MatMuls, its Sobel gradient among them, are left float, and so are the first convolution
#: and the head, :func:`float_nodes`; see the module docstring.)
QUANTIZED_OPS = ("Conv", "Gemm")


def float_nodes(model_path) -> list[str]:
    """The nodes of the ONNX model at ``model_path`` that the int8 model keeps in float32: the first convolution
    (in graph order, which is topological) and every Gemm (the head)."""
    import onnx

    nodes = onnx.load(str(model_path)).graph.node
    first_conv = [n.name for n in nodes if n.op_type == "Conv"][:1]
    return first_conv + [n.name for n in nodes if n.op_type == "Gemm"]


def export_onnx(model: MarsNet, path: Path) -> Path:
    """Write ``model`` as a self-contained ONNX file at ``path`` (atomically); returns ``path``."""
    try:
        import onnxscript  # noqa: F401  (the dynamo exporter needs it)
    except ImportError:
        raise ModelConfigError(
            "ONNX export needs the packages onnx and onnxscript: pip install 'marsopnav[dev]'"
        ) from None
    from marsopnav.renderer.imageio import atomic_path

    model = model.cpu().eval()
    h, w = model.config.input_shape_px
    example = torch.zeros(2, 1, h, w)
    with warnings.catch_warnings():  # torch.export's own deprecation notices, not about this model
        warnings.simplefilter("ignore", FutureWarning)
        program = torch.onnx.export(
            model,
            (example,),
            None,
            dynamo=True,
            external_data=False,
            verbose=False,
            input_names=[INPUT_NAME],
            output_names=list(OUTPUT_NAMES) + (list(COARSE_OUTPUT_NAMES) if model.refiner is not None else []),
            opset_version=OPSET,
            dynamic_shapes=({0: torch.export.Dim("batch")},),
        )
    program.model.metadata_props[METADATA_KEY] = json.dumps(model.config.to_json())
    path = Path(path)
    with atomic_path(path) as tmp:
        staged = tmp.with_name(tmp.name + ".onnx")
        try:
            program.save(str(staged))
            strip_source_locations(staged, tmp)
        finally:
            staged.unlink(missing_ok=True)
    return path


def strip_source_locations(src: Path, dst: Path) -> None:
    """Copy the ONNX file ``src`` to ``dst`` without the per-node metadata and doc strings that ``torch.onnx``
    records (Python stack traces naming the exporting machine's files); the graph and its weights are unchanged."""
    import onnx

    proto = onnx.load(str(src))
    for graph in [proto.graph, *(f for f in proto.functions)]:
        for node in graph.node:
            node.doc_string = ""
            del node.metadata_props[:]
    onnx.save(proto, str(dst))


def read_config_json(path: Path) -> dict:
    """The model configuration stored in an exported ONNX file's metadata."""
    import onnxruntime as ort

    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    try:
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types for a bad file
        raise ModelFileError(f"{path}: not a loadable ONNX model ({type(exc).__name__}: {exc})") from None
    meta = sess.get_modelmeta().custom_metadata_map
    if METADATA_KEY not in meta:
        raise ModelFileError(
            f"{path}: an ONNX model without marsopnav metadata ({METADATA_KEY}); export it with marsopnav train"
        )
    return json.loads(meta[METADATA_KEY])


class _Calibration:
    """onnxruntime's calibration reader over a list of raw images, each converted to float32 only when read (no
    second float copy of the whole set)."""

    def __init__(self, images):
        self.items = ({INPUT_NAME: np.asarray(im, np.float32)[None, None]} for im in images)

    def get_next(self):
        return next(self.items, None)


def quantize_int8(fp32_path: Path, int8_path: Path, calibration_images) -> Path:
    """Static int8 quantization of ``fp32_path`` calibrated on ``calibration_images`` (raw ``(H, W)`` DN)."""
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    from marsopnav.renderer.imageio import atomic_path

    int8_path = Path(int8_path)
    pre = int8_path.with_name(f".{int8_path.stem}.pre-{os.getpid()}.onnx")
    try:
        quant_pre_process(str(fp32_path), str(pre), skip_symbolic_shape=True)
        with atomic_path(int8_path) as tmp:
            staged = tmp.with_name(tmp.name + ".onnx")
            try:
                quantize_static(
                    str(pre),
                    str(staged),
                    _Calibration(calibration_images),
                    quant_format=QuantFormat.QDQ,
                    per_channel=True,
                    weight_type=QuantType.QInt8,
                    activation_type=QuantType.QUInt8,
                    calibrate_method=CalibrationMethod.MinMax,
                    op_types_to_quantize=list(QUANTIZED_OPS),
                    nodes_to_exclude=float_nodes(pre),
                )
                staged.rename(tmp)
            finally:
                staged.unlink(missing_ok=True)
    finally:
        pre.unlink(missing_ok=True)
    return int8_path


def export_run(
    model: MarsNet,
    out_dir: Path,
    val_images,
    train_images,
    val_labels_px,
    quantize: bool = True,
    say=print,
    grade_images=None,
    grade_labels_px=None,
    grade_name: str = "validation split (out of sample)",
    parity_name: str = "validation",
    in_sample: bool = False,
) -> dict:
    """Export ``model`` into ``out_dir/model.onnx``, check the engines on ``val_images`` (``parity_name`` says what
    they are), and (``quantize``) write ``out_dir/model-int8.onnx`` calibrated on ``train_images`` and graded
    against fp32 on ``grade_images`` with ``grade_labels_px`` (default: ``val_images``, ``val_labels_px``), named
    ``grade_name`` in the card (``in_sample``: the graded frames are the calibration frames). Returns the model
    card's ``export`` section.

    Engines that disagree beyond :data:`PARITY_TOL` raise :class:`marsopnav.model.errors.ParityError` (exit 1) and
    remove the exported file, so no model that failed its check is left to be used."""
    from .inference import load_predictor

    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    onnx_path = export_onnx(model, out_dir / "model.onnx")
    info = {
        "onnx": onnx_path.name,
        "opset": OPSET,
        "bytes": onnx_path.stat().st_size,
        "export_s": time.perf_counter() - t0,
        "dynamic_axes": ["batch"],
    }
    images = np.stack([np.asarray(im, np.float32) for im in val_images])[:, None]
    preds = {}
    for engine in ("torch", "onnxruntime", "opencv"):
        preds[engine] = load_predictor(onnx_path, engine=engine).predict_raw(images)
    parity = {}
    for engine in ("onnxruntime", "opencv"):
        parity[engine] = {
            name: float(np.abs(preds[engine][k] - preds["torch"][k]).max()) for k, name in enumerate(OUTPUT_NAMES)
        }
    ok = all(parity[e][n] <= PARITY_TOL[n] for e in parity for n in OUTPUT_NAMES)
    info["parity"] = {
        "images": int(len(images)),
        "images_from": parity_name,
        "max_abs_diff_vs_torch": parity,
        "tolerance": PARITY_TOL,
        "ok": ok,
    }
    summary = ", ".join(f"{e} {parity[e]['mean_px']:.1e} px / {parity[e]['log_var_px2']:.1e}" for e in parity)
    if not ok:
        onnx_path.unlink(missing_ok=True)
        raise ParityError(
            f"{onnx_path}: the engines disagree with torch beyond the tolerance (mean {PARITY_TOL['mean_px']:g} px, "
            f"log-variance {PARITY_TOL['log_var_px2']:g}) on {len(images)} {parity_name} images: {summary}; the "
            "exported file was removed"
        )
    say(f"exported {onnx_path} ({info['bytes'] / 1e6:.2f} MB); parity on {len(images)} {parity_name} images: {summary}")
    if quantize:
        int8 = quantize_int8(onnx_path, out_dir / "model-int8.onnx", train_images)
        if grade_images is not None and len(grade_images):
            grade = np.stack([np.asarray(im, np.float32) for im in grade_images])[:, None]
            truth = np.asarray(grade_labels_px, dtype=np.float64)
        else:
            grade, truth = images, np.asarray(val_labels_px, dtype=np.float64)
        q = load_predictor(int8, engine="onnxruntime").predict_raw(grade)
        fp32 = load_predictor(onnx_path, engine="onnxruntime").predict_raw(grade)
        rmse = lambda m: np.sqrt(np.mean((m - truth) ** 2, axis=0)).tolist()  # noqa: E731
        info["int8"] = {
            "onnx": int8.name,
            "bytes": int8.stat().st_size,
            "calibration_images": len(train_images),
            "graded_images": int(len(grade)),
            "graded_on": grade_name,
            "graded_in_sample": bool(in_sample),
            "rmse_px_fp32": rmse(fp32[0]),
            "rmse_px_int8": rmse(q[0]),
            "max_abs_diff_mean_px": float(np.abs(q[0] - fp32[0]).max()),
        }
        say(
            f"int8 model {int8} ({info['int8']['bytes'] / 1e6:.2f} MB): RMSE x, y, r on {len(grade)} frames of the "
            f"{grade_name} {', '.join(f'{v:.2f}' for v in info['int8']['rmse_px_int8'])} px (fp32 "
            f"{', '.join(f'{v:.2f}' for v in info['int8']['rmse_px_fp32'])} px)"
        )
    return info


#: Default cap on the ``--data`` frames ``export-model`` reads (int8 calibration, grading, parity): 200 frames of
#: 512 x 512 px are 200 MB as float32, and onnxruntime's min-max ranges settle well before that.
CALIBRATION_FRAMES = 200


def _valid_count(directory) -> int:
    """Valid rows of a dataset directory's shards, read from the ``valid`` column alone (no image decoded)."""
    import pyarrow.parquet as pq

    from marsopnav.datasets.shards import shard_files

    return sum(
        sum(map(bool, pq.read_table(f, columns=["valid"]).column("valid").to_pylist())) for f in shard_files(directory)
    )


def read_calibration_frames(data_dirs, config, count: int = CALIBRATION_FRAMES):
    """Up to ``count`` valid frames of ``data_dirs``, evenly spaced over all their valid frames in order (so spread
    over the episodes), as stored (colour as grey), and their labels ``(N, 3)`` px. Only the picked frames are kept
    in memory. Refused (exit 2): a directory that is not a dataset with shards or has no valid frame, frames of
    another size than the model's, frames of another sensor (:func:`marsopnav.model.data.check_sensor`)."""
    from .data import LABELS, DatasetSamples, check_sensor, to_grey
    from .errors import TrainingDataError
    from .train import bias_frames

    if count < 1:
        raise ModelConfigError(f"--calibration-frames {count}: must be >= 1")
    readers = [DatasetSamples(d) for d in data_dirs]  # each a dataset with shards and the label columns
    counts = [_valid_count(r.directory) for r in readers]
    for r, n in zip(readers, counts):
        if n == 0:
            raise TrainingDataError(f"{r.directory}: no valid samples (out of frame, in shadow or unlit)")
    picks = set(bias_frames(np.arange(sum(counts)), count).tolist())
    last = max(picks)
    h, w = config.input_shape_px
    images, labels, rank = [], [], 0
    for r in readers:
        checked = set()
        for image, lab in r:
            sensor = (lab["sensor_mode"], lab["sensor"])
            if sensor not in checked:
                check_sensor(config, *sensor, where=f"{r.directory}: sample {lab['sample_id']}")
                checked.add(sensor)
            image = to_grey(image) if np.ndim(image) == 3 else np.asarray(image)
            if image.shape != (h, w):
                raise TrainingDataError(
                    f"{r.directory}: sample {lab['sample_id']} is {image.shape[1]} x {image.shape[0]} px (W x H), "
                    f"but the model {config.name} takes {w} x {h} px"
                )
            if rank in picks:
                images.append(image)
                labels.append([lab[k] for k in LABELS])
            rank += 1
            if rank > last:
                break
        if rank > last:
            break
    return images, np.asarray(labels, dtype=np.float64).reshape(-1, 3)


def card_beside(checkpoint: Path) -> Path | None:
    """The model card beside a checkpoint (``model_card.json`` or ``<stem>.model_card.json``), or None."""
    beside = [checkpoint.with_name("model_card.json"), checkpoint.with_name(checkpoint.stem + ".model_card.json")]
    return next((c for c in beside if c.is_file()), None)


def export_checkpoint(
    checkpoint: Path, out_dir: Path, data_dirs, card_path=None, say=print, frames: int = CALIBRATION_FRAMES
) -> dict:
    """Export a run's final checkpoint (``model.pt``: its config carries the calibration) without training: write
    ``out_dir/model.onnx``, ``model-int8.onnx`` (calibrated on up to ``frames`` valid frames of ``data_dirs``
    spread over them, training-like frames, and graded on the same frames, so in sample), ``model.pt`` (a copy, for
    the torch engine) and, from ``card_path`` (default: :func:`card_beside` the checkpoint, if there is one),
    ``model_card.json`` with its ``export`` section replaced. The parity check runs on 32 of those frames. Returns
    the ``export`` section.

    Everything is checked before anything is written (exit 2): the checkpoint (a training checkpoint is refused:
    :func:`marsopnav.model.network.load_marsnet`), ``card_path``, and the data (shards, sizes, sensor)."""
    import shutil

    from .network import load_marsnet
    from .train import bias_frames

    checkpoint, out_dir = Path(checkpoint), Path(out_dir)
    model = load_marsnet(checkpoint, final=True)
    if card_path is not None:
        card_path = Path(card_path)
        if not card_path.is_file():
            raise CheckpointError(f"--card {card_path}: no such model card file")
    else:
        card_path = card_beside(checkpoint)
        if card_path is None:
            say(
                f"note: no model card beside {checkpoint} (model_card.json or {checkpoint.stem}.model_card.json): "
                "none is written; pass --card to copy one"
            )
    try:
        card = None if card_path is None else json.loads(card_path.read_text())
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"{card_path}: not a readable model card ({exc})") from None
    images, labels = read_calibration_frames(list(data_dirs), model.config, frames)
    names = ", ".join(Path(d).name for d in data_dirs)
    say(f"{len(images)} frames of {names} for the int8 calibration, its grading and the parity check")
    parity = bias_frames(np.arange(len(images)), 32)
    out_dir.mkdir(parents=True, exist_ok=True)
    if checkpoint.resolve() != (out_dir / "model.pt").resolve():  # the torch engine's weights, beside model.onnx
        shutil.copyfile(checkpoint, out_dir / "model.pt")
    info = export_run(
        model,
        out_dir,
        [images[i] for i in parity],
        images,
        labels[parity],
        say=say,
        grade_images=images,
        grade_labels_px=labels,
        grade_name=f"int8 calibration frames of {names} (in sample)",
        parity_name=f"--data frames of {names}",
        in_sample=True,
    )
    info["source_checkpoint"] = checkpoint.name
    info["int8"]["calibration_dirs"] = [str(d) for d in data_dirs]
    if card is not None:
        card["export"] = info
        (out_dir / "model_card.json").write_text(json.dumps(card, indent=2) + "\n")
    return info
