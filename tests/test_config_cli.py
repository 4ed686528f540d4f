"""Configuration errors name the key and value and exit non-zero; render-image writes its four files."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from marsopnav.config import ConfigError, load_render_config
from marsopnav.renderer.imageio import read_exr, read_png

CLI = [str(Path(sys.executable).with_name("marsopnav"))]


def run_cli(*args, cwd=None):
    return subprocess.run(CLI + list(args), capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.mark.parametrize(
    "setting, needle",
    [
        ("camera.fov_deg=190", "camera.fov_deg = 190"),
        ("camera.fov_deg=180", "camera.fov_deg = 180"),
        ("scene.albedo=-0.2", "scene.albedo = -0.2"),
        ("camera.wobble=3", "camera.wobble = 3: unknown key"),
        ("render.spp='many'", "render.spp = 'many'"),
        ("camera.resolution_px=[0,10]", "camera.resolution_px"),
        ("scene.photometry='phong'", "unknown photometric law 'phong'"),
        ("scene.epoch_utc='yesterday'", "scene.epoch_utc"),
        ("camera.orbit.e=-0.5", "camera.orbit: eccentricity e = -0.5 must be >= 0"),
    ],
)
def test_bad_values_are_named(setting, needle):
    with pytest.raises(ConfigError) as info:
        load_render_config(None, [setting])
    assert needle in str(info.value)


def test_camera_inside_mars_is_rejected(tmp_path):
    # --set camera.position_km replaces the default's camera.orbit (an exclusive pair).
    with pytest.raises(
        ConfigError, match=r"camera.position_km puts the camera at \[1000.0, 0.0, 0.0\] km, inside Mars"
    ):
        load_render_config(None, ["camera.position_km=[1000.0, 0.0, 0.0]"])
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        "[camera.orbit]\na_km = 3000.0\ne = 0.0\ni_deg = 0.0\nraan_deg = 0.0\nargp_deg = 0.0\ntrue_anomaly_deg = 0.0\n"
    )
    with pytest.raises(ConfigError, match=r"c.toml: .*camera.orbit puts the camera .* inside Mars"):
        load_render_config(cfg)


def test_cli_exits_non_zero_naming_the_file_and_key(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[camera]\nposition_km = [20000.0, 0.0, 0.0]\nfov_deg = 200.0\n")
    r = run_cli("render-image", str(cfg), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert "bad.toml" in r.stderr and "camera.fov_deg = 200.0" in r.stderr
    assert "Traceback" not in r.stderr
    r = run_cli("render-image", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "does not exist" in r.stderr
    syntax = tmp_path / "syntax.toml"
    syntax.write_text("[camera\n")
    r = run_cli("render-image", str(syntax), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "not valid TOML" in r.stderr


def test_render_image_writes_physical_outputs(tmp_path):
    out = tmp_path / "img"
    r = run_cli("render-image", "--out", str(out), "--set", "camera.resolution_px=[96,96]", "--set", "render.spp=4")
    assert r.returncode == 0, r.stderr
    radiance = read_exr(out / "radiance.exr")
    electrons = read_exr(out / "electrons_per_s.exr")
    assert radiance.shape == (96, 96) and radiance.dtype == np.float32
    assert electrons.shape == (96, 96) and electrons.max() > 0
    preview = read_png(out / "preview.png")
    assert preview.dtype == np.uint8 and preview.shape == (96, 96)
    labels = json.loads((out / "labels.json").read_text())
    for key in (
        "center_x_px",
        "center_y_px",
        "radius_px",
        "ellipse_semi_major_px",
        "conic_px",
        "r_cam_km",
        "range_km",
        "phase_deg",
        "lit_limb_fraction",
        "disk_in_frame",
        "valid",
        "sun_direction_cam",
    ):
        assert key in labels
    assert labels["metadata"]["config"]["camera"]["resolution_px"] == [96, 96]
    # The paper's first reference-orbit point: range 10,433 km (Table 1 elements).
    assert labels["range_km"] == pytest.approx(10432.997, abs=0.01)


def test_same_seed_same_image_different_seed_different(fast_variant):
    from helpers import setup_from

    over = {"camera": {"resolution_px": [48, 48]}, "render": {"variant": fast_variant, "spp": 2}}
    _, a = setup_from(over)
    img1 = a.render().electrons_per_s
    img2 = a.render().electrons_per_s
    assert np.array_equal(img1, img2)
    a.seed = 5
    assert not np.array_equal(img1, a.render().electrons_per_s)


def test_help_reads_well():
    r = run_cli("--help")
    assert r.returncode == 0 and "render-image" in r.stdout
    r = run_cli("render-image", "--help")
    assert "--out" in r.stdout and "--set" in r.stdout


@pytest.mark.parametrize(
    "setting, needle",
    [
        ("sensor.gain_e_per_dn=-2.0", "sensor.gain_e_per_dn = -2.0"),
        ("sensor.bit_depth=40", "sensor.bit_depth = 40"),
        ("sensor.full_well_e=5.0", "sensor.full_well_e = 5.0: must exceed sensor.read_noise_e"),
        ("sensor.preset='nope'", "sensor.preset"),
        ("optics.psf='blurry'", "optics.psf = 'blurry'"),
        ("optics.distortion={k9=1.0}", "optics.distortion.k9"),
        ("scene.photometry={law='lommel_seeliger',b=1.0}", "need 0 <= b < 1"),
    ],
)
def test_bad_sensor_and_optics_values_are_named(setting, needle):
    with pytest.raises(ConfigError) as info:
        load_render_config(None, [setting])
    assert needle in str(info.value)


def test_smear_needs_a_physical_sensor():
    with pytest.raises(ConfigError, match="needs a physical sensor"):
        load_render_config(None, ["camera.attitude_rate_deg_per_s=[0.1, 0.0, 0.0]", "sensor.preset='paper-basilisk'"])
    cfg, _ = load_render_config(None, ["camera.attitude_rate_deg_per_s=[0.1, 0.0, 0.0]"])
    assert cfg.camera.attitude_rate_deg_per_s[0] == 0.1


def test_render_image_writes_the_sensor_image(tmp_path):
    out = tmp_path / "img"
    r = run_cli(
        "render-image",
        "--out",
        str(out),
        "--set",
        "camera.resolution_px=[64,64]",
        "--set",
        "render.spp=4",
        "--set",
        "optics.psf='gaussian'",
        "--set",
        "optics.distortion={k1=-0.05}",
    )
    assert r.returncode == 0, r.stderr
    raw = read_png(out / "raw.png")
    assert raw.dtype == np.uint16 and raw.shape == (64, 64)
    labels = json.loads((out / "labels.json").read_text())
    assert labels["sensor_mode"] == "physical" and labels["exposure_s"] > 0
    assert raw.max() <= 2 ** labels["sensor_params"]["bit_depth"] - 1
    # Barrel distortion pulls the off-axis CAD centre... here it is on axis: unchanged; the limb moves inwards.
    assert labels["center_x_distorted_px"] == pytest.approx(labels["center_x_px"], abs=1e-6)
    limb = np.asarray(labels["limb_distorted_px"]).reshape(-1, 2)
    r_ideal = labels["ellipse_semi_major_px"]
    r_dist = np.hypot(limb[:, 0] - labels["center_x_px"], limb[:, 1] - labels["center_y_px"])
    assert np.all(r_dist < r_ideal)


def test_sensor_flat_and_emva_commands(tmp_path):
    cfg = tmp_path / "s.toml"
    cfg.write_text('[sensor]\npreset = "ccd-space"\nserial = 3\n')
    r = run_cli(
        "sensor",
        "flat",
        str(cfg),
        "--electrons-per-s",
        "20000",
        "--exposure-s",
        "0.1",
        "--frames",
        "2",
        "--dark",
        "1",
        "--out",
        str(tmp_path / "flats"),
    )
    assert r.returncode == 0, r.stderr
    frames = sorted((tmp_path / "flats").glob("*.png"))
    assert [f.name for f in frames] == ["dark_000.png", "flat_000.png", "flat_001.png"]
    assert read_png(frames[1]).dtype == np.uint16
    r = run_cli("sensor", "emva", str(cfg), "--out", str(tmp_path / "emva"), "--size", "64")
    assert r.returncode == 0, r.stderr
    assert "gain_e_per_dn" in r.stdout and (tmp_path / "emva" / "photon_transfer.png").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text("[sensor]\nbit_depth = 40\n")
    r = run_cli("sensor", "emva", str(bad), "--out", str(tmp_path / "e2"))
    assert r.returncode == 2 and "sensor.bit_depth = 40" in r.stderr


def test_a_law_too_dark_for_mars_says_what_to_set():
    from marsopnav.config import build_setup

    cfg, base = load_render_config(None, ["scene.photometry='lommel_seeliger'"])
    with pytest.raises(ConfigError, match="cannot reproduce Mars' geometric albedos.*set scene.albedo"):
        build_setup(cfg, base)
    cfg, base = load_render_config(None, ["scene.photometry='lommel_seeliger'", "scene.albedo=0.9"])
    assert build_setup(cfg, base).inputs.spec.albedo_v == 0.9
