"""The render configuration's schema: the ``[scene]``, ``[camera]``, ``[render]``, ``[sensor]`` and ``[optics]``
tables as strict pydantic models.

Every key carries its unit in its name. Unknown keys, wrong types (a string for a number, a float for an integer)
and impossible values (NaN or infinity anywhere, a camera inside Mars, a field of view of 180 deg or more, a negative
albedo) are rejected with a message naming the key and the value
(:func:`marsopnav.renderer.config_load.format_validation_error`). Tables validate what only they know and call each
component's own validation for the rest (intrinsics, sensor, distortion, orbit, look-at attitude), re-wrapping its
error, so every rule lives once.

Every default lives here, once: the embedded ``default.toml`` sets only what differs from these (the scene and pose
of the paper's reference case).
"""

from __future__ import annotations

import typing
from dataclasses import fields as dataclass_fields
from typing import Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from marsopnav.scenes.constants import MARS_RADII_KM
from marsopnav.scenes.ephemeris import EPHEMERIDES, EphemerisError, parse_utc
from marsopnav.scenes.errors import UserInputError
from marsopnav.scenes.frames import dcm_look_at
from marsopnav.scenes.orbits import OrbitalElements, OrbitError, state_from_elements
from marsopnav.scenes.photometry import LAWS, get_law

from .camera import Intrinsics
from .mitsuba_scene import IMPORTANCE_EXPONENT, METHODS, SAMPLERS, SceneSpec
from .variants import VARIANTS

Vec3 = tuple[float, float, float]

#: Field of view when neither ``camera.fov_deg`` nor ``camera.focal_length_mm`` is given, deg (the paper's camera).
DEFAULT_FOV_DEG = 55.0
#: Focal ratio when neither ``camera.f_number`` nor ``camera.aperture_mm`` is given.
DEFAULT_F_NUMBER = 4.0
#: Keys of which a config holds at most one: setting one (``--set``, a base file, a job dispersion) drops the other.
EXCLUSIVE_KEYS = (
    ("camera.position_km", "camera.orbit"),
    ("camera.fov_deg", "camera.focal_length_mm"),
    ("camera.f_number", "camera.aperture_mm"),
    ("camera.attitude_mrp", "camera.attitude_quaternion"),
)
SENSOR_MODES = ("physical", "basilisk", "none")
_SCENE_SPEC_DEFAULTS = {f.name: f.default for f in dataclass_fields(SceneSpec)}


class ConfigError(UserInputError):
    """A configuration that cannot be used; the message names the key (or file) and the value (exit status 2)."""


def _is_tuple(annotation) -> bool:
    if typing.get_origin(annotation) is tuple:
        return True
    return any(_is_tuple(a) for a in typing.get_args(annotation) if a is not type(None))


class Strict(BaseModel):
    """Base of all config tables: unknown keys, wrong types and non-finite numbers are errors.

    Strict types: an integer is accepted for a float, nothing else is converted (no ``"30"`` for 30, no ``true``
    for 1, no ``16.0`` for an integer count). TOML arrays stand for the fixed-length vectors.
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True, strict=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _arrays_as_vectors(cls, data):
        if isinstance(data, dict):
            vectors = {name for name, f in cls.model_fields.items() if _is_tuple(f.annotation)}
            data = {k: tuple(v) if k in vectors and isinstance(v, list) else v for k, v in data.items()}
        return data


def _finite_number(key: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ValueError(f"{key} = {value!r}: expected a finite number")
    return float(value)


class OrbitConfig(Strict):
    """Classical elements about Mars (frame N) at ``scene.epoch_utc``; :meth:`OrbitalElements.check` validates."""

    a_km: float
    e: float
    i_deg: float
    raan_deg: float
    argp_deg: float
    true_anomaly_deg: float

    @model_validator(mode="after")
    def _check(self):
        try:
            self.elements().check()
        except OrbitError as exc:
            raise ValueError(str(exc)) from None
        return self

    def elements(self) -> OrbitalElements:
        return OrbitalElements(self.a_km, self.e, self.i_deg, self.raan_deg, self.argp_deg, self.true_anomaly_deg)


class PhotometryConfig(Strict):
    """A photometric law and its parameters (``law`` plus the law's own keys, each a finite number)."""

    model_config = ConfigDict(extra="allow", strict=True, allow_inf_nan=False)
    law: str = "hapke"

    @field_validator("law")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in LAWS:
            raise ValueError(f"unknown photometric law {v!r}; known: {', '.join(sorted(LAWS))}")
        return v

    @model_validator(mode="after")
    def _params(self):
        for key, value in (self.model_extra or {}).items():
            _finite_number(key, value)
        try:
            self.build()
        except TypeError as exc:
            raise ValueError(f"bad parameters for law {self.law!r}: {exc}") from None
        return self

    def build(self):
        return get_law(self.law, **(self.model_extra or {}))


class AtmosphereConfig(Strict):
    """Dust haze (``[scene.atmosphere]``; absent = no atmosphere). See :mod:`marsopnav.scenes.atmosphere`."""

    optical_depth: float = Field(default=0.5, gt=0.0, le=10.0)
    scale_height_km: float = Field(default=11.6, gt=0.0)
    single_scattering_albedo: float = Field(default=0.95, ge=0.0, le=1.0)
    asymmetry: float = Field(default=0.65, gt=-1.0, lt=1.0)
    top_km: float = Field(default=60.0, gt=0.0, le=500.0)
    layers: int = Field(default=8, ge=1, le=64)
    #: Path-tracer bounces (the scene's own default is the one home of this number).
    max_depth: int = Field(default=_SCENE_SPEC_DEFAULTS["haze_max_depth"], ge=2, le=64)
    #: ``"volumetric"`` (Mitsuba's volumetric path tracer) or ``"single-scatter"`` (the convex kernel's estimator,
    #: :mod:`marsopnav.scenes.haze_single_scatter`).
    model: Literal["volumetric", "single-scatter"] = "volumetric"

    @model_validator(mode="after")
    def _estimator_limits(self) -> AtmosphereConfig:
        from marsopnav.scenes.haze_single_scatter import TOP_MAX_KM

        if self.model == "single-scatter" and self.top_km > TOP_MAX_KM:
            raise ValueError(
                f"top_km = {self.top_km:g}: the single-scatter estimator's tables hold shells up to {TOP_MAX_KM:g} km "
                '(use model = "volumetric" for a higher top)'
            )
        # A dumped config (a job's trial configs, a report's re-read) carries the default: only another value is
        # the user asking for a bounce limit the estimator does not have.
        depth_default = type(self).model_fields["max_depth"].default
        if self.model == "single-scatter" and "max_depth" in self.model_fields_set and self.max_depth != depth_default:
            raise ValueError(
                f"max_depth = {self.max_depth}: the path tracer's bounce limit; the single-scatter estimator sums "
                'every order in closed form and has none (remove it, or use model = "volumetric")'
            )
        return self

    def build(self):
        from marsopnav.scenes.atmosphere import DustHaze

        return DustHaze(
            self.optical_depth,
            self.scale_height_km,
            self.single_scattering_albedo,
            self.asymmetry,
            self.top_km,
            self.layers,
            self.model,
        )


class SceneConfig(Strict):
    """What is in the world (``[scene]``)."""

    epoch_utc: str = "2019-12-12T18:00:00"
    ephemeris: Literal[EPHEMERIDES] = "de421"  # type: ignore[valid-type]
    albedo_map: str = "viking"
    albedo_map_color: Literal["luminance", "rgb"] = "luminance"
    #: Exponent on the map's deviation from its mean (:func:`marsopnav.scenes.albedo.stretch_contrast`): 1 keeps the
    #: map, below 1 softens a map whose contrast was stretched (the Viking colour mosaic), 0 makes it uniform.
    albedo_map_contrast: float = Field(default=1.0, ge=0.0, le=4.0)
    albedo: Optional[float] = Field(default=None, gt=0.0, le=1.0)
    reflectance_spectrum: Literal["mars", "flat"] = "mars"
    photometry: PhotometryConfig = Field(default_factory=PhotometryConfig)
    sun_direction: Optional[Vec3] = None
    sun_distance_au: Optional[float] = Field(default=None, gt=0.0)
    radii_km: Vec3 = MARS_RADII_KM
    mesh_level: int = Field(default=7, ge=3, le=9)
    atmosphere: Optional[AtmosphereConfig] = None
    dem: str = "none"

    @field_validator("photometry", mode="before")
    @classmethod
    def _law_name(cls, v):
        return {"law": v} if isinstance(v, str) else v

    @field_validator("epoch_utc")
    @classmethod
    def _epoch(cls, v: str) -> str:
        try:
            parse_utc(v)
        except EphemerisError as exc:
            raise ValueError(str(exc)) from None
        return v

    @field_validator("sun_direction")
    @classmethod
    def _unit(cls, v):
        if v is not None and np.linalg.norm(v) == 0:
            raise ValueError("the Sun direction must be a non-zero vector")
        return v

    @field_validator("radii_km")
    @classmethod
    def _radii(cls, v):
        if min(v) <= 0:
            raise ValueError("radii must be positive")
        return v


class CameraConfig(Strict):
    """The camera: intrinsics, pose, aperture and spectral response (``[camera]``).

    With neither of ``fov_deg`` / ``focal_length_mm`` the FOV is :data:`DEFAULT_FOV_DEG`; with neither of
    ``f_number`` / ``aperture_mm`` the focal ratio is :data:`DEFAULT_F_NUMBER` (filled in, so a dumped config is
    explicit).
    """

    resolution_px: tuple[int, int] = (512, 512)
    sensor_size_mm: tuple[float, float] = (10.0, 10.0)
    fov_deg: Optional[float] = Field(default=None, gt=0.0, lt=180.0)
    focal_length_mm: Optional[float] = Field(default=None, gt=0.0)
    principal_point_px: Optional[tuple[float, float]] = None
    position_km: Optional[Vec3] = None
    orbit: Optional[OrbitConfig] = None
    look_at_km: Vec3 = (0.0, 0.0, 0.0)
    up: Vec3 = (0.0, 0.0, 1.0)
    attitude_mrp: Optional[Vec3] = None
    attitude_quaternion: Optional[tuple[float, float, float, float]] = None
    f_number: Optional[float] = Field(default=None, gt=0.0)
    aperture_mm: Optional[float] = Field(default=None, gt=0.0)
    spectral_response: str = "default"
    cfa: Literal["none", "rggb"] = "none"
    cfa_responses: Optional[tuple[str, str, str]] = None
    attitude_rate_deg_per_s: Vec3 = (0.0, 0.0, 0.0)

    @model_validator(mode="before")
    @classmethod
    def _defaults(cls, data):
        if isinstance(data, dict):
            data = dict(data)
            if data.get("fov_deg") is None and data.get("focal_length_mm") is None:
                data["fov_deg"] = DEFAULT_FOV_DEG
            if data.get("f_number") is None and data.get("aperture_mm") is None:
                data["f_number"] = DEFAULT_F_NUMBER
        return data

    @field_validator("resolution_px")
    @classmethod
    def _res(cls, v):
        if min(v) < 1 or max(v) > 16384:
            raise ValueError("each dimension must be between 1 and 16384 pixels")
        return v

    @field_validator("sensor_size_mm")
    @classmethod
    def _size(cls, v):
        if min(v) <= 0:
            raise ValueError("sensor dimensions must be positive")
        return v

    @model_validator(mode="after")
    def _exclusive(self):
        for a, b in EXCLUSIVE_KEYS:
            ka, kb = a.split(".")[1], b.split(".")[1]
            if getattr(self, ka) is not None and getattr(self, kb) is not None:
                raise ValueError(f"give {a} or {b}, not both")
        if self.attitude_quaternion is not None and np.linalg.norm(self.attitude_quaternion) == 0:
            raise ValueError("camera.attitude_quaternion must be non-zero")
        try:
            self.intrinsics()
        except ValueError as exc:
            raise ValueError(
                f"camera.sensor_size_mm = {list(self.sensor_size_mm)} and camera.resolution_px = "
                f"{list(self.resolution_px)}: {exc}"
            ) from None
        return self

    def intrinsics(self) -> Intrinsics:
        """Pinhole intrinsics (:meth:`Intrinsics.from_fov` checks the pixels are square)."""
        return Intrinsics.from_fov(
            self.resolution_px,
            self.sensor_size_mm,
            fov_deg=self.fov_deg,
            focal_length_mm=self.focal_length_mm,
            principal_point_px=self.principal_point_px,
        )

    def aperture_diameter_mm(self, intr: Intrinsics) -> float:
        """Entrance-pupil diameter, mm, from ``aperture_mm`` or ``f_number``."""
        return self.aperture_mm if self.aperture_mm is not None else intr.focal_length_mm / self.f_number


class SensorConfig(Strict):
    """The detector (``[sensor]``): a physical sensor (default), Basilisk's paper corruptions, or none.

    ``preset = "NAME"`` starts from ``renderer/presets/NAME.toml`` (``cmos-space``, ``ccd-space``,
    ``paper-basilisk``); the other keys override it. Physical keys are the fields of
    :class:`marsopnav.renderer.sensor.SensorParams` and are validated there; ``pixel_pitch_um`` defaults to the
    camera's pixel pitch (:meth:`build`).
    """

    model_config = ConfigDict(extra="allow", strict=True, allow_inf_nan=False)
    preset: Optional[str] = None
    mode: Optional[Literal[SENSOR_MODES]] = None  # type: ignore[valid-type]

    @property
    def resolved_mode(self) -> str:
        """``mode``, else the preset's mode, else ``physical``."""
        if self.mode is not None:
            return self.mode
        if self.preset is not None:
            from .sensor import load_preset

            return load_preset(self.preset).get("mode", "physical")
        return "physical"

    @model_validator(mode="after")
    def _check(self):
        from .basilisk_camera import BasiliskError
        from .sensor import SensorError

        try:
            self.build(pixel_pitch_um=None)
        except (SensorError, BasiliskError) as exc:
            raise ValueError(str(exc)) from None
        return self

    def build(self, pixel_pitch_um: float | None):
        """``SensorParams`` (physical), ``BasiliskParams`` (basilisk) or ``None`` (none), validated by the sensor
        modules themselves. ``pixel_pitch_um``: the camera's pitch, used unless this table sets one (a preset's
        pitch describes its own product); ``None`` keeps the table's or preset's."""
        from .basilisk_camera import BasiliskParams
        from .sensor import load_preset, sensor_params_from_dict

        mode = self.resolved_mode
        extra = dict(self.model_extra or {})
        if mode == "none":
            if extra:
                raise ValueError(f'sensor.mode = "none" takes no other keys, got {sorted(extra)}')
            return None
        if mode == "basilisk":
            base = load_preset(self.preset) if self.preset is not None else {}
            return BasiliskParams.from_dict({**base, **extra, "mode": "basilisk"})
        table = {**extra, "mode": "physical"}
        if self.preset is not None:
            table["preset"] = self.preset
        if pixel_pitch_um is not None:
            table.setdefault("pixel_pitch_um", pixel_pitch_um)
        return sensor_params_from_dict(table)


class OpticsConfig(Strict):
    """Optics after the pinhole render (``[optics]``): PSF, extra vignetting, Brown-Conrady distortion.

    Frozen and hashable, so it keys the optics cache (:func:`marsopnav.renderer.setup.optics_setup`) directly.
    """

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)
    psf: str = "none"
    psf_sigma_px: float = Field(default=1.0, gt=0.0)
    defocus_radius_px: float = Field(default=1.0, gt=0.0)
    #: ``psf = "core-halo"``: the core (``gaussian`` of ``psf_sigma_px``, or ``airy``) plus a halo holding
    #: ``halo_fraction`` of the energy (:func:`marsopnav.renderer.optics.core_halo_psf`).
    psf_core: Literal["gaussian", "airy"] = "gaussian"
    halo_fraction: float = Field(default=0.0, ge=0.0, lt=1.0)
    halo_profile: Literal["power", "exponential"] = "power"
    halo_scale_px: float = Field(default=5.0, gt=0.0)
    #: Far-wing slope of the ``power`` halo, brightness ~ r^-halo_power (> 2 for a finite energy).
    halo_power: float = Field(default=3.0, gt=2.0)
    halo_radius_px: int = Field(default=128, ge=1, le=4096)
    #: Fraction of the light spread as a uniform veil over the detector after the PSF (the camera's veiling glare
    #: index, ISO 9358: :func:`marsopnav.renderer.optics.veiling_glare`); 0 adds nothing.
    veiling_glare: float = Field(default=0.0, ge=0.0, lt=1.0)
    vignetting: str = "natural"
    distortion: dict[str, float] = Field(default_factory=dict)

    def __hash__(self) -> int:
        return hash(
            (
                self.psf,
                self.psf_sigma_px,
                self.defocus_radius_px,
                self.psf_core,
                self.halo_fraction,
                self.halo_profile,
                self.halo_scale_px,
                self.halo_power,
                self.halo_radius_px,
                self.veiling_glare,
                self.vignetting,
                tuple(sorted(self.distortion.items())),
            )
        )

    @field_validator("psf")
    @classmethod
    def _psf(cls, v: str) -> str:
        if v not in ("none", "gaussian", "airy", "defocus", "core-halo") and not v.lower().endswith(
            (".npy", ".png", ".tif", ".tiff", ".exr")
        ):
            raise ValueError("expected none, gaussian, airy, defocus, core-halo or a kernel file (.npy or an image)")
        return v

    @field_validator("distortion")
    @classmethod
    def _dist(cls, v):
        from .optics import BrownConrady, OpticsError

        try:
            BrownConrady.from_mapping(v)
        except OpticsError as exc:
            raise ValueError(str(exc)) from None
        return v


class RenderConfig(Strict):
    """How the image is computed (``[render]``)."""

    variant: Literal[VARIANTS] = "auto"  # type: ignore[valid-type]
    spp: int = Field(default=16, ge=1, le=1 << 16)
    sampler: Literal[SAMPLERS] = "multijitter"  # type: ignore[valid-type]
    seed: int = Field(default=0, ge=0, lt=1 << 31)
    spectral_importance: Literal[tuple(IMPORTANCE_EXPONENT)] = "electrons"  # type: ignore[valid-type]
    texture_filter: Literal["exact", "footprint"] = "exact"
    #: ``auto``: the convex kernel for the bare ellipsoid in llvm_ad_spectral, else Mitsuba's integrators
    #: (:func:`marsopnav.renderer.mitsuba_scene.resolve_method`).
    method: Literal[METHODS] = "auto"  # type: ignore[valid-type]
    #: Samples per limb pixel with the convex kernel; 0: four times ``spp``.
    limb_spp: int = Field(default=0, ge=0, le=1 << 16)


class RenderImageConfig(Strict):
    """A complete render-image configuration."""

    scene: SceneConfig = Field(default_factory=SceneConfig)
    camera: CameraConfig = Field(default_factory=CameraConfig)
    render: RenderConfig = Field(default_factory=RenderConfig)
    sensor: SensorConfig = Field(default_factory=SensorConfig)
    optics: OpticsConfig = Field(default_factory=OpticsConfig)

    @model_validator(mode="after")
    def _smear_needs_exposure(self):
        if any(self.camera.attitude_rate_deg_per_s) and self.sensor.resolved_mode != "physical":
            raise ValueError(
                f"camera.attitude_rate_deg_per_s = {list(self.camera.attitude_rate_deg_per_s)} needs a "
                f"physical sensor (smear = rate x exposure), not sensor mode {self.sensor.resolved_mode!r}"
            )
        return self

    @model_validator(mode="after")
    def _geometry(self):
        cam = self.camera
        if cam.position_km is None and cam.orbit is None:
            raise ValueError("the camera needs camera.position_km or camera.orbit")
        r = camera_position_km(self)
        key = "camera.position_km" if cam.position_km is not None else "camera.orbit"
        if np.sum((r / np.asarray(self.scene.radii_km)) ** 2) <= 1.0:
            raise ValueError(f"{key} puts the camera at {np.round(r, 3).tolist()} km, inside Mars")
        if cam.attitude_mrp is None and cam.attitude_quaternion is None:
            try:
                dcm_look_at(r, np.asarray(cam.look_at_km), np.asarray(cam.up))
            except ValueError as exc:
                raise ValueError(
                    f"camera.look_at_km = {list(cam.look_at_km)}, camera.up = {list(cam.up)}: {exc}"
                ) from None
        return self


def camera_position_km(cfg: RenderImageConfig) -> np.ndarray:
    """The camera's inertial position, km (from ``camera.position_km`` or ``camera.orbit``)."""
    if cfg.camera.position_km is not None:
        return np.asarray(cfg.camera.position_km, dtype=float)
    r, _ = state_from_elements(cfg.camera.orbit.elements())
    return r
