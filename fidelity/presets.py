"""Camera presets: a real camera's ``[camera]``, ``[sensor]`` and ``[optics]`` tables in one file.

A camera preset is ``renderer/presets/NAME.toml`` (the same folder and file as the sensor preset of that name,
whose ``[sensor]`` table :func:`marsopnav.renderer.sensor.load_preset` reads). :func:`camera_preset` returns its
three tables ready to merge into a render configuration; the sensor table becomes ``preset = "NAME"`` so that the
sensor keys have one source.
"""

from __future__ import annotations

import tomllib
from importlib import resources

from marsopnav.renderer.sensor import list_presets
from marsopnav.scenes.errors import UserInputError


class PresetError(UserInputError):
    """An unknown camera preset, or a preset without a ``[camera]`` table."""


def camera_presets() -> list[str]:
    """Names of the presets that describe a whole camera (they have a ``[camera]`` table)."""
    return [n for n in list_presets() if "camera" in _read(n)]


def _read(name: str) -> dict:
    text = resources.files("marsopnav.renderer.presets").joinpath(f"{name}.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


def camera_preset(name: str) -> dict:
    """The render tables ``{"camera": ..., "sensor": {"preset": name}, "optics": ...}`` of camera preset
    ``name``."""
    if name not in list_presets():
        raise PresetError(f"--camera {name!r}: unknown camera preset; known: {', '.join(camera_presets())}")
    data = _read(name)
    if "camera" not in data:
        raise PresetError(
            f"--camera {name!r}: renderer/presets/{name}.toml describes a sensor only (it has no "
            f"camera table); camera presets: {', '.join(camera_presets())}"
        )
    return {"camera": dict(data["camera"]), "sensor": {"preset": name}, "optics": dict(data.get("optics", {}))}
