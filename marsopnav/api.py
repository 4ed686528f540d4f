"""The Python API: what the command line does, for notebooks and scripts, with the same validation and defaults.

.. code-block:: python

    import marsopnav

    frame = marsopnav.render_image("my.toml", overrides={"camera.fov_deg": 30})  # or a dict, or None: the default
    frame.electrons_per_s, frame.radiance_w_per_m2_sr, frame.raw, frame.labels   # arrays and a dict
    summary = marsopnav.render_job("paper-table6", out="out/t6", overrides={"job.episodes": 2}, workers=2)
    ds = marsopnav.open_dataset("out/t6")                                        # a ShardDataset

``config`` and ``job`` are a TOML path, an already-parsed dict (relative paths in it resolve against ``base_dir``,
default the working directory) or, for ``render_image``, ``None`` (the embedded default; a job is a path or a preset
name). ``overrides`` is a mapping ``{"camera.fov_deg": 30}`` of Python values or a list of ``--set`` strings
``["camera.fov_deg=30"]``; setting one key of an exclusive pair replaces the other, as ``--set`` does.

Errors are :class:`marsopnav.MarsOpNavError` subclasses whose message is the line the CLI prints and whose
``exit_code`` is the status it exits with (``UserInputError``: 2, ``DataError``: 1). The ``marsopnav`` command line
is a thin layer over these functions.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from marsopnav.scenes.errors import UserInputError

ConfigLike = str | os.PathLike | Mapping[str, Any] | None
Overrides = Mapping[str, Any] | Sequence[str] | None


class OutputDirectoryError(UserInputError):
    """An output directory that cannot be used; the message names it."""


def check_output_directory(path, option: str = "out") -> Path:
    """``path`` as a directory that can be created or written, checked before anything is made (so a failed render
    leaves nothing behind); ``option`` is how messages name it (``--out`` on the command line)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputDirectoryError(f"{option} {path} exists and is not a directory")
    existing = next(p for p in (path, *path.absolute().parents) if p.exists())
    what = "is not writable" if existing == path else f"cannot be created: {existing} is not writable"
    if not existing.is_dir():
        raise OutputDirectoryError(f"{option} {path} cannot be created: {existing} is not a directory")
    try:  # a probe, not os.access: root passes access() on read-only file systems and sysfs
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        raise OutputDirectoryError(f"{option} {path} {what} ({exc.strerror or exc})") from None
    return path


@dataclass
class Frame:
    """One rendered image and its labels.

    ``electrons_per_s``: photo-electron rate per pixel, float32 ``(H, W)`` (``(H, W, 3)`` R, G, B behind a colour
    filter array), e-/s. ``radiance_w_per_m2_sr``: response-integrated radiance, same shape, W m^-2 sr^-1.
    ``raw``: the sensor's image, ``(H, W)`` uint16 DN (physical sensor) or uint8 (``paper-basilisk`` mode), None with
    ``sensor.mode = "none"``. ``labels``: the truth labels, sensor columns and provenance, exactly ``labels.json``.
    ``paths``: the files written (``out=`` or :meth:`save`).
    """

    electrons_per_s: np.ndarray
    radiance_w_per_m2_sr: np.ndarray
    raw: np.ndarray | None
    labels: dict
    config: Any
    variant: str
    render_time_s: float
    paths: list[Path] = field(default_factory=list)
    _parts: tuple = field(default=(), repr=False)

    def __repr__(self) -> str:
        height, width = self.electrons_per_s.shape[:2]
        radius = self.labels.get("radius_px")
        circle = "no disk" if radius is None else f"radius {radius:.2f} px"
        return (
            f"Frame({width}x{height}, {self.variant}, {self.render_time_s:.2f} s, range "
            f"{self.labels.get('range_km', float('nan')):.0f} km, {circle}, valid={self.labels.get('valid')})"
        )

    def save(self, out, option: str = "out") -> list[Path]:
        """Write ``radiance.exr``, ``electrons_per_s.exr``, ``raw.png``, ``preview.png`` and ``labels.json`` into
        the directory ``out`` (created if needed), as ``marsopnav render-image`` does."""
        from marsopnav.outputs import write_render_outputs

        target = check_output_directory(out, option)
        try:
            target.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputDirectoryError(f"{option} {target} cannot be created: {exc.strerror or exc}") from None
        self.paths = write_render_outputs(target, self.config, *self._parts)
        return self.paths


def render_image(
    config: ConfigLike = None, overrides: Overrides = None, out=None, base_dir=None, out_option: str = "out"
) -> Frame:
    """Render one image of a render config (see the module docstring for ``config`` and ``overrides``); with
    ``out``, also write its files there. The sensor's noise is seeded by ``render.seed``: same config, same frame."""
    from marsopnav.config import build_setup, load_render_config
    from marsopnav.outputs import render_record

    cfg, base = load_render_config(_config_input(config), _overrides(overrides), base_dir=base_dir)
    if out is not None:
        check_output_directory(out, out_option)
    setup = build_setup(cfg, base)
    result = setup.render()
    shot = setup.capture(result, np.random.default_rng(np.random.SeedSequence(cfg.render.seed, spawn_key=(7,))))
    raw = shot.image if shot.image.dtype in (np.uint8, np.uint16) else None
    frame = Frame(
        result.electrons_per_s,
        result.radiance_w_per_m2_sr,
        raw,
        render_record(cfg, setup, result, shot),
        cfg,
        result.variant,
        result.render_time_s,
        _parts=(setup, result, shot),
    )
    if out is not None:
        frame.save(out, out_option)
    return frame


def load_job(job, overrides: Overrides = None, base_dir=None):
    """A validated :class:`marsopnav.datasets.jobspec.JobSpec` from a job TOML path, a preset name
    (``paper-table5``, ``paper-table6``, ``paper-reference``, ``quick``) or a dict."""
    from marsopnav.datasets.jobspec import load_job as _load

    return _load(_config_input(job), _overrides(overrides), base_dir=base_dir)


def render_job(
    job,
    out,
    overrides: Overrides = None,
    workers: int | None = None,
    engine: str = "local",
    resume: bool = False,
    ray_address: str | None = None,
    threads_per_worker: int | None = None,
    progress: bool = False,
    on_note: Callable[[str], None] | None = None,
    base_dir=None,
):
    """Render a job (a path, preset name, dict, or a spec from :func:`load_job`) into checksummed Parquet shards
    and a manifest in ``out``; returns the :class:`marsopnav.datasets.runner.RunSummary` (counts, time, complete).
    ``workers`` defaults to one per core; ``resume`` completes an interrupted job in ``out``. Workers are spawned
    processes: a script calling this needs the ``if __name__ == "__main__":`` guard (a notebook does not)."""
    from marsopnav.datasets.jobspec import JobSpec
    from marsopnav.datasets.runner import run_job

    if isinstance(job, JobSpec):
        if overrides:
            raise UserInputError("render_job: give overrides to load_job, not with an already-loaded JobSpec")
        spec = job
    else:
        spec = load_job(job, overrides, base_dir)
    return run_job(
        spec,
        Path(out),
        workers=workers,
        engine=engine,
        resume=resume,
        ray_address=ray_address,
        threads_per_worker=threads_per_worker,
        progress=progress,
        on_note=on_note or (lambda _: None),
    )


def open_dataset(directory, labels: Sequence[str] | None = None, **kwargs):
    """The dataset in ``directory`` as a map-style :class:`marsopnav.datasets.ShardDataset` (``ds[i] -> (image,
    labels)``); ``labels`` the columns to return (default: sample id, CAD circle, valid, range, phase); further
    keyword arguments go to ``ShardDataset``. For streaming, see :func:`marsopnav.datasets.iterable`."""
    from marsopnav.datasets.loader import DEFAULT_LABELS, ShardDataset

    return ShardDataset(directory, labels=DEFAULT_LABELS if labels is None else tuple(labels), **kwargs)


def read_trajectory(path, reference_epoch_utc: str | None = None):
    """A validated :class:`marsopnav.datasets.trajectory.Trajectory` from a ``.parquet`` or ``.csv`` file;
    ``time_s`` counts from ``reference_epoch_utc`` (default: the default config's ``scene.epoch_utc``)."""
    from marsopnav.config import SceneConfig
    from marsopnav.datasets.trajectory import read_trajectory as _read

    return _read(path, reference_epoch_utc or SceneConfig().epoch_utc)


def _config_input(config):
    return dict(config) if isinstance(config, Mapping) else config


def _overrides(overrides: Overrides):
    if overrides is None:
        return []
    if isinstance(overrides, str):
        raise UserInputError(
            f"overrides {overrides!r}: give a mapping {{'camera.fov_deg': 30}} or a list of 'KEY=VALUE' strings"
        )
    return dict(overrides) if isinstance(overrides, Mapping) else list(overrides)
