"""Sim-to-real fidelity: the twin of a real frame, real-versus-render measurements and the validation report.

The real frame's twin scene is read from the ``vmc-sim2real`` job preset on first use (:func:`twin_scene_table`),
not at import, so that a malformed preset fails the commands that use it with exit 2 naming the file and key
instead of every ``marsopnav`` command with a traceback.
"""

import functools
import importlib.util
import tomllib
from pathlib import Path

#: The keys of the preset's ``[scene]`` table the twin reads, with their TOML types (checked on load).
TWIN_SCENE_KEYS = {
    "epoch_utc": (str,),
    "albedo_map_contrast": (int, float),
    "atmosphere": (dict,),
    "photometry": (dict,),
    "albedo": (int, float),
}


def twin_scene_preset_path() -> Path:
    """``datasets/presets/vmc-sim2real.toml`` of the installed package (found without importing the datasets
    package)."""
    spec = importlib.util.find_spec("marsopnav.datasets")
    return Path(next(iter(spec.submodule_search_locations))) / "presets" / "vmc-sim2real.toml"


def read_twin_scene_table(path: Path) -> dict:
    """The ``[scene]`` table of the job preset ``path``, its :data:`TWIN_SCENE_KEYS` (and
    ``atmosphere.optical_depth``) checked; :class:`marsopnav.scenes.errors.UserInputError` naming the file and key
    otherwise."""
    from marsopnav.scenes.errors import UserInputError

    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as e:
        raise UserInputError(f"{path}: cannot read the twin's job preset ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise UserInputError(f"{path}: not valid TOML ({e})") from None
    scene = data.get("scene")
    if not isinstance(scene, dict):
        raise UserInputError(f"{path} [scene]: missing (the real frame's twin scene)")

    def bad(key, value, want):
        return UserInputError(f"{path} [scene].{key}: expected {want}, got {value!r}")

    for key, types in TWIN_SCENE_KEYS.items():
        value = scene.get(key)
        if isinstance(value, bool) or not isinstance(value, types):
            raise bad(key, value, " or ".join(t.__name__ for t in types))
    depth = scene["atmosphere"].get("optical_depth")
    if isinstance(depth, bool) or not isinstance(depth, (int, float)):
        raise bad("atmosphere.optical_depth", depth, "a number")
    return scene


@functools.cache
def twin_scene_table() -> dict:
    """:func:`read_twin_scene_table` of :func:`twin_scene_preset_path`, read once."""
    return read_twin_scene_table(twin_scene_preset_path())


def __getattr__(name):
    """The module's lazy constants (PEP 562), read from the preset on first use:

    * ``REAL_FRAME_SCENE_TABLE``: the real frame's twin scene as the ``vmc-sim2real`` job renders it (its ``[scene]``
      table, the epoch included): the map contrast, the haze, the surface law and its V albedo fitted on the real
      VMC frame (issue 14; :data:`marsopnav.fidelity.validate.REAL_FRAME_SCENE` is its ``--set`` form);
    * ``REAL_FRAME_MAP_CONTRAST``: the Viking mosaic's contrast exponent (``scene.albedo_map_contrast``) fitted on
      the real VMC frame by ``marsopnav fit-camera`` jointly with the ``vmc`` preset (issue 14): the one value the
      haze fit (``marsopnav fit-haze``), the twin's scene and ``bench/haze_twin.py`` hold; the job preset's value.
    """
    if name == "REAL_FRAME_SCENE_TABLE":
        return twin_scene_table()
    if name == "REAL_FRAME_MAP_CONTRAST":
        return float(twin_scene_table()["albedo_map_contrast"])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
