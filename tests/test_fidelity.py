"""The sim-to-real stage: the real frame's Bayer phase, the twin's geometry, a synthetic twin, validate --quick.

The synthetic twin renders a frame of known pose through the ``vmc`` camera preset (at half its resolution, same
field of view, to keep the test short), writes it as the camera would (an 8-bit RGGB ``.raw``), runs ``twin`` on
it and compares the recovered pose with the truth.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from marsopnav.cli import app
from marsopnav.fidelity.forward import Geometry, geometry_from_pose, pose_from_geometry
from marsopnav.fidelity.realframe import PHASES, bayer_phase, demosaic, load_frame, phase_shift
from marsopnav.renderer.sensor import bayer_mosaic

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
REAL_RAW = SHARED / "data" / "real" / "15-102_03.53.54_VMC_Img_No_33.raw"
REAL_PNG = SHARED / "data" / "real" / "15-102_03.53.54_VMC_Img_No_33_rgb.png"
EPOCH = "2015-04-12T03:53:54"
HALF = ["camera.resolution_px=[320,240]", "camera.sensor_size_mm=[3.2,2.4]"]


def _shifted_mosaic(rgb: np.ndarray, phase: str) -> np.ndarray:
    """A mosaic of ``phase``: the RGGB mosaic of an image shifted by the phase's offset, shifted back."""
    dy, dx = phase_shift(phase)
    big = np.pad(rgb, ((0, 0), (dy, 0), (dx, 0)), mode="edge")
    return bayer_mosaic(big)[dy:, dx:]


@pytest.mark.parametrize("phase", PHASES)
def test_bayer_phase_is_recovered_from_a_demosaiced_copy(phase):
    rgb = np.random.default_rng(3).uniform(10, 200, (3, 24, 32)).astype(np.float32)
    mosaic = _shifted_mosaic(rgb, phase)
    found, scores = bayer_phase(mosaic, demosaic(mosaic, phase))
    assert found == phase
    assert scores[phase] == 0.0
    assert min(v for k, v in scores.items() if k != phase) > 1.0


@pytest.mark.skipif(not REAL_RAW.exists(), reason="../shared/data/real absent")
def test_real_vmc_frame_is_rggb_and_reads_through_the_renderer_path():
    raw = load_frame(REAL_RAW, 640, 480)
    png = load_frame(REAL_PNG, 640, 480)
    phase, scores = bayer_phase(raw.mosaic_dn, png.rgb_dn)
    # ESA's demosaiced PNG keeps every measured sample: exactly 0 DN at the true phase, ~3 DN at the others.
    assert phase == "rggb" and scores["rggb"] == 0.0 and min(scores["grbg"], scores["gbrg"], scores["bggr"]) > 2.0
    # The renderer's bilinear demosaic agrees with ESA's to within a DN on average.
    assert np.abs(raw.rgb_dn - png.rgb_dn).mean() < 1.0


def test_geometry_and_pose_are_inverse():
    sun = np.array([0.3, -0.8, 0.52])
    sun /= np.linalg.norm(sun)
    g = Geometry((700.0, -60.0, 12400.0), 59.5, 88.0, 104.0)
    pose = pose_from_geometry(g, sun)
    back = geometry_from_pose(pose, sun)
    assert np.allclose(back.vector(), g.vector(), atol=1e-6)
    assert np.allclose(pose.dcm_cn @ pose.dcm_cn.T, np.eye(3), atol=1e-12)
    # The pose puts Mars' centre where the geometry says and the Sun at the stated phase.
    assert np.allclose(-pose.dcm_cn @ pose.position_km, g.r_cam_km, atol=1e-6)
    c_n = pose.position_km / np.linalg.norm(pose.position_km)
    assert np.degrees(np.arccos(c_n @ sun)) == pytest.approx(59.5, abs=1e-9)


def _render_synthetic(tmp_path: Path, geom: Geometry) -> tuple[Path, dict]:
    from marsopnav.fidelity.report import twin_tables
    from marsopnav.renderer.config_schema import RenderImageConfig
    from marsopnav.renderer.setup import build_setup
    from marsopnav.scenes.shape import planetocentric_lonlat_deg

    setup0 = build_setup(RenderImageConfig.model_validate(twin_tables("vmc", EPOCH, HALF)))
    pose = pose_from_geometry(geom, setup0.sun_direction_inertial)
    cfg = RenderImageConfig.model_validate(twin_tables("vmc", EPOCH, HALF, pose, spp=16, seed=5))
    setup = build_setup(cfg)
    result = setup.render()
    shot = setup.capture(result, np.random.default_rng(1))
    raw = tmp_path / "synthetic.raw"
    np.asarray(shot.image, dtype=np.uint8).tofile(raw)
    lon, lat = planetocentric_lonlat_deg(setup.dcm_bn @ pose.position_km)
    lab = result.labels
    return raw, {
        "lon": float(lon),
        "lat": float(lat),
        "range_km": float(np.linalg.norm(pose.position_km)),
        "circle": (lab.center_x_px, lab.center_y_px, lab.radius_px),
    }


def test_synthetic_twin_recovers_the_pose(tmp_path):
    """A frame like the real one (half size): Mars cut by the bottom edge, phase 60 deg, south polar cap in view."""
    geom = Geometry((370.0, -30.0, 12500.0), 60.0, 80.0, 105.0)
    raw, truth = _render_synthetic(tmp_path, geom)
    out = tmp_path / "twin"
    res = CliRunner().invoke(
        app,
        [
            "twin",
            str(raw),
            "--camera",
            "vmc",
            "--epoch",
            EPOCH,
            "--out",
            str(out),
            "--spp",
            "8",
            *sum((["--set", s] for s in HALF), []),
        ],
    )
    assert res.exit_code == 0, res.output
    import json

    rec = json.loads((out / "twin.json").read_text())
    for name in (
        "twin.png",
        "real.png",
        "side_by_side.png",
        "difference.png",
        "edge_spread.png",
        "sun_line.png",
        "colour.png",
        "background.png",
        "albedo_detail.png",
    ):
        assert (out / name).is_file(), name
    p = rec["pose"]
    # Tolerances: the limb gives the range to about 0.5 % at this size (a 0.3 px radius error of ~120 px); the
    # terminator gives the phase to about a degree; the map places the sub-spacecraft point to a few degrees
    # (one band-pass feature is ~5 deg of longitude at half resolution).
    assert p["range_km"] == pytest.approx(truth["range_km"], rel=0.01)
    assert p["phase_deg"] == pytest.approx(60.0, abs=1.5)
    assert p["sub_spacecraft_lat_deg"] == pytest.approx(truth["lat"], abs=4.0)
    dlon = (p["sub_spacecraft_lon_deg"] - truth["lon"] + 180.0) % 360.0 - 180.0
    assert abs(dlon) < 5.0
    c = rec["methods"]["limb"]
    assert c["center_x_px"] == pytest.approx(truth["circle"][0], abs=1.0)
    assert c["center_y_px"] == pytest.approx(truth["circle"][1], abs=1.0)
    assert c["radius_px"] == pytest.approx(truth["circle"][2], rel=0.01)
    assert set(rec["limb_circle_px"]) >= {"center_x_px", "center_y_px", "radius_px"}
    assert rec["lit_region_iou"] > 0.95


def test_twin_rejects_bad_input(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["twin", str(tmp_path / "none.raw"), "--epoch", EPOCH, "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "no such file" in res.output
    short = tmp_path / "short.raw"
    short.write_bytes(b"\0" * 100)
    res = runner.invoke(app, ["twin", str(short), "--epoch", EPOCH, "--out", str(tmp_path / "o")])
    assert res.exit_code == 1 and "640 x 480" in res.output
    res = runner.invoke(
        app, ["twin", str(short), "--camera", "cmos-space", "--epoch", EPOCH, "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2 and "no camera table" in res.output
    res = runner.invoke(app, ["twin", str(short), "--epoch", "yesterday", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2


def test_validate_quick_writes_a_report(tmp_path):
    res = CliRunner().invoke(app, ["validate", "--quick", "--out", str(tmp_path)])
    text = (tmp_path / "report.md").read_text()
    assert "| radiometry |" in text and "| emva_vmc |" in text and "| twin |" in text
    assert res.exit_code == (1 if "**FAIL**" in text else 0), res.output
    assert "**FAIL**" not in text, text


def test_sim2real_job_uses_the_vmc_camera():
    from marsopnav.datasets.jobspec import load_job
    from marsopnav.fidelity.presets import camera_preset

    spec = load_job("vmc-sim2real", [])
    vmc = camera_preset("vmc")
    assert spec.base["camera"] == vmc["camera"]
    assert spec.base["optics"] == vmc["optics"]
    assert spec.base["sensor"] == {"preset": "vmc"}
    assert spec.base["scene"]["epoch_utc"] == EPOCH


def test_emva_of_the_8_bit_vmc_sensor_measures_its_gain():
    """VMC's dark signal (~2 e-/s, 0.03 DN per 1 s) is below its 8-bit ADC's step: the EMVA characterisation
    still recovers the gain and reports the dark doubling as NaN instead of failing on log2(0)."""
    import math

    from marsopnav.renderer import emva
    from marsopnav.renderer.sensor import load_preset, sensor_params_from_dict

    params = sensor_params_from_dict(load_preset("vmc"))
    r = emva.characterize(params, np.random.default_rng(0), shape=(48, 48), n_exposures=20, n_fine=0, n_stack=8)
    assert r.gain_e_per_dn == pytest.approx(params.gain_e_per_dn, rel=0.06)
    assert math.isnan(emva.dark_doubling_c(0.0, 0.0, 5.0, 10.0))
    assert emva.dark_doubling_c(100.0, 20.0, 400.0, 34.0) == pytest.approx(7.0)


def test_methods_on_held_out_renders(tmp_path):
    """Two small vmc-sim2real renders: the limb method finds their CAD circle to a pixel, and every method is
    summarised (or its failure named)."""
    from marsopnav.fidelity.heldout import methods_on_renders

    out = tmp_path / "ds"
    sets = [
        "job.episodes=1",
        "job.images_per_episode=2",
        "job.shard_size=2",
        "job.row_group_size=2",
        "camera.resolution_px=[160,120]",
        "camera.sensor_size_mm=[1.6,1.2]",
        "render.spp=4",
        'render.method="mitsuba"',
        "job.attitude.off_pointing_mrp=0.0",
    ]
    res = CliRunner().invoke(
        app,
        ["render", "vmc-sim2real", "--out", str(out), "--workers", "1", "-q", *sum((["--set", s] for s in sets), [])],
    )
    assert res.exit_code == 0, res.output
    rec = methods_on_renders(out)
    assert rec["frames_used"] >= 1
    s = rec["summary"]
    assert set(s) >= {"hough_basilisk", "hough_tuned", "limb", "cnn"}
    assert s["limb"]["n"] == rec["frames_used"]
    # 160 px wide, PSF sigma 2.5 px, 4 spp, 8-bit: the horizon fit finds the CAD centre to about half a pixel.
    assert s["limb"]["center_error_px_median"] < 1.0
    assert s["limb"]["radius_error_px_median_abs"] < 1.0
