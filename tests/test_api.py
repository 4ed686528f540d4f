"""The Python API: a cheap import, the command line's results and errors from the same calls."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import marsopnav
from marsopnav.renderer.imageio import read_png

CLI = str(Path(sys.executable).with_name("marsopnav"))
TINY = {"camera.resolution_px": [32, 32], "render.spp": 2, "scene.mesh_level": 4, "scene.albedo_map": "none"}


def test_import_is_cheap_and_names_resolve_lazily(tmp_path):
    code = (
        "import sys, marsopnav; heavy = [m for m in ('mitsuba', 'drjit', 'torch', 'pyarrow', 'pydantic') "
        "if m in sys.modules]; print(heavy, 'render_image' in dir(marsopnav))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[] True"
    assert marsopnav.render_image.__module__ == "marsopnav.api"
    assert issubclass(marsopnav.UserInputError, marsopnav.MarsOpNavError)
    with pytest.raises(AttributeError, match="no attribute 'render_imag'"):
        marsopnav.render_imag  # noqa: B018
    # Every lazily exported name (the stages add theirs to marsopnav._LAZY) resolves.
    for name in marsopnav.__all__:
        assert getattr(marsopnav, name) is not None, name


def test_render_image_gives_what_the_cli_writes(tmp_path):
    """Same config and seed: the API's frame equals the CLI's files (labels, raw DN) bit for bit."""
    sets = [x for k, v in TINY.items() for x in ("--set", f"{k}={json.dumps(v)}")]
    r = subprocess.run(
        [CLI, "render-image", "--out", str(tmp_path / "cli"), *sets], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    frame = marsopnav.render_image(None, overrides=TINY, out=tmp_path / "api")
    cli_labels = json.loads((tmp_path / "cli" / "labels.json").read_text())
    assert frame.electrons_per_s.shape == (32, 32) and frame.electrons_per_s.dtype == np.float32
    assert frame.raw.dtype == np.uint16
    np.testing.assert_array_equal(frame.raw, read_png(tmp_path / "cli" / "raw.png"))
    for key in ("center_x_px", "center_y_px", "radius_px", "conic_px", "range_km", "phase_deg", "valid", "exposure_s"):
        assert frame.labels[key] == cli_labels[key], key
    assert frame.labels["metadata"]["config"] == cli_labels["metadata"]["config"]
    assert repr(frame).startswith("Frame(32x32, ") and "valid=True" in repr(frame)
    assert [p.name for p in frame.paths] == [
        "radiance.exr",
        "electrons_per_s.exr",
        "preview.png",
        "raw.png",
        "labels.json",
    ]
    # A dict config and --set strings give the same validated config as a mapping of overrides.
    from marsopnav.config import default_config_data, load_render_config

    as_dict, _ = load_render_config(default_config_data(), [f"{k}={json.dumps(v)}" for k, v in TINY.items()])
    assert as_dict == frame.config


def test_errors_carry_the_cli_message_and_exit_code(tmp_path):
    with pytest.raises(marsopnav.UserInputError) as info:
        marsopnav.render_image(None, overrides={"camera.fov_deg": 200.0})
    assert info.value.exit_code == 2 and "camera.fov_deg = 200.0" in str(info.value)
    r = subprocess.run(
        [CLI, "render-image", "--out", str(tmp_path / "o"), "--set", "camera.fov_deg=200.0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and str(info.value) in " ".join(r.stderr.split())
    # The output directory is checked before anything renders, and nothing is created.
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(marsopnav.UserInputError, match="out .*file exists and is not a directory"):
        marsopnav.render_image(None, overrides=TINY, out=blocker)
    with pytest.raises(marsopnav.UserInputError, match="overrides 'camera.fov_deg=3'"):
        marsopnav.render_image(None, overrides="camera.fov_deg=3")
    with pytest.raises(marsopnav.UserInputError, match="neither a job file nor a preset"):
        marsopnav.load_job("no-such-job")


def test_train_and_predict_are_the_model_stage_calls(tmp_path):
    """``marsopnav.predict`` gives what the predictor gives; ``marsopnav.train`` raises the command line's error."""
    from marsopnav.model import load_predictor

    frame = np.full((512, 512), 15, np.uint8)
    frame[200:300, 180:320] = 200
    api = marsopnav.predict(frame, coarse=True)
    direct = load_predictor().predict(frame, coarse=True)
    assert api.keys() == direct.keys() and all(np.array_equal(api[k], direct[k]) for k in api)
    (tmp_path / "empty").mkdir()
    with pytest.raises(marsopnav.UserInputError, match="no manifest.json") as info:
        marsopnav.train(tmp_path / "empty", tmp_path / "run")
    assert info.value.exit_code == 2
    with pytest.raises(marsopnav.UserInputError, match="unknown option.*epoch"):
        marsopnav.train(tmp_path / "empty", tmp_path / "run", epoch=3)  # a typo of epochs
