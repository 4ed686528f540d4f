"""Sim-to-real fidelity: the twin of a real frame, real-versus-render measurements and the validation report."""

import importlib.util
import tomllib
from pathlib import Path


def _twin_scene_table() -> dict:
    """The ``[scene]`` table of the ``vmc-sim2real`` job preset (``datasets/presets/vmc-sim2real.toml``): the one
    place the real frame's twin scene is written (read from the file, without importing the datasets package)."""
    spec = importlib.util.find_spec("marsopnav.datasets")
    folder = Path(next(iter(spec.submodule_search_locations)))
    return tomllib.loads((folder / "presets" / "vmc-sim2real.toml").read_text(encoding="utf-8"))["scene"]


#: The real frame's twin scene as the ``vmc-sim2real`` job renders it (its ``[scene]`` table, the epoch included):
#: the map contrast, the haze, the surface law and its V albedo fitted on the real VMC frame (issue 14;
#: :data:`marsopnav.fidelity.validate.REAL_FRAME_SCENE` is its ``--set`` form).
REAL_FRAME_SCENE_TABLE = _twin_scene_table()

#: The Viking mosaic's contrast exponent (``scene.albedo_map_contrast``) fitted on the real VMC frame by
#: ``marsopnav fit-camera`` jointly with the ``vmc`` preset (issue 14): the one value the haze fit
#: (``marsopnav fit-haze``), the twin's scene (:data:`marsopnav.fidelity.validate.REAL_FRAME_SCENE`) and
#: ``bench/haze_twin.py`` hold; the job preset's value.
REAL_FRAME_MAP_CONTRAST = float(REAL_FRAME_SCENE_TABLE["albedo_map_contrast"])
