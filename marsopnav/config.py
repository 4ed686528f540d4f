"""The render configuration as the command line and the Python API load it.

The pieces live with the stage they describe (this module only loads and re-exports them):

* schema, one strict pydantic model per table: :mod:`marsopnav.renderer.config_schema`;
* TOML reading, dotted keys (``--set``, base files, job dispersions) and error messages:
  :mod:`marsopnav.renderer.config_load`;
* assembly of render inputs (maps, spectra, ephemeris, optics, sensor): :mod:`marsopnav.renderer.setup`.
"""

from __future__ import annotations

import copy
import tomllib
from importlib import resources
from pathlib import Path

from pydantic import ValidationError

from marsopnav.renderer.config_load import (
    RENDER_TABLES,
    apply_overrides,
    format_validation_error,
    merge_tables,
    parse_value,
    read_toml,
    set_key,
)
from marsopnav.renderer.config_schema import (
    DEFAULT_F_NUMBER,
    DEFAULT_FOV_DEG,
    EXCLUSIVE_KEYS,
    SENSOR_MODES,
    AtmosphereConfig,
    CameraConfig,
    ConfigError,
    OpticsConfig,
    OrbitConfig,
    PhotometryConfig,
    RenderConfig,
    RenderImageConfig,
    SceneConfig,
    SensorConfig,
    Strict,
    camera_position_km,
)
from marsopnav.renderer.setup import (
    RenderSetup,
    albedo_map_array,
    aperture_area_m2,
    aperture_diameter_mm,
    build_setup,
    camera_attitude,
    dem_array,
    effective_wavelength_nm,
    intrinsics,
    optics_setup,
    response_array,
    sun_geometry,
)

__all__ = [
    "RENDER_TABLES",
    "apply_overrides",
    "format_validation_error",
    "merge_tables",
    "parse_value",
    "read_toml",
    "set_key",
    "DEFAULT_F_NUMBER",
    "DEFAULT_FOV_DEG",
    "EXCLUSIVE_KEYS",
    "SENSOR_MODES",
    "AtmosphereConfig",
    "CameraConfig",
    "ConfigError",
    "OpticsConfig",
    "OrbitConfig",
    "PhotometryConfig",
    "RenderConfig",
    "RenderImageConfig",
    "SceneConfig",
    "SensorConfig",
    "Strict",
    "camera_position_km",
    "RenderSetup",
    "albedo_map_array",
    "aperture_area_m2",
    "aperture_diameter_mm",
    "build_setup",
    "camera_attitude",
    "dem_array",
    "effective_wavelength_nm",
    "intrinsics",
    "optics_setup",
    "response_array",
    "sun_geometry",
    "default_config_data",
    "load_render_config",
]


def default_config_data() -> dict:
    """The embedded default render-image configuration (the paper's camera on the reference orbit)."""
    text = resources.files("marsopnav.configs").joinpath("default.toml").read_text()
    return tomllib.loads(text)


def load_render_config(
    path: Path | str | dict | None = None, overrides: list[str] | None = None, base_dir: Path | None = None
) -> tuple[RenderImageConfig, Path]:
    """Validated config from a TOML file ``path``, an already-parsed ``dict``, or (``None``) the embedded default,
    with ``--set`` overrides; also the base directory against which relative paths in it resolve (the file's
    directory, else ``base_dir``, else the working directory)."""
    if isinstance(path, dict):
        data, source = copy.deepcopy(path), "config"
    elif path is None:
        data, source = default_config_data(), "default config"
    else:
        data, source = read_toml(Path(path)), str(path)
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    if isinstance(path, (str, Path)):
        base = Path(path).resolve().parent
    data = apply_overrides(data, overrides or [])
    try:
        return RenderImageConfig.model_validate(data), base
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, source)) from None
