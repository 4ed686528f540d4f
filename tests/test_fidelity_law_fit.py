"""The relit-render model of fidelity/law_fit.py: its sub-pixel geometry is the fast forward model's, relighting by
the render's own law changes nothing, and a second law changes each pixel by its reflectance ratio."""

import numpy as np
import pytest

from marsopnav.fidelity.forward import Geometry, Surface, pose_from_geometry, reflectance_image
from marsopnav.fidelity.law_fit import CHECK_PHASES_DEG, RelitTwin, pixel_geometry, rendered_minus_numpy
from marsopnav.renderer.camera import Intrinsics
from marsopnav.scenes.constants import MARS_RADII_KM
from marsopnav.scenes.errors import UserInputError
from marsopnav.scenes.photometry import Hapke, Lambert

SIZE = 64
INTR = Intrinsics(SIZE, SIZE, 90.0, 90.0, (SIZE - 1) / 2, (SIZE - 1) / 2, 0.01)
SUN = np.array([1.0, 0.0, 0.0])


def _surface(law):
    return Surface(law, 0.6, None, MARS_RADII_KM, np.eye(3), SUN)


def _pose():
    return pose_from_geometry(Geometry((0.0, 0.0, 12500.0), 60.0, 0.0, 30.0), SUN)


def test_pixel_geometry_reflectance_is_the_forward_models():
    law = Hapke()
    geom = pixel_geometry(INTR, _pose(), _surface(law), supersample=2)
    ours = geom.reflectance(law, 0.6)
    theirs = reflectance_image(INTR, _pose(), _surface(law), supersample=2)
    assert ours.sum() > 0
    np.testing.assert_allclose(ours, theirs, rtol=1e-9, atol=1e-12)
    # The local phase is each sub-pixel's own (it varies over the lit disk), about the pose's 60 deg.
    g = np.degrees(np.arccos(geom.cos_g))
    assert 45 < g.min() < 60 < g.max() < 80


def test_relit_frame_is_the_render_for_its_own_law_and_scales_by_the_ratio_for_another():
    law0, law1 = Hapke(), Lambert()
    geom = pixel_geometry(INTR, _pose(), _surface(law0), supersample=1)
    rng = np.random.default_rng(0)
    e0 = rng.uniform(1.0, 2.0, (SIZE, SIZE, 3))
    relit = RelitTwin(e0, geom, law0, 0.6)
    np.testing.assert_allclose(relit.frame(law0, 0.6), e0)
    r0, r1 = geom.reflectance(law0, 0.6), geom.reflectance(law1, 0.3)
    on = r0 > 0
    out = relit.frame(law1, 0.3)
    np.testing.assert_allclose(out[on], e0[on] * (r1[on] / r0[on])[:, None])
    np.testing.assert_array_equal(out[~on], e0[~on])  # sky and night side: the render's own light kept
    # Lambert is flatter than Hapke towards the limb at 60 deg phase: the ratio is not one number.
    assert np.ptp(r1[on] / r0[on]) > 0.1


def test_rendered_minus_numpy_needs_the_checks_phases():
    with pytest.raises(UserInputError, match="11 values"):
        rendered_minus_numpy([0.0, 0.1], Hapke(), 0.6, None)
    offset = rendered_minus_numpy(np.zeros(len(CHECK_PHASES_DEG)), Hapke(), 0.66, None)
    assert offset.shape == (len(CHECK_PHASES_DEG),) and np.all(np.isfinite(offset))


def test_fit_law_rejects_bad_input_up_front(tmp_path):
    """A missing report, a report without the rendered phase-curve check, or an unknown parameter exits 2 naming
    it, before any render."""
    import json

    from test_twin_camera_fit import _twin_json
    from typer.testing import CliRunner

    from marsopnav.cli import app

    twin = _twin_json(tmp_path)
    report = tmp_path / "report.json"

    def run(*extra):
        return CliRunner().invoke(app, ["fit-law", str(twin), "--out", str(tmp_path / "fit.json"), *extra])

    res = run("--report", str(report))
    assert res.exit_code == 2 and "report.json" in res.output and "no such file" in res.output, res.output
    report.write_text(json.dumps({"checks": [{"name": "phase_curve", "details": {}}]}))
    res = run("--report", str(report))
    assert res.exit_code == 2 and "phase_curve_real_frame_scene" in res.output, res.output
    from marsopnav.fidelity.validate import REAL_FRAME_SCENE

    zeros = [0.0] * len(CHECK_PHASES_DEG)
    check = {
        "name": "phase_curve_real_frame_scene",
        "details": {"residual_mag": zeros, "scene_sets": list(REAL_FRAME_SCENE)},
    }
    # Malformed contents: exit 2 naming the key, before any render (no traceback, no NaN fit).
    # Malformed contents (NaN as json.dumps writes it): exit 2 naming the key, before any render.
    bad = [
        (None, "details: expected a table"),
        ({"scene_sets": list(REAL_FRAME_SCENE)}, "no residual_mag"),
        ({"residual_mag": zeros[:-1]}, "details.residual_mag"),
        ({"residual_mag": [*zeros[:-1], None]}, "details.residual_mag"),
        ({"residual_mag": [*zeros[:-1], "0.1"]}, "details.residual_mag"),
        ({"residual_mag": [*zeros[:-1], float("nan")]}, "details.residual_mag"),
        ({"residual_mag": zeros, "phase_deg": [*CHECK_PHASES_DEG[:-1], None]}, "details.phase_deg"),
    ]
    for details, named in bad:
        report.write_text(json.dumps({"checks": [{**check, "details": details}]}))
        res = run("--report", str(report))
        assert res.exit_code == 2 and named in res.output and "Traceback" not in res.output, (details, res.output)
    report.write_text(json.dumps({"checks": [check]}))
    for free in (("--free", "b,b"), ("--camera-free", "halo_fraction,halo_fraction")):
        res = run("--report", str(report), *free)
        assert res.exit_code == 2 and "named twice" in res.output, res.output
    res = run("--report", str(report), "--free", "b,w")
    assert res.exit_code == 2 and "'w'" in res.output, res.output
    res = run("--report", str(report), "--camera-free", "exposure")
    assert res.exit_code == 2 and "exposure" in res.output, res.output
    assert not (tmp_path / "fit.json").exists()


def test_surrogate_of_the_render_law_is_the_rendered_check_and_the_map_free_curve_is_held_apart():
    """For the law the check rendered, the surrogate gives back the rendered rms exactly (the offset is its own
    rendered-minus-NumPy residual), while the map-free NumPy curve stays the law's own; the hinge charges only the
    excess over each limit."""
    from marsopnav.fidelity.law_fit import hinge_penalty, mallama_numpy_and_surrogate

    law, w = Hapke(), 0.66
    rendered = np.linspace(-0.02, -0.15, len(CHECK_PHASES_DEG))  # a map that brightens the crescent
    offset = rendered_minus_numpy(rendered, law, w, None)
    numpy_rms, surrogate_rms = mallama_numpy_and_surrogate(law, w, None, offset)
    a = np.asarray(CHECK_PHASES_DEG)
    expected = (np.sqrt(np.mean(rendered[a <= 50] ** 2)), np.sqrt(np.mean(rendered[a > 50] ** 2)))
    np.testing.assert_allclose(surrogate_rms, expected, rtol=1e-12)
    assert abs(numpy_rms[1] - surrogate_rms[1]) > 0.01  # the offset is not in the map-free curve
    assert hinge_penalty((0.04, 0.09), (0.05, 0.08)) == pytest.approx(100.0)
    assert hinge_penalty((0.05, 0.08), (0.05, 0.08)) == 0.0


def test_fit_law_refuses_a_report_rendered_with_another_scene(tmp_path):
    """A report whose rendered check used another law than the scene fit-law starts from (e.g. the pre-6281c54
    law, recorded only in the check's target) exits 2 naming --report and both laws, before any render; --set to
    the report's law makes the scenes agree."""
    import json

    from test_twin_camera_fit import _twin_json
    from typer.testing import CliRunner

    from marsopnav.cli import app
    from marsopnav.fidelity.law_fit import report_scene_sets
    from marsopnav.fidelity.validate import REAL_FRAME_SCENE

    old_law = 'scene.photometry={law="hapke", b=0.2, c=0.1, roughness_deg=32.0, b0=0.8, h=0.06}'
    old_sets = [REAL_FRAME_SCENE[0], REAL_FRAME_SCENE[1], old_law, "scene.albedo=0.63116"]
    target = "rms <= 0.05 mag (0-50 deg), <= 0.08 (50-120); albedos within 5 %; scene: " + ", ".join(old_sets)
    check = {"name": "phase_curve_real_frame_scene", "target": target, "details": {}}
    assert report_scene_sets(check) == old_sets  # the target's tail, split at each scene. key
    check["details"] = {"residual_mag": [0.0] * len(CHECK_PHASES_DEG), "phase_deg": list(CHECK_PHASES_DEG)}
    twin, report = _twin_json(tmp_path), tmp_path / "report.json"
    report.write_text(json.dumps({"checks": [check]}))

    def run(*extra):
        args = ["fit-law", str(twin), "--report", str(report), "--out", str(tmp_path / "fit.json"), *extra]
        return CliRunner().invoke(app, args)

    res = run()
    out = " ".join(res.output.split())
    assert res.exit_code == 2 and "--report" in out and "another scene" in out, res.output
    assert "scene.photometry" in out and "0.1859" in out and "'b': 0.2" in out, res.output  # both laws
    assert "scene.albedo" in out and "0.63116" in out and "0.69002" in out, res.output
    # Phases other than the check's are refused too (the offset would be misaligned).
    check["target"] = "; scene: " + ", ".join(REAL_FRAME_SCENE)
    check["details"]["phase_deg"] = [float(a) + 1 for a in CHECK_PHASES_DEG]
    report.write_text(json.dumps({"checks": [check]}))
    res = run()
    assert res.exit_code == 2 and "phase_deg" in res.output, res.output
    # The report's own scene, through --set, passes the guard (and the parameter check fails next, still up front).
    check["target"] = "; scene: " + ", ".join(old_sets)
    check["details"]["phase_deg"] = list(CHECK_PHASES_DEG)
    report.write_text(json.dumps({"checks": [check]}))
    res = run("--set", old_law, "--set", "scene.albedo=0.63116", "--free", "w")
    assert res.exit_code == 2 and "'w'" in res.output and "another scene" not in res.output, res.output
    assert not (tmp_path / "fit.json").exists()


def test_map_free_hinge_is_validates_statistic_and_map_free_switches_it():
    """The hinged map-free rms is the one validate reports (phase_curve_residuals on the 2-deg grid, not the 11
    check phases), and ``map_free`` adds exactly its hinge to the penalty (dropping it changes the objective)."""
    from marsopnav.fidelity.law_fit import (
        MALLAMA_NUMPY_LIMITS_MAG,
        MALLAMA_SURROGATE_LIMITS_MAG,
        hinge_penalty,
        mallama_numpy_and_surrogate,
        row_penalty,
    )
    from marsopnav.scenes.phase_curve import phase_curve_residuals

    law, w = Hapke(), 0.66
    numpy_rms, _ = mallama_numpy_and_surrogate(law, w, None, np.zeros(len(CHECK_PHASES_DEG)))
    r = phase_curve_residuals(law, w, n=32)
    np.testing.assert_allclose(numpy_rms, (r.rms_0_50_mag, r.rms_50_120_mag), rtol=1e-9)
    at_check = phase_curve_residuals(law, w, CHECK_PHASES_DEG, n=32)
    assert abs(numpy_rms[1] - at_check.rms_50_120_mag) > 1e-4  # the grids differ, so the test can tell them apart
    numpy_over, surrogate_over = (0.06, 0.08), (0.046, 0.086)
    with_map_free = row_penalty(numpy_over, surrogate_over, True)
    without = row_penalty(numpy_over, surrogate_over, False)
    assert without == pytest.approx(hinge_penalty(surrogate_over, MALLAMA_SURROGATE_LIMITS_MAG)) == pytest.approx(100)
    assert with_map_free - without == pytest.approx(hinge_penalty(numpy_over, MALLAMA_NUMPY_LIMITS_MAG))
    assert with_map_free - without == pytest.approx(100)
