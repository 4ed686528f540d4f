"""One spectral render of Mars in physical units, with its truth labels.

:func:`render` takes plain values (intrinsics, pose, epoch orientation, Sun) and returns
:class:`RenderResult`: the response-integrated radiance ``integral L R dlambda`` (W m^-2 sr^-1), the
photo-electron rate per pixel (e-/s) and the labels. Scenes are cached per :class:`SceneSpec`, so a sequence of
renders with the same static settings reuses one Mitsuba scene and its compiled kernel.

Electron rate of pixel ``(i, j)``: ``e_ij = A_ap cos(theta_ij) Omega_ij integral L(lambda) R(lambda)
lambda / (h c) dlambda`` with ``A_ap`` the entrance-pupil area, ``Omega_ij`` the pixel's exact solid angle and
``theta_ij`` its off-axis angle (so the natural cos^4 fall-off is included); ``R`` is quantum efficiency times
optics transmission (electrons per photon).
"""

from __future__ import annotations

import functools
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .camera import Intrinsics, Pose
from .labels import Labels, compute_labels, topography_limb_deviation
from .mitsuba_scene import MarsScene, SceneSpec

_SCENES: OrderedDict[SceneSpec, MarsScene] = OrderedDict()
_MAX_SCENES = 2


@dataclass(frozen=True)
class SceneInputs:
    """The static description of what is rendered (everything but the pose, Sun and epoch)."""

    spec: SceneSpec
    response: np.ndarray
    reflectance_shape: np.ndarray
    albedo_map_rgb: np.ndarray | None
    dem_m: np.ndarray | None = None
    #: Spectral shape of the reflected light, for wavelength importance sampling (default: the albedo shape).
    sampling_shape: np.ndarray | None = None


@dataclass
class RenderResult:
    """A render's images (float32, ``(H, W)``, or ``(H, W, 3)`` R, G, B for a colour filter array) and labels."""

    radiance_w_per_m2_sr: np.ndarray
    electrons_per_s: np.ndarray
    labels: Labels
    render_time_s: float
    variant: str


def get_scene(inputs: SceneInputs, fov_x_deg: float) -> MarsScene:
    """The cached :class:`MarsScene` for ``inputs`` (built on first use; ``fov_x_deg`` only seeds the build, each
    render sets its own view)."""
    scene = _SCENES.get(inputs.spec)
    if scene is None:
        scene = MarsScene(
            inputs.spec,
            inputs.response,
            inputs.reflectance_shape,
            inputs.albedo_map_rgb,
            fov_x_deg,
            inputs.dem_m,
            inputs.sampling_shape,
        )
        _SCENES[inputs.spec] = scene
        while len(_SCENES) > _MAX_SCENES:
            _SCENES.popitem(last=False)
    else:
        _SCENES.move_to_end(inputs.spec)
    return scene


def clear_scene_cache() -> None:
    """Forget all built scenes (frees their memory)."""
    _SCENES.clear()


@functools.lru_cache(maxsize=8)
def _solid_angle_times_cos(intr: Intrinsics) -> np.ndarray:
    """``Omega_ij cos(theta_ij)`` per pixel (cached: the same camera renders a whole dataset)."""
    return intr.pixel_solid_angle_sr() * intr.cos_off_axis()


def render(
    inputs: SceneInputs,
    intr: Intrinsics,
    pose: Pose,
    dcm_bn: np.ndarray,
    sun_direction_inertial: np.ndarray,
    sun_distance_au: float,
    aperture_area_m2: float,
    seed: int = 0,
) -> RenderResult:
    """Render one image; see the module docstring for the units."""
    spec = inputs.spec
    if (intr.width_px, intr.height_px) != (spec.width_px, spec.height_px):
        raise ValueError("intrinsics and scene spec disagree on the resolution")
    labels = compute_labels(intr, pose, dcm_bn, sun_direction_inertial, sun_distance_au, spec.radii_km)
    if inputs.dem_m is not None:
        dev = topography_limb_deviation(intr, pose, dcm_bn, inputs.dem_m, spec.radii_km)
        labels.extra.update({f"limb_topography_{k}": v for k, v in dev.items()})
    scene = get_scene(inputs, intr.fov_x_deg)
    p_b = dcm_bn @ np.asarray(pose.position_km, dtype=float)
    dcm_bc = dcm_bn @ pose.dcm_cn.T
    s_b = dcm_bn @ np.asarray(sun_direction_inertial, dtype=float)
    r_max = max(spec.radii_km)
    rng = float(np.linalg.norm(p_b))
    # Relief reaches ~22 km and the haze its top: keep the near plane below both.
    margin_km = 30.0 + (spec.haze.top_km if spec.haze is not None else 0.0)
    near = max(1e-3, 0.5 * (rng - r_max - margin_km))
    far = rng + 2.0 * r_max
    t0 = time.perf_counter()
    scene.set_view(p_b, dcm_bc, s_b, intr, (near, far))
    radiance_1au, photons_1au = scene.render(seed)
    elapsed = time.perf_counter() - t0
    scale = 1.0 / sun_distance_au**2
    etendue = aperture_area_m2 * _solid_angle_times_cos(intr)[:, :, None]
    radiance = radiance_1au * np.float32(scale)
    electrons = (photons_1au.astype(np.float64) * scale * etendue).astype(np.float32)
    if radiance.shape[2] == 1:  # a monochrome camera: (H, W)
        radiance, electrons = radiance[:, :, 0], electrons[:, :, 0]
    return RenderResult(radiance, electrons, labels, elapsed, spec.variant)
