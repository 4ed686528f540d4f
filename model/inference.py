"""Running a trained MarsNet: one predictor interface over onnxruntime, OpenCV DNN and torch.

``load_predictor(path)`` takes an exported ``.onnx`` (its configuration is in the file's metadata), a run directory
(its ``model.onnx``) or a ``.pt`` checkpoint; ``None`` means the shipped default
(:func:`marsopnav.model.default_model_path`). The torch engine needs the weights: a ``.pt`` path, or the ``.pt`` of
the same name beside the ``.onnx`` (``model.onnx`` -> ``model.pt``), which ``marsopnav train`` writes.

``predict(images)`` takes raw DN as the sensor recorded it: ``(H, W)`` or ``(B, H, W)`` (uint8, uint16 or float),
or colour ``(H, W, 3)`` / ``(B, H, W, 3)`` R, G, B, converted to the mean of the channels
(:func:`marsopnav.model.data.to_grey`); ``(H, W)`` must be the model's ``input_shape_px``. It returns float64
arrays ``(B,)``: ``center_x_px``, ``center_y_px``, ``radius_px`` (the CAD circle, full-resolution pixels, the
project's pixel convention) and ``sigma_center_x_px``, ``sigma_center_y_px``, ``sigma_radius_px`` (the calibrated
one-sigma uncertainty, px).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .config import MarsNetConfig
from .data import LABELS, check_sensor, to_grey
from .errors import ModelConfigError, ModelFileError

ENGINES = ("onnxruntime", "opencv", "torch")
SIGMA_KEYS = tuple(f"sigma_{k}" for k in LABELS)


def default_model_path() -> Path:
    """The shipped, trained ``marsnet-lite`` (package data ``marsopnav/model/default/marsnet-lite.onnx``)."""
    return Path(__file__).resolve().parent / "default" / "marsnet-lite.onnx"


def resolve_model_path(path=None) -> Path:
    """An ``.onnx`` or ``.pt`` file from a file, a run directory or ``None`` (the default); checks it exists."""
    p = default_model_path() if path is None else Path(path)
    if p.is_dir():
        p = p / "model.onnx"
    if not p.is_file():
        what = "the shipped default model" if path is None else "no such model file"
        raise ModelFileError(f"{p}: {what} (missing)")
    return p


class Predictor:
    """A loaded model on one engine; see the module docstring for :meth:`predict`."""

    def __init__(self, path: Path, engine: str, config: MarsNetConfig, run):
        self.path, self.engine, self.config, self._run = Path(path), engine, config, run

    @property
    def input_shape_px(self) -> tuple[int, int]:
        """(H, W) of the images the model takes."""
        return tuple(self.config.input_shape_px)

    def as_input(self, images) -> np.ndarray:
        """Raw images (see the module docstring) -> ``(B, 1, H, W)`` float32 DN, checking the size."""
        a = np.asarray(images)
        h, w = self.input_shape_px
        if a.ndim == 3 and a.shape[-1] == 3 and a.shape[:2] == (h, w):
            a = to_grey(a)[None]
        elif a.ndim == 4 and a.shape[-1] == 3:
            a = np.stack([to_grey(im) for im in a])
        elif a.ndim == 2:
            a = a[None]
        if a.ndim != 3:
            raise ModelConfigError(
                f"predict: images of shape {np.shape(images)}; expected (H, W), (B, H, W) or "
                "colour (H, W, 3) / (B, H, W, 3)"
            )
        if a.shape[1:] != (h, w):
            raise ModelConfigError(
                f"predict: images are {a.shape[2]} x {a.shape[1]} px (W x H) but the model "
                f"{self.path.name} takes {w} x {h} px"
            )
        return np.ascontiguousarray(a[:, None], dtype=np.float32)

    @property
    def refines(self) -> bool:
        """Whether the model refines its circle on the limb (and also gives the backbone's coarse circle)."""
        return self.config.refine_iterations > 0

    def check_sensor(self, sensor_mode: str, sensor_json: str | None, where: str = "the data") -> None:
        """:class:`marsopnav.model.errors.SensorMismatchError` (exit 2) unless frames of this sensor (a shard's
        ``sensor_mode`` and ``sensor`` columns) are what the model was trained on."""
        check_sensor(self.config, sensor_mode, sensor_json, where)

    def _outputs(self, x: np.ndarray, batch: int, coarse: bool) -> list[np.ndarray]:
        """The refined (mean, log-variance), then with ``coarse`` the backbone's, all from one pass; float64."""
        if coarse and not self.refines:
            raise ModelConfigError(f"{self.path.name}: a model without the limb refinement has no coarse outputs")
        parts = [
            self._run(np.ascontiguousarray(x[k : k + batch], dtype=np.float32), coarse) for k in range(0, len(x), batch)
        ]
        return [np.concatenate([np.asarray(p[i], np.float64) for p in parts]) for i in range(len(parts[0]))]

    def predict_raw(self, x: np.ndarray, batch: int = 32, coarse: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(B, 1, H, W)`` float32 DN -> (mean ``(B, 3)`` px, log-variance ``(B, 3)`` px^2), float64; ``coarse``:
        the backbone's circle before the limb refinement (a model that refines)."""
        out = self._outputs(x, batch, coarse)
        return (out[2], out[3]) if coarse else (out[0], out[1])

    def predict(self, images, coarse: bool = False) -> dict[str, np.ndarray]:
        """See the module docstring; ``coarse``: also the backbone's circle and sigmas as ``coarse_*`` keys."""
        out = self._outputs(self.as_input(images), 32, coarse)
        result = _circle_dict(out[0], out[1])
        if coarse:
            result.update({f"coarse_{k}": v for k, v in _circle_dict(out[2], out[3]).items()})
        return result


def _circle_dict(mean: np.ndarray, log_var: np.ndarray) -> dict[str, np.ndarray]:
    sigma = np.exp(0.5 * log_var)
    out = {k: mean[:, i] for i, k in enumerate(LABELS)}
    out.update({k: sigma[:, i] for i, k in enumerate(SIGMA_KEYS)})
    return out


def _torch_runner(weights: Path, threads):
    import torch

    from .network import load_marsnet

    model = load_marsnet(weights)
    config = model.config
    if threads:
        torch.set_num_threads(threads)

    def run(x, coarse=False):
        with torch.no_grad():
            out = model(torch.from_numpy(x))
        return [t.numpy() for t in (out[:4] if coarse else out[:2])]  # refined, then with coarse the backbone's

    return config, run


def load_predictor(path=None, engine: str = "onnxruntime", threads: int | None = None) -> Predictor:
    """A :class:`Predictor` for the model at ``path`` (default: the shipped model) on ``engine``.

    ``threads``: intra-op threads of the engine (None: its default).
    """
    from .export import COARSE_OUTPUT_NAMES, INPUT_NAME, OUTPUT_NAMES, read_config_json

    if engine not in ENGINES:
        raise ModelConfigError(f"--engine {engine!r}: expected one of {', '.join(ENGINES)}")
    p = resolve_model_path(path)
    if engine == "torch":
        weights = p if p.suffix == ".pt" else p.with_suffix(".pt")
        if not weights.is_file():
            raise ModelFileError(f"{weights}: the torch engine needs the checkpoint beside {p.name} (missing)")
        config, run = _torch_runner(weights, threads)
        return Predictor(p, engine, config, run)
    if p.suffix == ".pt":
        raise ModelConfigError(f"{p}: a checkpoint runs with --engine torch; onnxruntime and opencv take the .onnx")
    config = MarsNetConfig.from_json(read_config_json(p))
    # The refined outputs' names, then with ``coarse`` the backbone's: one run of the graph gives both.
    names = {False: list(OUTPUT_NAMES), True: list(OUTPUT_NAMES) + list(COARSE_OUTPUT_NAMES)}
    if engine == "onnxruntime":
        import onnxruntime as ort

        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
        sess = ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"])

        def run(x, coarse=False):
            return sess.run(names[coarse], {INPUT_NAME: x})
    else:
        import cv2

        if threads:
            cv2.setNumThreads(threads)
        try:
            net = cv2.dnn.readNetFromONNX(str(p))
        except cv2.error as exc:
            raise ModelFileError(f"{p}: OpenCV DNN cannot load this model ({exc})") from None

        def run(x, coarse=False):
            net.setInput(x, INPUT_NAME)
            return net.forward(names[coarse])

    return Predictor(p, engine, config, run)
