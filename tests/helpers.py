"""Small helpers for tests: render setups, the ``marsopnav`` script in a subprocess, and a tiny job."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from marsopnav.config import RenderImageConfig, apply_overrides, build_setup, default_config_data
from marsopnav.renderer.config_load import set_key


def _merge(data: dict, prefix: list[str], node: dict) -> None:
    """Set each leaf of ``node`` under ``prefix`` with :func:`set_key`; a table replaces a non-table value whole."""
    here = data
    for p in prefix:
        here = here.get(p) if isinstance(here, dict) else None
    for k, v in node.items():
        key = ".".join(prefix + [k])
        if v is None:
            if isinstance(here, dict):
                here.pop(k, None)
        elif isinstance(v, dict) and v and isinstance(here, dict) and isinstance(here.get(k), dict):
            _merge(data, prefix + [k], v)
        else:
            set_key(data, key, v, "test override")


def setup_from(overrides: dict | None = None, sets: list[str] | None = None):
    """A render setup from the embedded default with nested ``overrides`` (``None`` deletes a key) and ``--set``
    strings applied; keys are set as ``--set`` sets them (one of an exclusive pair replaces the other)."""
    data = default_config_data()
    _merge(data, [], overrides or {})
    data = apply_overrides(data, sets or [])
    cfg = RenderImageConfig.model_validate(data)
    return cfg, build_setup(cfg)


#: The ``marsopnav`` script of this interpreter's environment.
CLI = str(Path(sys.executable).with_name("marsopnav"))

#: A tiny quick-like job: 2 episodes x 3 images, 32 x 32 px, 2 spp, a coarse mesh, 3 shards of 2 samples.
TINY_JOB = [
    "job.episodes=2",
    "job.images_per_episode=3",
    "job.shard_size=2",
    "job.row_group_size=2",
    "camera.resolution_px=[32,32]",
    "render.spp=2",
    "scene.mesh_level=4",
    "scene.albedo_map=none",
]


def cli(*args, timeout=600, **kw) -> subprocess.CompletedProcess:
    """Run ``marsopnav ARGS`` in a subprocess (the renderer wants its own process for its workers)."""
    return subprocess.run([CLI, *map(str, args)], capture_output=True, text=True, timeout=timeout, **kw)
