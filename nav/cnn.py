"""The learning layer's CAD-circle regressor as a navigation measurement, with its predicted covariance.

The model comes from :mod:`marsopnav.model.inference` (``load_predictor(path, engine)``: an ONNX session whose
``predict(images_dn)`` maps a batch ``(B, H, W)`` of images as stored in the shards to arrays of ``center_x_px``,
``center_y_px``, ``radius_px`` and their predicted standard deviations ``sigma_*_px``); the shipped default is
``marsopnav.model.default_model_path()``. The circle then goes through the pixel-line relation
(:func:`marsopnav.nav.measurement.circle_to_position`) with ``diag(sigma^2)``, floored at ``sigma_floor_px``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from marsopnav.scenes.errors import DataError, UserInputError

from .measurement import CameraModel, Measurement, circle_to_position

CIRCLE_KEYS = ("center_x_px", "center_y_px", "radius_px")


class ModelMismatch(UserInputError):
    """A model that cannot read these images (size, channels) or that does not exist."""


@dataclass(frozen=True)
class CNNOptions:
    """CNN measurement settings: the model (None: the shipped default), the ONNX engine, the sigma floor."""

    model_path: str | None = None
    engine: str = "onnxruntime"
    sigma_floor_px: float = 0.1
    batch_size: int = 16


def model_available(path: str | None = None) -> tuple[bool, str]:
    """Whether a CNN model can be loaded here (``path``, or the shipped default), and why not."""
    try:
        from marsopnav.model import (
            default_model_path,
            inference,  # noqa: F401
        )
    except ImportError as exc:
        return False, f"marsopnav.model has no inference back end yet ({exc})"
    p = Path(path) if path else default_model_path()
    if p is None or not Path(p).exists():
        return False, f"no model file at {p}"
    return True, ""


def load_cnn(options: CNNOptions):
    """The predictor; :class:`ModelMismatch` names the path when it is missing or unreadable."""
    ok, why = model_available(options.model_path)
    if not ok:
        raise ModelMismatch(f"--method cnn: {why}")
    from marsopnav.model.inference import load_predictor

    try:
        return load_predictor(options.model_path, engine=options.engine)
    except (OSError, ValueError, RuntimeError) as exc:
        raise ModelMismatch(f"model {options.model_path or 'default'}: cannot be loaded ({exc})") from None


def sensor_refusal(predictor, sensor_mode: str, sensor_json: str | None, where: str) -> str | None:
    """None when the model takes frames of this sensor (a shard's ``sensor_mode`` and ``sensor`` columns), else
    the learning layer's one-line reason (a model trained on 8-bit Basilisk frames must not read 16-bit DN: its
    input normalisation is fitted to its training sensor; ``Predictor.check_sensor``)."""
    from marsopnav.model.errors import SensorMismatchError

    try:
        predictor.check_sensor(sensor_mode, sensor_json, where)
    except SensorMismatchError as exc:
        return str(exc)
    return None


def cnn_for_dataset(
    methods: list[str], directory, model_path: str | None = None, required: bool = False
) -> tuple[list[str], object, str]:
    """The methods that can run on ``directory``'s frames, the CNN predictor (None without ``cnn``) and the cnn
    row's status: ``"used"``, ``"skipped: <why>"`` or ``"not requested"``. A model that is missing, unreadable or
    trained on another sensor (:func:`sensor_refusal`) drops ``cnn`` from the methods and says why; with
    ``required`` (``cnn`` asked for by name) it raises :class:`ModelMismatch` instead (exit 2)."""
    from .sequences import dataset_sensor

    if "cnn" not in methods:
        return list(methods), None, "not requested"
    ok, why = model_available(model_path)
    if ok or required:
        predictor = load_cnn(CNNOptions(model_path=model_path))  # ModelMismatch when it cannot be loaded
        why = sensor_refusal(predictor, *dataset_sensor(directory), str(directory))
        if why is None:
            return list(methods), predictor, "used"
        if required:
            raise ModelMismatch(f"--method cnn: {why}")
    return [m for m in methods if m != "cnn"], None, f"skipped: {why}"


def _sigma(pred: dict, key: str, i: int) -> float:
    for name in (f"sigma_{key}", f"sigma_{key.removesuffix('_px')}_px", f"sigma_{key.split('_')[-2]}_px"):
        if name in pred:
            return float(np.asarray(pred[name]).ravel()[i])
    raise DataError(f"the CNN predictor returned no {f'sigma_{key}'} (keys: {sorted(pred)})")


def cnn_measurements(
    predictor, images: list[np.ndarray], camera: CameraModel, options: CNNOptions = CNNOptions()
) -> list[Measurement | None]:
    """CNN measurements of a batch of images ``(H, W)`` (None where the predicted radius is not positive);
    :class:`ModelMismatch` when the model cannot read them."""
    try:
        pred = predictor.predict(np.stack([np.asarray(im) for im in images]))
    except (ValueError, RuntimeError) as exc:
        shape = np.asarray(images[0]).shape
        raise ModelMismatch(
            f"the CNN model does not accept these images ({shape}, {np.asarray(images[0]).dtype}): "
            f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
        ) from None
    out: list[Measurement | None] = []
    for i in range(len(images)):
        circle = np.array([float(np.asarray(pred[k]).ravel()[i]) for k in CIRCLE_KEYS])
        if not (np.all(np.isfinite(circle)) and circle[2] > 0):
            out.append(None)  # no usable circle (the regressor can answer a radius <= 0 on a poor frame)
            continue
        sig = np.array([max(_sigma(pred, k, i), options.sigma_floor_px) for k in CIRCLE_KEYS])
        cov_circle = np.diag(sig**2)
        r_cam, cov = circle_to_position(circle, cov_circle, camera)
        out.append(Measurement("cnn", r_cam, cov, circle, {"sigma_px": sig.tolist()}))
    return out
