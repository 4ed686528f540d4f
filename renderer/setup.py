"""From a validated render configuration to the renderer's inputs: scene, camera, Sun, optics and sensor.

:func:`build_setup` loads the maps and spectra, runs the ephemeris and builds the optics and sensor of one
:class:`marsopnav.renderer.config_schema.RenderImageConfig`; the result, :class:`RenderSetup`, renders and
captures. Relative file paths in a config (albedo map, DEM, spectral response CSV, PSF and vignetting files)
resolve against ``base_dir``, the directory of the file that named them.

Files and derived arrays are cached per process (a job asks for the same ones for every sample): keys are resolved
paths, and the Mitsuba scene is keyed by the content of what it renders (the response's values, not the name of
its file).
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from marsopnav.scenes import albedo as albedo_maps
from marsopnav.scenes import spectra
from marsopnav.scenes.ephemeris import Epoch, parse_utc, sun_direction_and_distance
from marsopnav.scenes.frames import dcm_from_mrp, dcm_from_quaternion, dcm_look_at
from marsopnav.scenes.orientation import dcm_body_from_inertial
from marsopnav.scenes.reflectance import albedo_shape, geometric_albedo_spectrum, map_modulation, mars_albedo_v
from marsopnav.scenes.topography import TopographyError, read_megdr

from .basilisk_camera import BasiliskError
from .camera import Intrinsics, Pose
from .capture import Capture, OpticsSetup, capture
from .config_schema import CameraConfig, ConfigError, OpticsConfig, RenderImageConfig, SceneConfig, camera_position_km
from .mitsuba_scene import MethodUnavailable, SceneSpec, resolve_method
from .render import SceneInputs
from .sensor import SensorError
from .variants import resolve_variant


def intrinsics(cam: CameraConfig) -> Intrinsics:
    """Pinhole intrinsics of ``[camera]``."""
    return cam.intrinsics()


def camera_attitude(cam: CameraConfig, position_km: np.ndarray) -> np.ndarray:
    """``dcm_CN`` from an MRP, a quaternion, or look-at + up."""
    if cam.attitude_mrp is not None:
        return dcm_from_mrp(np.asarray(cam.attitude_mrp))
    if cam.attitude_quaternion is not None:
        return dcm_from_quaternion(np.asarray(cam.attitude_quaternion))
    return dcm_look_at(position_km, np.asarray(cam.look_at_km), np.asarray(cam.up))


def aperture_diameter_mm(cam: CameraConfig, intr: Intrinsics) -> float:
    """Entrance-pupil diameter, mm, from ``aperture_mm`` or ``f_number``."""
    return cam.aperture_diameter_mm(intr)


def aperture_area_m2(cam: CameraConfig, intr: Intrinsics) -> float:
    """Entrance-pupil area, m^2."""
    return float(np.pi * (0.5e-3 * aperture_diameter_mm(cam, intr)) ** 2)


def sun_geometry(scene: SceneConfig, epoch: Epoch) -> tuple[np.ndarray, float]:
    """Unit vector from Mars to the Sun (frame N) and the distance in au (ephemeris unless overridden)."""
    direction, distance = None, None
    if scene.sun_direction is None or scene.sun_distance_au is None:
        direction, distance = sun_direction_and_distance(epoch, scene.ephemeris)
    if scene.sun_direction is not None:
        direction = np.asarray(scene.sun_direction, dtype=float) / np.linalg.norm(scene.sun_direction)
    if scene.sun_distance_au is not None:
        distance = float(scene.sun_distance_au)
    return direction, distance


def _resolve(name: str, base_dir: Path) -> Path:
    path = Path(name)
    return path if path.is_absolute() else Path(base_dir) / path


def albedo_map_array(scene: SceneConfig, base_dir: Path) -> tuple[np.ndarray | None, str]:
    """The relative reflectance map (grey or RGB, per ``albedo_map_color``) and a key naming it."""
    if scene.albedo_map == "none":
        return None, "none"
    path = albedo_maps.viking_map_path() if scene.albedo_map == "viking" else _resolve(scene.albedo_map, base_dir)
    try:
        rgb = albedo_maps.load_albedo_map(str(path))
    except albedo_maps.AlbedoMapError as exc:
        raise ConfigError(f"scene.albedo_map = {scene.albedo_map!r}: {exc}") from None
    m = rgb if scene.albedo_map_color == "rgb" else _luminance(str(path))
    key = f"{Path(path).resolve()}:{scene.albedo_map_color}"
    if scene.albedo_map_contrast != 1.0:
        m = _contrasted(str(path), scene.albedo_map_color, scene.albedo_map_contrast)
        key += f":contrast={scene.albedo_map_contrast!r}"
    return m, key


@functools.lru_cache(maxsize=2)
def _contrasted(path: str, color: str, exponent: float) -> np.ndarray:
    m = albedo_maps.load_albedo_map(path) if color == "rgb" else _luminance(path)
    return albedo_maps.stretch_contrast(m, exponent)


@functools.lru_cache(maxsize=4)
def _luminance(path: str) -> np.ndarray:
    return albedo_maps.to_luminance(albedo_maps.load_albedo_map(path))


def response_array(cam: CameraConfig, base_dir: Path) -> np.ndarray:
    """The camera's spectral response on the grid, ``(N,)``, or ``(3, N)`` (R, G, B) behind a colour filter array:
    ``camera.cfa_responses`` if given, else generic Bayer dyes times ``camera.spectral_response``."""
    try:
        base = spectra.spectral_response(cam.spectral_response, base_dir)
    except spectra.SpectrumError as exc:
        raise ConfigError(f"camera.spectral_response = {cam.spectral_response!r}: {exc}") from None
    if cam.cfa == "none":
        return base
    if cam.cfa_responses is None:
        return spectra.generic_cfa_transmissions() * base
    out = []
    for name, spec in zip("RGB", cam.cfa_responses):
        try:
            out.append(spectra.spectral_response(spec, base_dir))
        except spectra.SpectrumError as exc:
            raise ConfigError(f"camera.cfa_responses ({name}) = {spec!r}: {exc}") from None
    return np.stack(out)


def array_key(a: np.ndarray) -> str:
    """A cache key for an array's values (sha256 of its shape, dtype and bytes)."""
    a = np.ascontiguousarray(a)
    return hashlib.sha256(f"{a.shape}{a.dtype}".encode() + a.tobytes()).hexdigest()


def dem_array(scene: SceneConfig, base_dir: Path) -> tuple[np.ndarray | None, str]:
    """The MOLA MEGDR heights (m) of ``scene.dem`` and a key naming them, or ``(None, "none")``."""
    if scene.dem == "none":
        return None, "none"
    path = _resolve(scene.dem, base_dir).resolve()
    try:
        return _read_dem(str(path)), str(path)
    except TopographyError as exc:
        raise ConfigError(f"scene.dem = {scene.dem!r}: {exc}") from None


@functools.lru_cache(maxsize=2)
def _read_dem(path: str) -> np.ndarray:
    return read_megdr(path)


_MODULATIONS: dict = {}


def _modulation(law, albedo_v: float, spectrum: str, map_key: str, relative_map: np.ndarray) -> np.ndarray:
    """The map's albedo-parameter modulation for this law (cached: it costs a fraction of a second)."""
    key = (law, albedo_v, spectrum, map_key)
    if key not in _MODULATIONS:
        if len(_MODULATIONS) >= 4:
            _MODULATIONS.pop(next(iter(_MODULATIONS)))
        _MODULATIONS[key] = map_modulation(law, albedo_v, albedo_shape(law, spectrum), relative_map)
    return _MODULATIONS[key]


def effective_wavelength_nm(response: np.ndarray, shape: np.ndarray) -> float:
    """Response-weighted wavelength of the scene's light, ``integral lambda R E rho / integral R E rho``, nm
    (all channels together for a colour filter array)."""
    w = np.atleast_2d(response).sum(axis=0) * spectra.solar_irradiance_1au() * shape
    return float(np.sum(w * spectra.GRID_NM) / np.sum(w))


def optics_setup(cfg: RenderImageConfig, intr: Intrinsics, wavelength_nm: float, base_dir: Path) -> OpticsSetup:
    """The PSF kernel, vignetting map and distortion of ``[optics]`` (errors name the key); cached, since every
    sample of a job asks for the same optics (kernels and map files are built and read once)."""
    aperture_mm = aperture_diameter_mm(cfg.camera, intr)
    return _optics_setup(cfg.optics, intr, round(wavelength_nm, 6), aperture_mm, Path(base_dir).resolve())


@functools.lru_cache(maxsize=8)
def _optics_setup(
    oc: OpticsConfig, intr: Intrinsics, wavelength_nm: float, aperture_mm: float, base_dir: Path
) -> OpticsSetup:
    from . import optics as op

    try:
        kernel = None
        core = oc.psf_core if oc.psf == "core-halo" else oc.psf
        if core == "gaussian":
            kernel = op.gaussian_psf(oc.psf_sigma_px)
        elif core == "airy":
            kernel = op.airy_psf(wavelength_nm, intr.focal_length_mm / aperture_mm, intr.pixel_pitch_mm * 1000.0)
        if oc.psf == "core-halo":
            kernel = op.core_halo_psf(
                kernel, oc.halo_fraction, oc.halo_scale_px, oc.halo_power, oc.halo_profile, oc.halo_radius_px
            )
        elif oc.psf == "defocus":
            kernel = op.defocus_psf(oc.defocus_radius_px)
        elif oc.psf not in ("none", "gaussian", "airy"):
            kernel = op.psf_from_file(_resolve(oc.psf, base_dir))
        vmap = None
        if oc.vignetting != "natural":
            vmap = op.vignetting_factor(op.map_from_file(_resolve(oc.vignetting, base_dir)), intr)
        return OpticsSetup(op.BrownConrady.from_mapping(oc.distortion), kernel, vmap, oc.psf, oc.veiling_glare)
    except op.OpticsError as exc:
        raise ConfigError(str(exc)) from None


@dataclass
class RenderSetup:
    """Everything :func:`marsopnav.renderer.render.render` and :func:`marsopnav.renderer.capture.capture` need,
    built from a config."""

    inputs: SceneInputs
    intrinsics: Intrinsics
    pose: Pose
    epoch: Epoch
    dcm_bn: np.ndarray
    sun_direction_inertial: np.ndarray
    sun_distance_au: float
    aperture_area_m2: float
    seed: int
    optics: OpticsSetup = OpticsSetup()
    sensor: object = None
    attitude_rate_deg_per_s: tuple = (0.0, 0.0, 0.0)

    def render(self):
        from .render import render

        return render(
            self.inputs,
            self.intrinsics,
            self.pose,
            self.dcm_bn,
            self.sun_direction_inertial,
            self.sun_distance_au,
            self.aperture_area_m2,
            seed=self.seed,
        )

    def capture(self, result, rng: np.random.Generator) -> Capture:
        """Optics and sensor applied to a render of this setup (:mod:`marsopnav.renderer.capture`)."""
        return capture(
            result.electrons_per_s,
            result.labels,
            self.intrinsics,
            self.optics,
            self.sensor,
            self.attitude_rate_deg_per_s,
            rng,
        )


def build_setup(cfg: RenderImageConfig, base_dir: Path | None = None) -> RenderSetup:
    """Translate a validated config into render inputs (loads maps and spectra, runs the ephemeris).

    The law's albedo parameter: ``scene.albedo`` at V, or (unset) the value that gives Mars' V geometric albedo
    0.170 under that law; its spectrum and the map's modulation follow :mod:`marsopnav.scenes.reflectance`.
    """
    base_dir = Path(base_dir or Path.cwd())
    sc, cam, rd = cfg.scene, cfg.camera, cfg.render
    epoch = parse_utc(sc.epoch_utc)
    intr = intrinsics(cam)
    position = camera_position_km(cfg)
    pose = Pose(position, camera_attitude(cam, position))
    sun_dir, sun_au = sun_geometry(sc, epoch)
    law = sc.photometry.build()
    try:
        albedo_v = mars_albedo_v(law) if sc.albedo is None else sc.albedo
        shape = albedo_shape(law, sc.reflectance_spectrum)
    except ValueError as exc:
        raise ConfigError(
            f"scene.photometry = {law.params()} cannot reproduce Mars' geometric albedos ({exc}); "
            "set scene.albedo (and scene.reflectance_spectrum) explicitly"
        ) from None
    relative_map, map_key = albedo_map_array(sc, base_dir)
    amap = None if relative_map is None else _modulation(law, albedo_v, sc.reflectance_spectrum, map_key, relative_map)
    dem, dem_key = dem_array(sc, base_dir)
    response = response_array(cam, base_dir)
    haze = {} if sc.atmosphere is None else {"haze": sc.atmosphere.build(), "haze_max_depth": sc.atmosphere.max_depth}
    variant = resolve_variant(rd.variant)
    try:
        haze_model = "volumetric" if sc.atmosphere is None else sc.atmosphere.model
        method = resolve_method(rd.method, variant, sc.atmosphere is not None, dem is not None, haze_model)
    except MethodUnavailable as exc:
        raise ConfigError(str(exc)) from None
    spec = SceneSpec(
        width_px=intr.width_px,
        height_px=intr.height_px,
        radii_km=tuple(sc.radii_km),
        mesh_level=sc.mesh_level,
        law=law,
        albedo_v=albedo_v,
        shape_key=sc.reflectance_spectrum,
        albedo_map_key=map_key,
        response_key=array_key(response),  # the values: two folders' qe.csv files differ
        spp=rd.spp,
        sampler=rd.sampler,
        variant=variant,
        ifov_rad=1.0 / intr.fx_px if rd.texture_filter == "footprint" else 0.0,  # a scene key only when used
        texels_per_footprint=1.0 if rd.texture_filter == "footprint" else 0.0,
        spectral_importance=rd.spectral_importance,
        dem_key=dem_key,
        method=method,
        limb_spp=rd.limb_spp if method == "convex" else 0,  # a scene key only when used
        **haze,
    )
    sampling = geometric_albedo_spectrum(law, albedo_v, shape)
    inputs = SceneInputs(spec, response, shape, amap, dem, sampling / max(float(sampling.max()), 1e-12))
    try:
        sensor = cfg.sensor.build(pixel_pitch_um=intr.pixel_pitch_mm * 1000.0)
    except (SensorError, BasiliskError) as exc:
        raise ConfigError(str(exc)) from None
    return RenderSetup(
        inputs,
        intr,
        pose,
        epoch,
        dcm_body_from_inertial(epoch.days_tdb_since_j2000),
        sun_dir,
        sun_au,
        aperture_area_m2(cam, intr),
        rd.seed,
        optics=optics_setup(cfg, intr, effective_wavelength_nm(response, shape), base_dir),
        sensor=sensor,
        attitude_rate_deg_per_s=tuple(cam.attitude_rate_deg_per_s),
    )
