"""The rendered limb against the analytic ellipsoid's, and the camera conventions, on noise-free renders.

A test-only photometric law makes every lit, visible point equally bright at zero phase (``f = A / (pi mu0)``,
so ``L = A E / pi``): a pixel's value divided by that radiance is then the fraction of it covered by Mars, and
comparing it with the exact coverage of the label conic measures where the rendered limb lies.
"""

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest
from helpers import setup_from

from marsopnav.scenes import photometry
from marsopnav.scenes.spectra import solar_irradiance_1au

#: Issue requirement for the limb of the tessellated ellipsoid at 4,000-60,000 km: mean offset <= 0.02 px.
LIMB_BIAS_PX = 0.02
#: Limb points found in the image against the label ellipse: RMS <= 0.05 px.
LIMB_RMS_PX = 0.05


@dataclass(frozen=True)
class FlatDisk:
    name: ClassVar[str] = "test_flat_disk"

    def brdf(self, mu0, mu, cos_g, albedo, ops=photometry.NUMPY_OPS):
        return albedo / (ops.pi * ops.maximum(mu0, 1e-6))

    def params(self):
        return {"law": self.name}


@pytest.fixture(autouse=True)
def _register_flat_law():
    photometry.LAWS[FlatDisk.name] = FlatDisk
    yield
    photometry.LAWS.pop(FlatDisk.name, None)


def conic_coverage(conic, shape, sub=32):
    """Exact-to-1/sub^2 fraction of each pixel inside the conic (negative inside), by supersampling."""
    h, w = shape
    offs = (np.arange(sub) + 0.5) / sub - 0.5
    cov = np.zeros(shape)
    ys, xs = np.mgrid[0:h, 0:w]
    # Only pixels near the boundary need supersampling; others are all-in or all-out.
    u = np.stack([xs, ys, np.ones_like(xs)], -1).astype(float)
    val = np.einsum("...i,ij,...j->...", u, conic, u)
    grad = 2 * np.einsum("...i,ij->...j", u, conic)[..., :2]
    dist = val / np.maximum(np.linalg.norm(grad, axis=-1), 1e-30)
    near = np.abs(dist) < 1.5
    cov[dist < 0] = 1.0
    cov[near] = 0.0
    jj, ii = np.nonzero(near)
    for dy in offs:
        for dx in offs:
            uu = np.stack([ii + dx, jj + dy, np.ones_like(ii, dtype=float)], -1)
            inside = np.einsum("ki,ij,kj->k", uu, conic, uu) < 0
            cov[jj, ii] += inside / sub**2
    return cov, near


def limb_offsets(coverage_render, coverage_label, near):
    """Per image row (or column, where the limb runs more horizontally) displacement of the rendered limb, px."""
    diff = np.where(near, coverage_render - coverage_label, 0.0)
    offsets = []
    for axis in (0, 1):
        counts = near.sum(axis=1 - axis) if axis == 0 else near.sum(axis=0)
        lines = diff if axis == 0 else diff.T
        masks = near if axis == 0 else near.T
        for k in range(lines.shape[0]):
            idx = np.nonzero(masks[k])[0]
            if len(idx) == 0:
                continue
            # Split into contiguous runs (left and right crossings); keep runs that cross steeply (<= 3 px long).
            runs = np.split(idx, np.nonzero(np.diff(idx) > 1)[0] + 1)
            for run in runs:
                if 2 <= len(run) <= 3:
                    offsets.append(lines[k, run].sum())
        del counts
    return np.array(offsets)


def render_coverage(
    variant,
    position_km,
    look_at_km,
    resolution=160,
    fov_deg=55.0,
    spp=256,
    mesh_level=7,
    principal_point=None,
    radii=None,
):
    pos = np.asarray(position_km, dtype=float)
    sun = pos / np.linalg.norm(pos)
    overrides = {
        "scene": {
            "albedo_map": "none",
            "reflectance_spectrum": "flat",
            "albedo": 0.5,
            "photometry": FlatDisk.name,
            "sun_direction": sun.tolist(),
            "sun_distance_au": 1.0,
            "mesh_level": mesh_level,
        },
        "camera": {
            "orbit": None,
            "position_km": pos.tolist(),
            "look_at_km": list(look_at_km),
            "resolution_px": [resolution, resolution],
            "sensor_size_mm": [10.0, 10.0],
            "fov_deg": fov_deg,
            "spectral_response": "flat:500:600",
        },
        "render": {"variant": variant, "spp": spp, "seed": 3},
    }
    if principal_point is not None:
        overrides["camera"]["principal_point_px"] = list(principal_point)
    if radii is not None:
        overrides["scene"]["radii_km"] = list(radii)
    cfg, setup = setup_from(overrides)
    result = setup.render()
    e_band = float(np.sum(setup.inputs.response * solar_irradiance_1au()))  # W m^-2 at 1 au, 1 nm bins
    full = 0.5 * e_band / np.pi  # A E_band / pi
    return result.radiance_w_per_m2_sr / full, result.labels


CASES = {
    # name: (position_km, look_at_km)
    "60000km": ([60000.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
    "20000km_oblique": ([12000.0, -9000.0, 12000.0], [0.0, 0.0, 0.0]),
    "4000km_limb": ([4000.0, 0.0, 0.0], [2300.0, 0.0, 1800.0]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_rendered_limb_matches_label_conic(fast_variant, case):
    pos, target = CASES[case]
    res = 320 if case == "60000km" else 160
    fov = 12.0 if case == "60000km" else 55.0
    cov, lab = render_coverage(fast_variant, pos, target, resolution=res, fov_deg=fov)
    expected, near = conic_coverage(lab.conic, cov.shape)
    off = limb_offsets(cov, expected, near)
    assert len(off) > 50
    print(f"{case}: {len(off)} limb points, mean {off.mean():+.4f} px, RMS {np.sqrt(np.mean(off**2)):.4f} px")
    assert abs(off.mean()) < LIMB_BIAS_PX, f"mean limb offset {off.mean():.4f} px"
    assert np.sqrt(np.mean(off**2)) < LIMB_RMS_PX, f"RMS limb offset {np.sqrt(np.mean(off**2)):.4f} px"
    # Away from the limb the disk is exactly covered (or empty).
    far = ~near
    assert np.max(np.abs(cov[far] - expected[far])) < 5e-3


def test_principal_point_offset_moves_the_image(fast_variant):
    cov, lab = render_coverage(
        fast_variant, [20000.0, 0.0, 0.0], [0.0, 0.0, 0.0], resolution=128, principal_point=(70.25, 50.0), spp=64
    )
    assert (lab.center_x_px, lab.center_y_px) == pytest.approx((70.25, 50.0), abs=1e-9)
    expected, near = conic_coverage(lab.conic, cov.shape)
    off = limb_offsets(cov, expected, near)
    assert abs(off.mean()) < 0.05 and np.sqrt(np.mean(off**2)) < 0.1


def test_image_orientation_up_is_top_and_east_is_consistent(fast_variant):
    # Camera on +x looking at Mars with inertial +z up; put the Sun towards +y: the lit half must be the
    # image's left or right consistently with +x_cam = y_cam x z_cam.
    pos = np.array([20000.0, 0.0, 0.0])
    overrides = {
        "scene": {
            "albedo_map": "none",
            "sun_direction": [0.0, 1.0, 0.0],
            "sun_distance_au": 1.5,
            "photometry": "lambert",
        },
        "camera": {"orbit": None, "position_km": pos.tolist(), "resolution_px": [64, 64]},
        "render": {"variant": fast_variant, "spp": 16},
    }
    _, setup = setup_from(overrides)
    img = setup.render().radiance_w_per_m2_sr
    s_cam = setup.pose.dcm_cn @ [0.0, 1.0, 0.0]
    left, right = img[:, :32].sum(), img[:, 32:].sum()
    assert (right > 10 * left) == (s_cam[0] > 0)
    # The Sun towards +z inertial lights the top half (camera.up is +z, which appears at the top).
    overrides["scene"]["sun_direction"] = [0.0, 0.2, 1.0]
    _, setup = setup_from(overrides)
    img = setup.render().radiance_w_per_m2_sr
    assert img[:32].sum() > 10 * img[32:].sum()


def test_scalar_variant_renders_the_same_limb(variant):
    if variant == "llvm_ad_spectral":
        pytest.skip("covered at full size above")
    cov, lab = render_coverage(variant, [20000.0, 0.0, 0.0], [0.0, 0.0, 0.0], resolution=48, spp=16, mesh_level=5)
    expected, near = conic_coverage(lab.conic, cov.shape)
    off = limb_offsets(cov, expected, near)
    # Level 5 edges (~2.4 deg) sit up to 0.75 km inside: under 0.02 px at this scale; noise dominates at 16 spp.
    assert abs(off.mean()) < 0.05
