"""Truth labels against analytic geometry and Basilisk's CAD definition."""

import numpy as np
import pytest

from marsopnav.renderer.camera import Intrinsics, Pose
from marsopnav.renderer.labels import compute_labels, limb_points_body
from marsopnav.scenes.constants import MARS_RADII_KM
from marsopnav.scenes.frames import dcm_from_mrp, dcm_look_at

PAPER = Intrinsics.from_fov((512, 512), (10.0, 10.0), 55.0)


def basilisk_cad(r_n, dcm_cn, pitch_mm=10.0 / 512, fov_deg=55.0, size_px=512, radius_km=3396.19):
    """Basilisk's CNN truth, written out from REFERENCE section 2 independently of the project code."""
    f_mm = (size_px * pitch_mm / 2) / np.tan(np.radians(fov_deg) / 2)
    rc = dcm_cn @ (-np.asarray(r_n))
    x = f_mm / pitch_mm * rc[0] / rc[2] + (size_px - 1) / 2
    y = f_mm / pitch_mm * rc[1] / rc[2] + (size_px - 1) / 2
    radius = f_mm * np.tan(np.arcsin(radius_km / np.linalg.norm(r_n))) / pitch_mm
    return x, y, radius


@pytest.mark.parametrize("seed", range(4))
def test_cad_circle_is_basilisks(seed):
    rng = np.random.default_rng(seed)
    r = rng.normal(size=3)
    r *= rng.uniform(5000, 50000) / np.linalg.norm(r)
    dcm = dcm_from_mrp(rng.uniform(-0.02, 0.02, 3)) @ dcm_look_at(r, np.zeros(3), [0, 0, 1])
    lab = compute_labels(PAPER, Pose(r, dcm), np.eye(3), [1, 0, 0], 1.5)
    x, y, rad = basilisk_cad(r, dcm)
    assert (lab.center_x_px, lab.center_y_px, lab.radius_px) == pytest.approx((x, y, rad), abs=1e-9)


def test_sphere_on_axis_conic_is_the_cad_circle():
    radii = (3396.19,) * 3
    r = np.array([0.0, 0.0, -20000.0])
    lab = compute_labels(PAPER, Pose(r, dcm_look_at(r, np.zeros(3), [0, 1, 0])), np.eye(3), [0, 1, 0], 1.5, radii)
    assert lab.ellipse.semi_major_px == pytest.approx(lab.radius_px, rel=1e-12)
    assert lab.ellipse.semi_minor_px == pytest.approx(lab.radius_px, rel=1e-12)
    assert (lab.ellipse.center_x_px, lab.ellipse.center_y_px) == pytest.approx((255.5, 255.5), abs=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_conic_points_are_tangent_to_the_ellipsoid(seed):
    rng = np.random.default_rng(10 + seed)
    r = rng.normal(size=3)
    r *= rng.uniform(4500, 30000) / np.linalg.norm(r)
    dcm = dcm_from_mrp(rng.uniform(-0.05, 0.05, 3)) @ dcm_look_at(r, np.zeros(3), [0, 0, 1])
    q = rng.normal(size=4)
    from marsopnav.scenes.frames import dcm_from_quaternion

    dcm_bn = dcm_from_quaternion(q)
    lab = compute_labels(PAPER, Pose(r, dcm), dcm_bn, [1, 0, 0], 1.5)
    # The projected 3-D limb points lie on the label conic, and their rays graze the ellipsoid.
    limb_b = limb_points_body(dcm_bn @ r, MARS_RADII_KM, n=64)
    cam = (limb_b - dcm_bn @ r) @ (dcm @ dcm_bn.T).T
    cam = cam[cam[:, 2] > 0]
    xy = PAPER.project(cam)
    u = np.column_stack([xy, np.ones(len(xy))])
    residual = np.einsum("ij,jk,ik->i", u, lab.conic, u)
    grad = 2 * (u @ lab.conic)[:, :2]
    assert np.max(np.abs(residual) / np.linalg.norm(grad, axis=1)) < 1e-6  # distance to the conic, px
    # Every conic point's ray touches the ellipsoid once (zero discriminant, scaled).
    a = np.diag(1 / np.asarray(MARS_RADII_KM) ** 2)
    p_b = dcm_bn @ r
    d_b = cam @ (dcm @ dcm_bn.T)
    disc = (d_b @ a @ p_b) ** 2 - np.einsum("ij,jk,ik->i", d_b, a, d_b) * (p_b @ a @ p_b - 1)
    assert np.max(np.abs(disc) / ((d_b @ a @ p_b) ** 2)) < 1e-9


def test_shadow_phase_and_visibility_flags():
    sun = np.array([1.0, 0.0, 0.0])
    behind = np.array([-20000.0, 0.0, 0.0])
    lab = compute_labels(PAPER, Pose(behind, dcm_look_at(behind, np.zeros(3), [0, 0, 1])), np.eye(3), sun, 1.5)
    assert lab.in_shadow and not lab.lit_disk_visible and not lab.valid
    assert lab.phase_deg == pytest.approx(180.0)
    front = np.array([20000.0, 0.0, 0.0])
    lab = compute_labels(PAPER, Pose(front, dcm_look_at(front, np.zeros(3), [0, 0, 1])), np.eye(3), sun, 1.5)
    assert lab.phase_deg == pytest.approx(0.0) and lab.lit_limb_fraction == pytest.approx(1.0)
    assert lab.disk_in_frame == "full" and lab.valid
    side = np.array([0.0, 20000.0, 0.0])
    lab = compute_labels(PAPER, Pose(side, dcm_look_at(side, np.zeros(3), [0, 0, 1])), np.eye(3), sun, 1.5)
    assert lab.phase_deg == pytest.approx(90.0) and lab.lit_limb_fraction == pytest.approx(0.5, abs=0.01)
    # Near the shadow cylinder's edge but outside it, a sliver is lit and visible.
    grazing = np.array([-20000.0, 3500.0, 0.0])
    lab = compute_labels(PAPER, Pose(grazing, dcm_look_at(grazing, np.zeros(3), [0, 0, 1])), np.eye(3), sun, 1.5)
    assert not lab.in_shadow and lab.lit_disk_visible


def test_disk_in_frame_partial_and_none():
    r = np.array([20000.0, 0.0, 0.0])
    away = dcm_look_at(r, r + [0, 0, 20000.0], [1, 0, 0])
    lab = compute_labels(PAPER, Pose(r, away), np.eye(3), [1, 0, 0], 1.5)
    assert lab.disk_in_frame == "none" and not lab.valid
    close = np.array([4000.0, 0.0, 0.0])
    lab = compute_labels(PAPER, Pose(close, dcm_look_at(close, np.zeros(3), [0, 0, 1])), np.eye(3), [1, 0, 0], 1.5)
    assert lab.disk_in_frame == "partial"  # the disk overfills the 55 deg field at 4000 km
    edge = dcm_look_at(r, [0, 12000.0, 0], [0, 0, 1])  # centre 31 deg off axis, limb 21 deg
    lab = compute_labels(PAPER, Pose(r, edge), np.eye(3), [1, 0, 0], 1.5)
    assert lab.disk_in_frame == "partial" and not lab.center_in_frame


def test_labels_of_mars_behind_the_camera_are_all_null():
    """Issue 11 item 6: looking away from Mars, the CAD circle, ellipse and conic are NaN (null in JSON and in the
    contact sheet), not the tangent cone's ghost ellipse; the geometric labels stay."""
    import json

    from marsopnav.renderer.imageio import _finite

    r = np.array([0.0, 0.0, 20000.0])
    away = dcm_look_at(r, 2 * r, [1.0, 0.0, 0.0])  # boresight along +z, Mars' centre straight behind
    lab = compute_labels(PAPER, Pose(r, away), np.eye(3), [1, 0, 0], 1.5)
    d = lab.to_dict()
    image_plane = [
        "center_x_px",
        "center_y_px",
        "radius_px",
        "ellipse_center_x_px",
        "ellipse_center_y_px",
        "ellipse_semi_major_px",
        "ellipse_semi_minor_px",
        "ellipse_angle_deg",
    ]
    assert all(np.isnan(d[k]) for k in image_plane)
    assert np.all(np.isnan(d["conic_px"]))
    assert not lab.valid and lab.disk_in_frame == "none"
    assert lab.range_km == pytest.approx(20000.0) and np.isfinite(lab.phase_deg)
    as_json = _finite(json.loads(json.dumps(d)))
    assert all(as_json[k] is None for k in image_plane) and as_json["conic_px"] == [[None] * 3] * 3
    # Turned towards Mars again, the same pose gives finite labels.
    lab = compute_labels(PAPER, Pose(r, dcm_look_at(r, np.zeros(3), [1.0, 0.0, 0.0])), np.eye(3), [1, 0, 0], 1.5)
    assert np.isfinite(lab.ellipse.semi_major_px) and np.all(np.isfinite(lab.conic))
