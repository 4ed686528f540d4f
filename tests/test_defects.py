"""Defects of issue 11 (items 17-19), each reproduced first: auto-exposure's cap never recorded, one cached scene for
two different response files of the same name, help text that ate bracketed words, and Ctrl-C that left worker
tracebacks and no word on how to resume."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from helpers import CLI, cli

from marsopnav.config import build_setup, load_render_config

SMALL = ["camera.resolution_px=[32,32]", "render.spp=1", "scene.mesh_level=4", "scene.albedo_map=none"]


def test_a_dim_frame_records_that_auto_exposure_hit_its_cap(tmp_path):
    from marsopnav.api import render_image

    # An entrance pupil of 10 nm: Mars gives far too few electrons to fill the well within auto_exposure_max_s = 1 s.
    render_image(None, SMALL + ["camera.aperture_mm=0.00001"], out=tmp_path / "dim")
    dim = json.loads((tmp_path / "dim" / "labels.json").read_text())  # end to end: the file a user reads
    assert dim["sensor_auto_exposure"] is True and dim["sensor_auto_exposure_capped"] is True
    assert dim["exposure_s"] == dim["sensor_params"]["auto_exposure_max_s"] == 1.0
    render_image(None, SMALL, out=tmp_path / "bright")
    bright = json.loads((tmp_path / "bright" / "labels.json").read_text())
    assert bright["sensor_auto_exposure"] is True and bright["sensor_auto_exposure_capped"] is False
    assert bright["exposure_s"] < 1.0


def test_same_named_response_files_in_two_folders_key_two_scenes(tmp_path):
    keys = []
    for name, top in (("a", 1.0), ("b", 0.5)):
        d = tmp_path / name
        d.mkdir()
        (d / "qe.csv").write_text(f"wavelength_nm,response\n350,0.0\n400,{top:g}\n900,{top:g}\n1000,0.0\n")
        (d / "c.toml").write_text('[camera]\nspectral_response = "qe.csv"\nposition_km = [20000.0, 0.0, 0.0]\n')
        cfg, base = load_render_config(d / "c.toml", SMALL)
        keys.append(build_setup(cfg, base).inputs.spec.response_key)
    assert keys[0] != keys[1]
    cfg, base = load_render_config(tmp_path / "a" / "c.toml", SMALL)
    assert build_setup(cfg, base).inputs.spec.response_key == keys[0]  # same file, same scene


def test_help_keeps_bracketed_words_and_says_what_commands_accept():
    flat = cli("sensor", "flat", "--help").stdout
    assert "a [sensor] table" in flat and "<bool>" not in flat
    assert "<bool>" not in cli("inspect", "--help").stdout
    assert "0-180" in " ".join(cli("photometry", "phase-curve", "--help").stdout.split())
    export = " ".join(cli("export", "--help").stdout.split())
    assert "8- or 16-bit PNG" in export and "PNG-16" not in export


def test_ctrl_c_stops_the_job_in_one_line_that_says_how_to_resume(tmp_path):
    out = tmp_path / "job"
    sets = [
        a
        for s in SMALL + ["job.episodes=1", "job.images_per_episode=8", "job.shard_size=1", "job.row_group_size=1"]
        for a in ("--set", s)
    ]
    proc = subprocess.Popen(
        [CLI, "render", "quick", "--out", str(out), "--workers", "2", "--quiet", *sets],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    deadline = time.time() + 240
    while time.time() < deadline:
        try:
            if json.loads((out / "manifest.json").read_text())["shards"]:
                break
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole foreground group
    stdout, stderr = proc.communicate(timeout=120)
    if proc.returncode == 0:
        pytest.skip("the job finished before Ctrl-C reached it")
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr and "--resume" in stderr
    assert "Process SpawnPoolWorker" not in stderr and "Traceback" not in stderr, stderr
    assert json.loads((out / "manifest.json").read_text())["shards"]  # what was finished is kept


def test_mitsuba_log_lines_carry_no_colour_codes_into_a_pipe(tmp_path):
    code = (
        "from marsopnav.renderer.variants import activate; mi = activate('scalar_spectral'); "
        "mi.Log(mi.LogLevel.Warn, 'a warning for the log file')"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "a warning for the log file" in r.stderr and "\x1b[" not in r.stderr
