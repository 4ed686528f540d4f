"""The joint camera fit's pieces (fidelity/camera_fit.py): its cost is issue 14's targets, each normalised by its
tolerance, and its fitted values are valid render keys of the camera preset."""

from __future__ import annotations

import numpy as np
import pytest

from marsopnav.fidelity.camera_fit import CameraFitOptions, CameraProperties, cost_terms, frame_targets
from marsopnav.fidelity.report import twin_tables
from marsopnav.renderer.config_schema import RenderImageConfig
from marsopnav.scenes.errors import UserInputError


def _numbers(scale_rings=1.0, edge=7.7, shift=0.0, lit_rows=200):
    prof = np.linspace(0.0, 1.0, 201) + shift
    lit = np.zeros((300, 10), bool)
    lit[:lit_rows] = True
    return {
        "edge_width_px": edge,
        "sun_profile": prof,
        "rings": {k: v * scale_rings for k, v in (("5-10", 0.05), ("80-inf", 0.033))},
        "detail_rms": 0.025,
        "lit": lit,
    }


def test_cost_terms_are_the_targets_misses_over_their_tolerances():
    real = _numbers()
    assert all(v == pytest.approx(0.0, abs=1e-12) for v in cost_terms(real, _numbers()).values())
    # A ring 20 % bright, a limb 20 % wide, a Sun line 0.03 off everywhere, an IoU of 0.98: each term is 1.
    t = cost_terms(real, _numbers(scale_rings=1.2, edge=7.7 * 1.2, shift=0.03, lit_rows=196))
    assert t["halo_5-10"] == pytest.approx(1.0) and t["halo_80-inf"] == pytest.approx(1.0)
    assert t["edge_width"] == pytest.approx(1.0)
    assert t["sun_line_shape"] == pytest.approx(1.0)
    assert t["lit_iou"] == pytest.approx(1.0)
    assert t["detail"] == pytest.approx(0.0, abs=1e-12)


def test_fitted_properties_are_render_keys_of_the_preset():
    props = CameraProperties(1.2, 2.9, 0.26, 0.07, 0.35, (0.49, 1.0, 2.26))
    cfg = RenderImageConfig.model_validate(twin_tables("vmc", "2015-04-12T03:53:54", props.overrides()))
    assert cfg.optics.veiling_glare == pytest.approx(0.07) and cfg.optics.halo_fraction == pytest.approx(0.26)
    assert cfg.scene.albedo_map_contrast == pytest.approx(0.35)
    sensor = cfg.sensor.build(pixel_pitch_um=None)
    assert sensor.response_gamma == pytest.approx(1.2) and sensor.white_balance_rgb[2] == pytest.approx(2.26)
    with pytest.raises(UserInputError, match="contrast_grid"):
        CameraFitOptions(contrast_grid=(5.0,))
    with pytest.raises(UserInputError, match="rerun marsopnav twin"):
        frame_targets({"image": __file__, "limb_circle_px": {}}, 0.0)


def test_haze_scene_strings_are_render_keys():
    from marsopnav.fidelity.camera_fit import haze_scene
    from marsopnav.scenes.phase_curve import MARS_HAPKE_UNDER_HAZE

    sets = haze_scene(0.05, MARS_HAPKE_UNDER_HAZE, 0.66)
    cfg = RenderImageConfig.model_validate(twin_tables("vmc", "2015-04-12T03:53:54", sets))
    assert cfg.scene.atmosphere.optical_depth == pytest.approx(0.05)
    assert cfg.scene.atmosphere.model == "single-scatter"
    assert cfg.scene.photometry.build() == MARS_HAPKE_UNDER_HAZE
    assert cfg.scene.albedo == pytest.approx(0.66)
    assert haze_scene(0.0) == []


def test_haze_fit_refines_the_depth_and_rejects_bad_depths_and_records():
    from marsopnav.fidelity.camera_fit import _parabola_vertex, check_optical_depths, fit_haze

    pts = [(t, 2.0 + 40.0 * (t - 0.03) ** 2) for t in (0.0, 0.02, 0.05, 0.1)]
    assert _parabola_vertex(pts) == pytest.approx(0.03, abs=1e-9)
    assert _parabola_vertex([(0.0, 1.0), (0.02, 2.0), (0.05, 3.0)]) is None  # no minimum inside the grid
    assert check_optical_depths([0.05, 0, 10]) == [0.0, 0.05, 10.0]
    for bad in ([-0.1], [float("nan")], [float("inf")], [20.0], []):
        with pytest.raises(UserInputError, match="each finite and within 0-10"):
            check_optical_depths(bad)
    with pytest.raises(UserInputError, match="lacks frame_shape_px"):  # before any fit or render
        fit_haze({}, [0.0])


def _twin_json(tmp_path, **change):
    """A twin record with every key the fits need (its image a stand-in file), ``change`` applied."""
    import json

    image = tmp_path / "frame.raw"
    image.write_bytes(b"\0")
    record = {
        "frame_shape_px": [480, 640],
        "limb_angles_rad": [0.0, 1.0],
        "limb_circle_px": {"center_x_px": 320.0, "center_y_px": 240.0, "radius_px": 100.0, "rms_px": 0.1},
        "pose": {"position_km": [1.0, 0.0, 0.0], "dcm_cn": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]},
        "epoch_utc": "2015-04-12T03:53:54",
        "image": str(image),
        "sun_direction_cam": [1.0, 0.0, 0.0],
    }
    record.update(change)
    path = tmp_path / "twin.json"
    path.write_text(json.dumps(record))
    return path


def test_fit_haze_rejects_bad_input_up_front(tmp_path):
    """Each bad input exits 2 with a message naming the file, key or value, before any fit or render."""
    from typer.testing import CliRunner

    from marsopnav.cli import app

    def run(twin, *extra):
        return CliRunner().invoke(app, ["fit-haze", str(twin), "--out", str(tmp_path / "fit.json"), *extra])

    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{not json")
    res = run(bad_json)
    assert res.exit_code == 2 and "not JSON" in res.output and "bad.json" in res.output, res.output
    empty = tmp_path / "empty.json"
    empty.write_text("{}")
    res = run(empty)
    assert res.exit_code == 2 and "lacks" in res.output and "epoch_utc" in res.output, res.output
    res = run(_twin_json(tmp_path, epoch_utc=3))
    assert res.exit_code == 2 and "epoch_utc = 3" in res.output, res.output
    res = run(_twin_json(tmp_path, image=str(tmp_path / "gone.raw")))
    assert res.exit_code == 2 and "gone.raw" in res.output, res.output
    good = _twin_json(tmp_path)
    for depths in ("nan", "inf", "20", "-0.1", "0,x"):
        res = run(good, "--depths", depths)
        assert res.exit_code == 2 and "--depths" in res.output, (depths, res.output)
    res = run(good, "--roughness", "60")
    assert res.exit_code == 2 and "--roughness" in res.output, res.output
    assert not (tmp_path / "fit.json").exists()
