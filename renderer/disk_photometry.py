"""Disk-integrated photometry of renders: Mars' rendered phase curve and geometric albedos in Johnson bands.

Recipe (REFERENCE section 4): light with the solar spectrum at 1 au, view from far away (2000 Mars radii, so the
near side's extra brightness ~R/D is 5e-4) with a pinhole and exact pixel solid angles, and form
``p Phi(alpha) = sum(L_ij Omega_ij) / (E_band (R / D)^2)`` with ``L`` the band radiance (``johnson:V`` response),
``E_band = integral E(lambda) S(lambda) dlambda`` and ``R = 3389.5`` km (the mean radius); then
``V(1, alpha) = -3.536 - 2.5 log10(p Phi_V)``. A Lambert sphere of albedo A gives
``(2 A / 3) (sin a + (pi - a) cos a) / pi`` (tested in ``tests/test_render_radiometry.py``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from marsopnav.scenes.constants import MARS_MEAN_RADIUS_KM
from marsopnav.scenes.spectra import johnson_passband, solar_irradiance_1au

DISTANCE_RADII = 2000.0


@dataclass
class DiskSample:
    """One rendered phase: the phase angle (deg), the band, and the disk-integrated reflectance ``p Phi``."""

    phase_deg: float
    band: str
    p_phi: float


def render_disk_reflectance(
    base: dict, phases_deg, band: str = "V", resolution_px: int = 128, spp: int = 64, build=None
) -> list[DiskSample]:
    """Render the disk at each phase in ``band`` and return ``p Phi`` per phase.

    ``base`` is a raw render-config dict (scene table as the user sets it: law, maps, haze); the camera, Sun and
    response are set here. ``build(data) -> RenderSetup`` turns a dict into a render setup (the config layer's
    builder; passed in so this stage does not import the configuration package).
    """
    distance_km = DISTANCE_RADII * MARS_MEAN_RADIUS_KM
    fov_deg = 2.5 * np.degrees(np.arcsin(1.0 / DISTANCE_RADII))  # the disk fills 80 % of the frame
    e_band = float(np.sum(johnson_passband(band) * solar_irradiance_1au()))
    out = []
    for alpha in phases_deg:
        a = np.radians(float(alpha))
        data = copy.deepcopy(base)
        scene = data.setdefault("scene", {})
        scene.update({"sun_direction": [float(np.cos(a)), float(np.sin(a)), 0.0], "sun_distance_au": 1.0})
        cam = data.setdefault("camera", {})
        for k in ("orbit", "attitude_mrp", "attitude_quaternion", "focal_length_mm"):
            cam.pop(k, None)
        cam.update(
            {
                "position_km": [distance_km, 0.0, 0.0],
                "look_at_km": [0.0, 0.0, 0.0],
                "up": [0.0, 0.0, 1.0],
                "resolution_px": [resolution_px, resolution_px],
                "sensor_size_mm": [10.0, 10.0],
                "fov_deg": fov_deg,
                "spectral_response": f"johnson:{band}",
            }
        )
        data.setdefault("render", {})["spp"] = spp
        setup = build(data)
        img = setup.render().radiance_w_per_m2_sr.astype(np.float64)
        flux = float(np.sum(img * setup.intrinsics.pixel_solid_angle_sr()))
        out.append(DiskSample(float(alpha), band, flux / (e_band * (MARS_MEAN_RADIUS_KM / distance_km) ** 2)))
    return out
