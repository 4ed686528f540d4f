"""The sim-to-real stage: the real frame's Bayer phase, the twin's geometry, a synthetic twin, validate --quick.

The synthetic twin renders a frame of known pose through the ``vmc`` camera preset (at half its resolution, same
field of view, to keep the test short), writes it as the camera would (an 8-bit RGGB ``.raw``), runs ``twin`` on
it and compares the recovered pose with the truth.
"""

from __future__ import annotations

import re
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
        "halo.png",
        "albedo_detail.png",
    ):
        assert (out / name).is_file(), name
    # The twin keeps the preset's core-halo PSF and fits its core: the frame was rendered with the preset's own
    # (sigma 3.0 px), so the fitted core lands near it (the edge width's scatter at half size: ~0.3 px), and the
    # twin reproduces the frame's halo. Measured as the light above the black level (the preset's, which the twin
    # holds) in each ring, since at half size the 400 px halo lights the whole sky (a few
    # DN) and the rings' excess over the sky is a fraction of a DN: within 10 % (measured 0-4 %; a twin without
    # the halo has a tenth of it).
    psf = rec["camera_fitted"]["psf"]
    from marsopnav.fidelity.presets import camera_preset

    assert psf["kind"] == "core-halo" and psf["halo_fraction"] == camera_preset("vmc")["optics"]["halo_fraction"]
    assert psf["core_sigma_px"] == pytest.approx(3.0, abs=0.5)
    bg = rec["background"]
    from marsopnav.renderer.sensor import load_preset

    # The twin holds the preset's black level (a camera property) and measures the rings above it.
    assert rec["camera_fitted"]["black_dn"] == load_preset("vmc")["black_offset_dn"]
    for ring in ("5-10", "10-20", "20-40", "40-80"):
        real, twin = (bg[k]["halo_dn"][ring] for k in ("real", "twin"))
        assert bg["real"]["reference_dn"] == rec["camera_fitted"]["black_dn"]
        assert real > 1.0 and twin == pytest.approx(real, rel=0.1), (ring, real, twin)
    rows = {r["name"]: r for r in rec["realism"]}
    assert rows["r_over_g"]["passed"] and rows["b_over_g"]["passed"] and rows["edge_width"]["passed"]
    # The frame was captured by the preset's own sensor without a clipped site, so its twin has none either: no site
    # at the ADC's top code and none with a full well (at 20,000 e- the R sites' wells filled below the top code).
    assert rec["camera_fitted"]["twin_saturated_fraction"] == 0.0
    assert rec["camera_fitted"]["twin_well_full_sites"] == 0
    # The twin's residual over the lit disk, against the frame's own lit level (the residual scales with the
    # exposure: shot noise, the spp noise of both renders and the fitted pose's small offsets all do): measured 5.0 %
    # of the lit mean, 4.6 DN of 92 DN with auto-exposure metering the output (2.9 DN when it metered the raw R wells
    # and the frame was 1.6x darker); 7 % leaves room for the noise of the 8 spp twin.
    frame = np.fromfile(raw, np.uint8).astype(float)
    lit_mean_dn = frame[frame > 20].mean()
    assert rec["residuals"]["twin_minus_real_rms_dn_lit"] < 0.07 * lit_mean_dn, lit_mean_dn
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


def _disk(size: int = 256, radius_px: float = 80.0, supersample: int = 4):
    """A uniform disk of brightness 1 (pixel-integrated by supersampling) centred in a ``size`` square."""
    from marsopnav.fidelity.limb import Circle

    c = (size - 1) / 2
    s = (np.arange(size * supersample) + 0.5) / supersample - 0.5
    inside = np.hypot(s[None, :] - c, s[:, None] - c) <= radius_px
    img = inside.reshape(size, supersample, size, supersample).mean(axis=(1, 3))
    return img, Circle(c, c, radius_px, 0.0)


def test_twin_psf_keeps_the_presets_halo_and_fits_its_core():
    """The twin's PSF is the ``vmc`` preset's kernel at any core sigma; blurring by core and halo apart equals the
    capture's single convolution; the core sigma is recovered from an edge width with the halo held."""
    from marsopnav.fidelity import measure
    from marsopnav.fidelity.presets import camera_preset
    from marsopnav.fidelity.twin import psf_for_edge_width, twin_psf
    from marsopnav.renderer.config_schema import OpticsConfig
    from marsopnav.renderer.optics import apply_psf, core_halo_psf, gaussian_psf, veiling_glare

    oc = OpticsConfig.model_validate(camera_preset("vmc")["optics"])
    psf = twin_psf(oc, None)
    assert psf.kind == "core-halo" and psf.halo_fraction == oc.halo_fraction > 0
    ref = core_halo_psf(
        gaussian_psf(oc.psf_sigma_px),
        oc.halo_fraction,
        oc.halo_scale_px,
        oc.halo_power,
        oc.halo_profile,
        oc.halo_radius_px,
    )
    np.testing.assert_array_equal(psf.kernel(oc.psf_sigma_px), ref)
    img, circle = _disk()
    # float32 FFTs of a 0..1 image: round-off of order 1e-6. The capture applies the preset's veil after the kernel.
    assert psf.veiling_glare == oc.veiling_glare
    np.testing.assert_allclose(
        psf.blur(img, 2.5), veiling_glare(apply_psf(img, psf.kernel(2.5)), oc.veiling_glare), atol=2e-5
    )
    angles = np.radians(np.arange(0, 360, 10.0))
    target = measure.edge_spread(psf.blur(img, 2.5), circle, angles)["width_10_90_px_median"]
    # Brent's xtol is 0.02 px.
    assert psf_for_edge_width(img, circle, angles, target, psf) == pytest.approx(2.5, abs=0.05)
    # The halo's light outside the limb does not depend on the core (5 px beyond the limb the 2-3 px cores are
    # 1e-3 of the disk): the twin measures the preset's halo, whatever core the edge asks for. Its veil (a quarter
    # of the energy over a 400 px disk) lights the ring 20-40 px out to about 1 % of the disk (the frame's own
    # sky is as bright, so the light is compared, not its excess over the sky).
    light = [
        {k: v + bg["dark_dn"] for k, v in bg["halo_dn"].items() if v is not None}
        for bg in (measure.background(psf.blur(img, s), circle) for s in (2.0, 3.0))
    ]
    assert light[0]["20-40"] > 0.005 and light[1]["20-40"] == pytest.approx(light[0]["20-40"], rel=0.01)
    assert twin_psf(oc.model_copy(update={"psf": "gaussian"}), gaussian_psf(3.0)).kind == "gaussian"
    airy = oc.model_copy(update={"psf": "airy"})
    fixed = twin_psf(airy, gaussian_psf(1.0))
    assert fixed.kind == "fixed" and np.isnan(psf_for_edge_width(img, circle, angles, target, fixed))


def _record(edge=(7.78, 7.92), halo_twin=0.6, rg=(1.033, 1.031), iou=0.975, shape=0.094) -> dict:
    """A twin record's measured numbers (the real frame's, twin values as given)."""
    rings = ("5-10", "10-20", "20-40", "40-80", "80-inf")
    real = dict(zip(rings, (3.5, 2.9, 2.5, 2.1, 1.2)))
    return {
        "albedo_detail": {"band_pass_rms_real": 0.0246, "band_pass_rms_twin": 0.0247},
        "edge_spread": {"real": {"width_10_90_px_median": edge[0]}, "twin": {"width_10_90_px_median": edge[1]}},
        "background": {
            "real": {"halo_fraction": {k: v / 100 for k, v in real.items()}},
            "twin": {"halo_fraction": {**{k: v / 100 for k, v in real.items()}, "80-inf": halo_twin / 100}},
        },
        "sun_line": {
            "shape_rms_twin_minus_real": shape,
            "real": {"ratio_0p9_to_centre": 1.89, "past_terminator_m0p7": 0.018},
            "twin_hapke": {"ratio_0p9_to_centre": 1.47, "past_terminator_m0p7": 0.037},
        },
        "colour": {
            "real": {"r_over_g": 1.0, "b_over_g": 1.0, "r_over_g_sites": rg[0], "b_over_g_sites": 0.917},
            "twin": {"r_over_g": 1.0, "b_over_g": 1.0, "r_over_g_sites": rg[1], "b_over_g_sites": 0.917},
        },
        "lit_region_iou": iou,
        "method_errors": {
            "real": {"limb": {"center_error_px": 0.0, "radius_error_px": 0.0}, "cnn": {"error": "no model"}},
            "twin": {"limb": {"center_error_px": 0.02, "radius_error_px": 0.11}, "cnn": {"error": "no model"}},
        },
        "heldout": {
            "summary": {
                "limb": {"n": 20, "failures": 2, "center_error_px_median": 0.6, "radius_error_px_median_abs": 0.6}
            }
        },
    }


def test_realism_table_applies_issue_14s_targets():
    from marsopnav.fidelity.realism import methods_markdown, methods_table, realism_markdown, realism_table

    rows = {r.name: r for r in realism_table(_record())}
    assert rows["detail"].passed and rows["edge_width"].passed and rows["halo_5-10"].passed
    assert rows["r_over_g"].passed and rows["b_over_g"].passed and rows["r_over_g"].real == 1.033  # mosaic sites
    # The far halo at half the real, the Sun line's shape and IoU 0.975 miss (issue 14's last measured state).
    assert not rows["halo_80-inf"].passed and not rows["sun_line_shape"].passed and not rows["lit_iou"].passed
    assert rows["sun_line_past_terminator_m0p7"].passed is None  # reported, inside the shape rms
    # The boundaries: 20 % on the edge, 5 % on colour, factor 1.3 on detail, 0.03 on the shape, 0.98 on IoU.
    edges = {r.name: r for r in realism_table(_record(edge=(7.0, 8.45), rg=(1.0, 1.06), iou=0.98, shape=0.03))}
    assert not edges["edge_width"].passed and not edges["r_over_g"].passed
    assert edges["lit_iou"].passed and edges["sun_line_shape"].passed
    text = "\n".join(realism_markdown(list(rows.values())))
    assert "| 0.0246 | 0.0247 |" in text and "**FAIL**" in text and "(reported)" in text
    meth = {m["method"]: m for m in methods_table(_record())}
    assert meth["limb"]["heldout"]["center_error_px_median"] == 0.6 and "error" in meth["cnn"]["real"]
    lines = methods_markdown(list(meth.values()))
    assert any(line.startswith("| limb | 0.00 / +0.00 | 0.02 / +0.11 | 0.60 / 0.60 (20, 2)") for line in lines)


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


def test_sim2real_job_uses_the_twin_scene():
    """The job renders the real frame's twin scene: REAL_FRAME_SCENE (built from the job's own [scene] table, the
    one place the values are written) parses back through --set to the same scene, and another haze changes it (so
    the comparison can fail)."""
    from marsopnav.datasets.jobspec import load_job
    from marsopnav.fidelity.validate import REAL_FRAME_SCENE

    scene = load_job("vmc-sim2real", []).base["scene"]
    assert load_job("vmc-sim2real", list(REAL_FRAME_SCENE)).base["scene"] == scene
    thicker = 'scene.atmosphere={optical_depth=0.02, model="single-scatter"}'
    assert load_job("vmc-sim2real", [thicker]).base["scene"] != scene


def test_emva_of_the_8_bit_vmc_sensor_measures_its_gain():
    """VMC's dark signal (~2 e-/s, 0.03 DN per 1 s) is below its 8-bit ADC's step: the EMVA characterisation
    still recovers the gain and reports the dark doubling as NaN instead of failing on log2(0)."""
    import dataclasses
    import math

    from marsopnav.renderer import emva
    from marsopnav.renderer.sensor import load_preset, sensor_params_from_dict

    # EMVA 1288 "Linear" characterises the detector before vmc's fitted response curve (as validate does).
    params = dataclasses.replace(sensor_params_from_dict(load_preset("vmc")), response_gamma=1.0)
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
    # 160 px wide, PSF sigma 2.5 px, 4 spp, 8-bit: the horizon fit finds the CAD centre to about half a pixel; the
    # radius to about a pixel with vmc's fitted response curve and veil (measured 1.04 px; 0.5-0.9 px with the
    # earlier linear preset).
    assert s["limb"]["center_error_px_median"] < 1.0
    assert s["limb"]["radius_error_px_median_abs"] < 1.5


def test_real_frame_scene_is_the_fitted_haze_and_the_surface_fitted_under_it():
    """The twin's scene is the single-scatter haze and a Hapke law under it (fit-law's fit to the frame, started from
    MARS_SURFACE_UNDER_HAZE's row at that depth and moved from it), with the V albedo that law needs under the haze."""
    from marsopnav.fidelity.camera_fit import haze_scene
    from marsopnav.fidelity.report import twin_tables
    from marsopnav.fidelity.validate import REAL_FRAME_HAZE_DEPTH, REAL_FRAME_SCENE, real_frame_law
    from marsopnav.renderer.config_schema import RenderImageConfig
    from marsopnav.scenes.phase_curve import MARS_SURFACE_UNDER_HAZE
    from marsopnav.scenes.reflectance import mars_albedo_v

    law = real_frame_law()
    assert law.name == "hapke" and law != MARS_SURFACE_UNDER_HAZE[(REAL_FRAME_HAZE_DEPTH, None)]
    assert list(REAL_FRAME_SCENE[1:3]) == haze_scene(REAL_FRAME_HAZE_DEPTH, law)
    cfg = RenderImageConfig.model_validate(twin_tables("vmc", EPOCH, list(REAL_FRAME_SCENE)))
    assert cfg.scene.atmosphere.model == "single-scatter" and cfg.scene.photometry.build() == law
    # The haze dims the surface (about exp(-2 tau) at opposition), so the V albedo under it is above the clear one.
    clear = mars_albedo_v(law)
    assert clear < cfg.scene.albedo < clear * (1 + 2 * REAL_FRAME_HAZE_DEPTH)
    # And it is the one that law needs (surface_under_haze's convention), to the preset's 5 decimals: a law changed in
    # the preset without its albedo fails here (the haze_scene line above compares two formattings of one table).
    from marsopnav.scenes import phase_curve as pc
    from marsopnav.scenes.atmosphere import DustHaze

    tables = pc.mars_haze_tables(DustHaze(optical_depth=REAL_FRAME_HAZE_DEPTH, model="single-scatter"))
    w = pc.albedo_for_geometric(law, pc.MARS_GEOMETRIC_ALBEDO["V"], 32, haze=tables)
    clear_w = pc.albedo_for_geometric(law, pc.MARS_GEOMETRIC_ALBEDO["V"], 32)
    assert cfg.scene.albedo == pytest.approx(clear * w / clear_w, abs=1e-5)


def test_a_dumped_twin_scene_config_validates_again():
    """The twin's config (a single-scatter haze) dumped whole and re-read validates and is the same config: what the
    twin's Lambert comparison and the jobs' trial configs do (renderer/config_schema.py refuses only a max_depth
    other than the default)."""
    from marsopnav.fidelity.report import twin_tables
    from marsopnav.fidelity.validate import REAL_FRAME_SCENE
    from marsopnav.renderer.config_schema import RenderImageConfig

    cfg = RenderImageConfig.model_validate(twin_tables("vmc", EPOCH, list(REAL_FRAME_SCENE)))
    again = RenderImageConfig.model_validate(cfg.model_dump(mode="json"))
    assert again == cfg and again.scene.atmosphere.model == "single-scatter"
    with pytest.raises(ValueError, match="max_depth"):  # another bounce limit is still refused
        data = cfg.model_dump(mode="json")
        data["scene"]["atmosphere"]["max_depth"] = 3
        RenderImageConfig.model_validate(data)


def test_validate_quick_skips_the_twin_scene_phase_curve(tmp_path):
    from marsopnav.fidelity.validate import check_phase_curve_real_frame_scene

    check = check_phase_curve_real_frame_scene(True, tmp_path)
    assert check.status == "skipped" and "--quick" in check.value
    assert not list(tmp_path.iterdir())  # nothing rendered


def test_twin_scene_preset_is_read_on_first_use_and_a_bad_one_exits_2(tmp_path, monkeypatch):
    """Importing the CLI does not read vmc-sim2real.toml (a broken preset cannot crash every command); a broken
    preset fails the command that needs it with exit 2 naming the file and key."""
    import subprocess
    import sys

    import marsopnav.fidelity as fid
    from marsopnav.scenes.errors import UserInputError

    code = "import marsopnav.cli, marsopnav.fidelity as f; assert f.twin_scene_table.cache_info().currsize == 0"
    subprocess.run([sys.executable, "-c", code], check=True)
    good = fid.twin_scene_preset_path().read_text(encoding="utf-8")
    preset = tmp_path / "vmc-sim2real.toml"
    cases = [
        ("[scene\n", "not valid TOML"),
        ("[job]\n", "[scene]: missing"),
        (good.replace("albedo_map_contrast", "albedo_map_kontrast"), "[scene].albedo_map_contrast"),
        (good.replace("\nalbedo = ", "\nalbedo = true # "), "[scene].albedo"),
        (good.replace("optical_depth", "optical_dept"), "[scene].atmosphere.optical_depth"),
    ]
    for text, named in cases:
        preset.write_text(text)
        with pytest.raises(UserInputError, match=re.escape(named)) as e:
            fid.read_twin_scene_table(preset)
        assert str(preset) in str(e.value)
    from test_twin_camera_fit import _twin_json

    monkeypatch.setattr(fid, "twin_scene_preset_path", lambda: preset)
    fid.twin_scene_table.cache_clear()
    try:
        args = ["fit-haze", str(_twin_json(tmp_path)), "--out", str(tmp_path / "fit.json")]
        res = CliRunner().invoke(app, args)
    finally:
        monkeypatch.undo()
        fid.twin_scene_table.cache_clear()
    assert res.exit_code == 2 and "optical_depth" in res.output and "Traceback" not in res.output, res.output
    assert fid.REAL_FRAME_SCENE_TABLE["epoch_utc"] == "2015-04-12T03:53:54"  # the real preset again
