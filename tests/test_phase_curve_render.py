"""The rendered default Mars against the real planet: V(1, alpha) (Mallama and Hilton 2018) and UBVRI geometric
albedos (Mallama et al. 2017), through the same code as ``marsopnav photometry phase-curve``."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from marsopnav.scenes.photometry import Hapke, Lambert
from marsopnav.scenes.reflectance import albedo_shape, band_geometric_albedos, mars_albedo_v

#: Issue 4 aims for the default law.
AIM_0_50_MAG, AIM_50_120_MAG, AIM_ALBEDO = 0.05, 0.08, 0.05


@pytest.mark.parametrize("law", [Lambert(), Hapke()])
def test_band_albedos_are_solved_for_band_means(law):
    got = band_geometric_albedos(law, mars_albedo_v(law) * albedo_shape(law, "mars"))
    for band, target in {"U": 0.060, "B": 0.088, "V": 0.170, "R": 0.288, "I": 0.330}.items():
        assert got[band] == pytest.approx(target, rel=1e-4)


def test_phase_curve_command_meets_the_aims(tmp_path, fast_variant):
    cli = str(Path(sys.executable).with_name("marsopnav"))
    r = subprocess.run(
        [
            cli,
            "photometry",
            "phase-curve",
            "--out",
            str(tmp_path),
            "--phases",
            "0,10,30,50,70,90,120",
            "--resolution",
            "96",
            "--spp",
            "32",
            "--set",
            f"render.variant={fast_variant}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    report = json.loads((tmp_path / "phase_curve.json").read_text())
    assert report["law"]["law"] == "hapke"
    assert report["rms_0_50_mag"] < AIM_0_50_MAG
    assert report["rms_50_120_mag"] < AIM_50_120_MAG
    for band, g in report["geometric_albedo"].items():
        assert abs(g["error_pct"]) < 100 * AIM_ALBEDO, band
    assert (tmp_path / "phase_curve.png").stat().st_size > 10_000
    # Lambert is too bright at high phase (REFERENCE section 4: by 0.1-0.7 mag): the comparison can fail.
    v = np.array(report["v_rendered_mag"])
    assert np.all(np.isfinite(v))
