"""Errors of the learning stage; each carries the exit code the command line uses (``marsopnav.scenes.errors``)."""

from __future__ import annotations

from marsopnav.scenes.errors import DataError, UserInputError


class ModelConfigError(UserInputError):
    """A bad model name or constructor argument, or a model that does not fit the data (exit 2)."""


class TrainingDataError(UserInputError):
    """Training or evaluation data the command cannot use: no shards, no valid samples, mixed resolutions (exit 2)."""


class SensorMismatchError(UserInputError):
    """Frames of another sensor (mode or bit depth) than the model's training shards: its input normalisation would
    be wrong, so the model refuses them (exit 2)."""


class CheckpointError(UserInputError):
    """A checkpoint argument that is missing, not a marsopnav checkpoint, or the wrong kind (a training checkpoint
    where a calibrated final ``model.pt`` is needed) (exit 2)."""


class ParityError(DataError):
    """An exported model whose engines disagree beyond the parity tolerance (exit 1)."""


class ModelFileError(DataError):
    """A model file or checkpoint that is missing or unreadable (exit 1)."""
