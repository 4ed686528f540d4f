"""The learning stage's Python API: ``marsopnav.train`` and ``marsopnav.predict`` (``marsopnav._LAZY``), the same
calls the command line makes, with the same errors (:class:`marsopnav.UserInputError`, exit code 2, for bad options
and data; :class:`marsopnav.DataError` for unreadable files)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def train(data_dirs, out, model: str = "marsnet-lite", progress: bool = False, **options):
    """Train MarsNet on the shards of ``data_dirs`` (one directory or a list) into the run directory ``out``, as
    ``marsopnav train`` does; ``options`` are the :class:`marsopnav.model.train.TrainOptions` fields (``epochs``,
    ``batch``, ``lr``, ``seed``, ``workers``, ``resume``, ``init``, ...). Returns the
    :class:`marsopnav.model.train.TrainResult` (``out_dir``, ``card``, ``metrics``)."""
    import dataclasses

    from .errors import ModelConfigError
    from .train import TrainOptions
    from .train import train as run

    known = {f.name for f in dataclasses.fields(TrainOptions)} - {"data_dirs", "out_dir", "model", "progress"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ModelConfigError(f"train: unknown option(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    dirs = [data_dirs] if isinstance(data_dirs, (str, Path)) else list(data_dirs)
    opts = TrainOptions(
        data_dirs=tuple(str(d) for d in dirs), out_dir=str(out), model=model, progress=progress, **options
    )
    return run(opts)


def predict(images, model=None, engine: str = "onnxruntime", coarse: bool = False) -> dict:
    """The CAD circle (``center_x_px``, ``center_y_px``, ``radius_px``) and its sigmas (``sigma_*``), as arrays
    ``(B,)``, for ``images``: an array (``(H, W)``, ``(B, H, W)`` or colour, raw DN as the sensor recorded it), an
    image file (PNG, EXR, TIFF, a known camera's ``.raw``) or a dataset directory (then also ``sample_id``,
    ``valid`` and the labels as ``true_*``; frames of another sensor than the model's are refused). ``model``: an
    ONNX file or run directory (default: the shipped model); ``coarse``: also the backbone's own circle
    (``coarse_*``) of a model with the limb refinement."""
    from .cli import read_input_image
    from .errors import ModelConfigError
    from .evaluate import predict_dataset
    from .inference import load_predictor

    predictor = load_predictor(model, engine=engine)
    if isinstance(images, (str, Path)):
        path = Path(images)
        if path.is_dir():
            out = predict_dataset(predictor, path, valid_only=False)
            out.pop("skipped_invalid")
            if not coarse:
                out = {k: v for k, v in out.items() if not k.startswith("coarse_")}
            return out
        if not path.is_file():
            raise ModelConfigError(f"predict {path}: no such file or directory")
        images = read_input_image(path)
    return predictor.predict(np.asarray(images), coarse=coarse)
