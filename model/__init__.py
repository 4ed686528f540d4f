"""MarsNet: architecture, training on shards, ONNX export and inference back ends.

Entry points: :func:`default_model_path` (the shipped, trained ``marsnet-lite``), :func:`load_predictor`
(:mod:`marsopnav.model.inference`), :func:`train` with :class:`TrainOptions` (:mod:`marsopnav.model.train`) and
:func:`evaluate` (:mod:`marsopnav.model.evaluate`). Importing this package does not import torch.
"""

from .inference import default_model_path, load_predictor

__all__ = ["default_model_path", "load_predictor"]
