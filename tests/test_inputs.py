"""Inputs that must not slip through (issue 11, items 7-16): non-finite numbers, strings for numbers, dispersions
that can reach impossible values, one path for dotted keys, the same up-vector rule for configs and jobs, and the
command line's option checks. Each test reproduces the reported behaviour first; none renders more than a 32 px
image."""

import json
from pathlib import Path

import pytest
from helpers import TINY_JOB as TINY
from helpers import cli

from marsopnav.config import ConfigError, load_render_config
from marsopnav.datasets.jobspec import load_job
from marsopnav.datasets.sampling import plan_sample


@pytest.mark.parametrize(
    "setting, key",
    [
        ("camera.position_km=[nan,0,20000]", "camera.position_km"),
        ("camera.up=[0,inf,1]", "camera.up"),
        ("scene.sun_direction=[1,nan,0]", "scene.sun_direction"),
        ("camera.fov_deg=nan", "camera.fov_deg"),
        ("camera.orbit.a_km=inf", "camera.orbit.a_km"),
        ("scene.photometry={law='lambert',albedo=nan}", "albedo"),
    ],
)
def test_non_finite_numbers_are_rejected_by_name(setting, key):
    with pytest.raises(ConfigError) as info:
        load_render_config(None, [setting])
    text = str(info.value)
    assert key in text and ("not a finite number" in text or "expected a finite number" in text), text
    assert "less than 180" not in text  # item 9: NaN is not "too large"


@pytest.mark.parametrize(
    "setting, key",
    [
        ('job.episodes="2"', "job.episodes"),
        ("job.cadence_s=nan", "job.cadence_s"),
        ('job.orbit.e={dist="uniform",low=0.1,high="0.5"}', "job.orbit.e"),
        ("job.attitude.star_tracker_sigma_deg=inf", "job.attitude.star_tracker_sigma_deg"),
        ("job.store_electrons=1", "job.store_electrons"),
    ],
)
def test_job_fields_are_strict_and_finite(setting, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_job("quick", TINY + [setting])


@pytest.mark.parametrize(
    "table, key",
    [
        ({"camera": {"fov_deg": "30"}}, "camera.fov_deg"),
        ({"render": {"spp": 16.0}}, "render.spp"),
        ({"render": {"spp": True}}, "render.spp"),
        ({"camera": {"resolution_px": [32.0, 32]}}, "camera.resolution_px"),
        ({"sensor": {"preset": "paper-basilisk", "gaussian": "2"}}, "sensor.gaussian"),
        ({"sensor": {"exposure_s": "0.01"}}, "sensor.exposure_s"),
    ],
)
def test_strings_and_floats_are_not_taken_for_numbers(table, key, tmp_path):
    from marsopnav.config import default_config_data, merge_tables

    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_render_config(merge_tables(default_config_data(), table))


def test_a_toml_string_for_a_number_exits_2(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[camera]\nfov_deg = "30"\nposition_km = [0.0, 0.0, 20000.0]\n')
    r = cli("render-image", str(cfg), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "camera.fov_deg = '30'" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


def test_dispersions_are_checked_against_the_field_before_rendering(tmp_path):
    bad = 'job.dispersions={"camera.fov_deg"={dist="uniform",low=170,high=182}}'
    with pytest.raises(ConfigError, match=r"camera\.fov_deg.*can draw 182.*less than 180"):
        load_job("quick", TINY + [bad])
    r = cli(
        "render", "quick", "--out", str(tmp_path / "x"), "--quiet", *[a for s in TINY + [bad] for a in ("--set", s)]
    )
    assert r.returncode == 2 and "can draw 182" in r.stderr and not (tmp_path / "x").exists(), r.stderr
    # A normal reaches mean + 6 std unless truncated: 120 + 6 x 10 = 180 deg is refused, a truncated one is fine.
    with pytest.raises(ConfigError, match="can draw 180.0"):
        load_job("quick", TINY + ['job.dispersions={"camera.fov_deg"={dist="normal",mean=120,std=10}}'])
    load_job("quick", TINY + ['job.dispersions={"camera.fov_deg"={dist="normal",mean=120,std=10,high=170}}'])
    # An integer field needs integer draws.
    with pytest.raises(ConfigError, match=r"render\.spp.*valid integer"):
        load_job("quick", TINY + ['job.dispersions={"render.spp"={dist="uniform",low=1,high=4}}'])
    load_job("quick", TINY + ['job.dispersions={"render.spp"={dist="choice",values=[1,2,4]}}'])


def test_an_exclusive_key_in_dispersions_replaces_its_pair_as_set_does():
    spec = load_job("quick", TINY + ['job.dispersions={"camera.focal_length_mm"={dist="fixed",value=9.5}}'])
    cam = plan_sample(spec, 0, 1).config.camera
    assert cam.focal_length_mm == 9.5 and cam.fov_deg is None
    cfg, _ = load_render_config(None, ["camera.focal_length_mm=9.5"])
    assert cfg.camera.focal_length_mm == 9.5 and cfg.camera.fov_deg is None


def test_an_up_vector_along_the_boresight_fails_in_jobs_as_in_configs():
    spec = load_job("quick", TINY)
    r = plan_sample(spec, 0, 0).position_km
    up = ",".join(repr(float(x)) for x in r)  # boresight = -r: exactly parallel
    with pytest.raises(ConfigError, match=r"job\.attitude\.up .*parallel to the boresight"):
        load_job("quick", TINY + [f"job.attitude.up=[{up}]"])
    with pytest.raises(ConfigError, match=r"camera\.up .*parallel to the boresight"):
        load_render_config(None, ["camera.position_km=[0,0,20000]", "camera.up=[0,0,1]"])


def test_the_default_fov_and_f_number_have_one_home():
    from marsopnav.renderer.config_schema import DEFAULT_F_NUMBER, DEFAULT_FOV_DEG

    text = (Path(__file__).resolve().parents[1] / "marsopnav" / "configs" / "default.toml").read_text()
    assert not any(
        line.split("=")[0].strip() in ("fov_deg", "f_number")
        for line in text.splitlines()
        if not line.lstrip().startswith("#")
    )
    cfg, _ = load_render_config(None, [])
    assert (cfg.camera.fov_deg, cfg.camera.f_number) == (DEFAULT_FOV_DEG, DEFAULT_F_NUMBER) == (55.0, 4.0)
    assert cfg.camera.intrinsics().fov_x_deg == pytest.approx(55.0, abs=1e-12)


def test_the_optics_config_is_hashable():
    from marsopnav.renderer.config_schema import OpticsConfig

    a = OpticsConfig.model_validate({"psf": "gaussian", "distortion": {"k1": 0.01}})
    b = OpticsConfig.model_validate({"psf": "gaussian", "distortion": {"k1": 0.01}})
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1


@pytest.mark.parametrize(
    "args, needle",
    [
        (["sensor", "emva", "cmos-space", "--size", "0"], "--size 0"),
        (["sensor", "emva", "cmos-space", "--size", "-5"], "--size -5"),
        (["sensor", "emva", "nikon"], "cmos-space"),
        (["render", "quick", "--workers", "0"], "--workers 0"),
        (["render", "quick", "--threads-per-worker", "0"], "--threads-per-worker 0"),
    ],
)
def test_bad_options_exit_2_with_one_line(args, needle, tmp_path):
    r = cli(*args, "--out", str(tmp_path / "o"))
    assert r.returncode == 2, r.stdout + r.stderr
    assert needle in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


def test_ray_address_that_does_not_answer_fails_fast(tmp_path):
    pytest.importorskip("ray")
    from marsopnav.datasets.runner import RunError, run_job

    spec = load_job("quick", TINY)
    with pytest.raises(RunError, match="127.0.0.1:1"):
        run_job(
            spec,
            tmp_path / "r",
            engine="ray",
            ray_address="127.0.0.1:1",
            progress=False,
            on_note=lambda m: None,
            ray_timeout_s=5.0,
        )


def test_ray_address_that_is_not_ray_fails_fast(tmp_path):
    """A port that accepts connections but is not Ray (a plain TCP listener) is refused in seconds; ``ray.init``
    alone retries against it for minutes. (A real Ray GCS passes the same probe: test_datasets' Ray test.)"""
    import socket
    import threading

    pytest.importorskip("ray")
    from marsopnav.datasets.runner import RunError, run_job

    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(4)
    port = listener.getsockname()[1]
    threading.Thread(target=listener.accept, daemon=True).start()
    spec = load_job("quick", TINY)
    try:
        with pytest.raises(RunError, match=f"127.0.0.1:{port}: something listens there but it is not a Ray cluster"):
            run_job(
                spec,
                tmp_path / "r",
                engine="ray",
                ray_address=f"127.0.0.1:{port}",
                progress=False,
                on_note=lambda m: None,
                ray_timeout_s=2.0,
            )
    finally:
        listener.close()


@pytest.mark.parametrize(
    "setting",
    [
        "scene.albedo_map='missing.png'",
        "scene.dem='missing.img'",
        "camera.spectral_response='missing.csv'",
        "render.variant='cuda_ad_spectral'",
    ],
)
def test_a_failed_render_image_leaves_no_out_folder(setting, tmp_path):
    from marsopnav.api import render_image
    from marsopnav.renderer import variants
    from marsopnav.scenes.errors import MarsOpNavError

    if "cuda" in setting and variants.cuda_status()[0]:
        pytest.skip("CUDA is available here")
    out = tmp_path / "o"
    with pytest.raises(MarsOpNavError, match=setting.split("=")[0].split(".")[-1] if "cuda" not in setting else "cuda"):
        render_image(None, ["camera.resolution_px=[32,32]", "render.spp=1", setting], out=out, out_option="--out")
    assert not out.exists()


def test_a_failed_render_image_exits_with_one_line(tmp_path):
    r = cli("render-image", "--out", str(tmp_path / "o"), "--set", "scene.albedo_map=missing.png")
    assert r.returncode == 2 and "scene.albedo_map = 'missing.png'" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


def _read_only_dir(tmp_path: Path) -> Path:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        (ro / "probe").mkdir()
    except OSError:
        return ro
    (ro / "probe").rmdir()
    if Path("/sys/kernel").is_dir():  # root writes anywhere on a normal file system, but not into sysfs
        return Path("/sys/kernel")
    pytest.skip("no read-only folder available")


def test_unwritable_out_folders_exit_2_naming_out(tmp_path):
    ro = _read_only_dir(tmp_path)
    for target in (ro / "marsopnav-new-out", ro):
        r = cli("render-image", "--out", str(target), "--set", "camera.resolution_px=[32,32]", "--set", "render.spp=1")
        assert r.returncode == 2 and "--out" in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert not (ro / "marsopnav-new-out").exists()


def test_resume_on_a_new_directory_says_so(tmp_path):
    out = tmp_path / "fresh"
    sets = [a for s in TINY + ["job.episodes=1", "job.images_per_episode=1"] for a in ("--set", s)]
    r = cli("render", "quick", "--out", str(out), "--resume", "--quiet", "--workers", "1", *sets)
    assert r.returncode == 0, r.stderr
    assert "no job to resume" in r.stdout and "starting" in r.stdout
    assert json.loads((out / "manifest.json").read_text())["complete"]


def test_error_lines_keep_bracketed_words(tmp_path):
    cfg = tmp_path / "camera-only.toml"
    cfg.write_text("[camera]\nfov_deg = 30.0\n")
    r = cli("sensor", "emva", str(cfg), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "no [sensor] table" in r.stderr, r.stderr
