"""Small helpers for building render setups in tests."""

from __future__ import annotations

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
