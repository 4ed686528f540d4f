"""Radiometry of the render against the analytic Lambert sphere (REFERENCE section 4), in every variant.

Uniform Lambert sphere of albedo A (``albedo_map = "none"``, flat reflectance) under a flat response R = 1 on
500-600 nm, lit by the ASTM G-173 Sun at 1 au: E_band = integral of E over the band.

* The sub-solar pixel at zero phase: ``L = A E_band / pi``.
* The disk-integrated signal ``sum L_ij Omega_ij`` equals the irradiance the sphere sends to a far observer,
  ``p Phi(alpha) E_band (R / D)^2`` with ``p = 2 A / 3`` and ``Phi = (sin a + (pi - a) cos a) / pi``.
* The electron rate is ``A_ap cos(theta) Omega integral L R lambda / (h c)``: per pixel, radiance times the
  band's photon-weighted wavelength.
"""

import numpy as np
import pytest
from helpers import setup_from

from marsopnav.scenes.constants import PLANCK_J_S, SPEED_OF_LIGHT_M_PER_S
from marsopnav.scenes.spectra import GRID_NM, solar_irradiance_1au, spectral_response

#: Issue tolerance for the radiometric checks.
RADIOMETRY_REL = 0.005
R_KM = 3396.19
ALBEDO = 0.3


def _setup(variant, position_km, sun_direction, resolution, fov_deg, spp, mesh_level):
    return setup_from(
        {
            "scene": {
                "albedo_map": "none",
                "reflectance_spectrum": "flat",
                "albedo": ALBEDO,
                "radii_km": [R_KM] * 3,
                "photometry": "lambert",
                "sun_direction": list(sun_direction),
                "sun_distance_au": 1.0,
                "mesh_level": mesh_level,
            },
            "camera": {
                "orbit": None,
                "position_km": list(position_km),
                "resolution_px": [resolution, resolution],
                "sensor_size_mm": [10.0, 10.0],
                "fov_deg": fov_deg,
                "spectral_response": "flat:500:600",
            },
            "render": {"variant": variant, "spp": spp, "seed": 11},
        }
    )[1]


def e_band():
    return float(np.sum(spectral_response("flat:500:600") * solar_irradiance_1au()))


def _sizes(variant):
    # The scalar variant is slow: fewer pixels, samples and triangles (level 6: ~1 km chords, 3e-5 in area).
    return (64, 16, 6) if variant == "scalar_spectral" else (192, 64, 7)


def test_subsolar_pixel_at_zero_phase(variant):
    res, spp, level = _sizes(variant)
    setup = _setup(variant, [20000.0, 0.0, 0.0], [1.0, 0.0, 0.0], res if res % 2 else res + 1, 55.0, spp, level)
    img = setup.render().radiance_w_per_m2_sr
    c = img.shape[0] // 2  # odd size: the central pixel is centred on the sub-solar point
    assert img[c, c] == pytest.approx(ALBEDO * e_band() / np.pi, rel=RADIOMETRY_REL)


@pytest.mark.parametrize("phase_deg", [0.0, 60.0, 120.0])
def test_disk_integrated_signal_matches_lambert_sphere(variant, phase_deg):
    res, spp, level = _sizes(variant)
    # Far field: the near side is closer than the centre by up to R, which brightens a finite-distance disk by
    # about (R / D); at D = 2000 R that is 4e-4.
    distance = 2000 * R_KM
    a = np.radians(phase_deg)
    pos = [distance, 0.0, 0.0]
    sun = [np.cos(a), np.sin(a), 0.0]
    fov = 2 * np.degrees(np.arcsin(R_KM / distance)) * 1.25  # the disk fills 80 % of the width
    setup = _setup(variant, pos, sun, res, fov, spp * 2, level)
    img = setup.render().radiance_w_per_m2_sr
    measured = float(np.sum(img * setup.intrinsics.pixel_solid_angle_sr()))
    phi = (np.sin(a) + (np.pi - a) * np.cos(a)) / np.pi
    expected = (2 * ALBEDO / 3) * phi * e_band() * (R_KM / distance) ** 2
    assert measured == pytest.approx(expected, rel=RADIOMETRY_REL)


def test_electron_rate_is_photon_weighted_radiance(fast_variant):
    setup = _setup(fast_variant, [20000.0, 0.0, 0.0], [0.8, 0.6, 0.0], 96, 55.0, 32, 7)
    result = setup.render()
    lit = result.radiance_w_per_m2_sr > 0.05 * result.radiance_w_per_m2_sr.max()
    e = solar_irradiance_1au() * spectral_response("flat:500:600")
    lam_eff_m = float(np.sum(e * GRID_NM) / np.sum(e)) * 1e-9
    etendue = setup.aperture_area_m2 * setup.intrinsics.pixel_solid_angle_sr() * setup.intrinsics.cos_off_axis()
    expected = result.radiance_w_per_m2_sr * lam_eff_m / (PLANCK_J_S * SPEED_OF_LIGHT_M_PER_S) * etendue
    ratio = result.electrons_per_s[lit] / expected[lit]
    assert np.median(ratio) == pytest.approx(1.0, rel=RADIOMETRY_REL)


def test_inverse_square_sun_distance(fast_variant):
    a = _setup(fast_variant, [20000.0, 0.0, 0.0], [1.0, 0.0, 0.0], 32, 55.0, 4, 5)
    img1 = a.render().radiance_w_per_m2_sr
    a.sun_distance_au = 1.6
    img2 = a.render().radiance_w_per_m2_sr
    assert np.allclose(img2, img1 / 1.6**2, rtol=1e-5)
