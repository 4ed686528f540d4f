"""The ``marsopnav photometry phase-curve`` report: rendered V(1, alpha) against Mallama's curve, and geometric
albedos in U, B, V, R, I against Mallama et al. (2017), as JSON and a plot."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from marsopnav.config import (
    ConfigError,
    RenderImageConfig,
    apply_overrides,
    build_setup,
    default_config_data,
    read_toml,
)
from marsopnav.renderer.disk_photometry import render_disk_reflectance
from marsopnav.scenes.phase_curve import mallama_v, v_magnitude
from marsopnav.scenes.spectra import MARS_GEOMETRIC_ALBEDO


def _builder(base_dir: Path):
    from pydantic import ValidationError

    from marsopnav.config import format_validation_error

    def build(data: dict):
        try:
            cfg = RenderImageConfig.model_validate(data)
        except ValidationError as exc:
            raise ConfigError(format_validation_error(exc, "phase-curve config")) from None
        return build_setup(cfg, base_dir)

    return build


def phase_curve_report(
    config: Path | None, overrides: list[str], phases_deg, resolution_px: int, spp: int, out_dir: Path
) -> dict:
    data = default_config_data() if config is None else read_toml(Path(config))
    base_dir = Path.cwd() if config is None else Path(config).resolve().parent
    data = apply_overrides(data, overrides)
    build = _builder(base_dir)
    law = RenderImageConfig.model_validate(data).scene.photometry.build()
    v_samples = render_disk_reflectance(data, phases_deg, "V", resolution_px, spp, build)
    alpha = np.array([s.phase_deg for s in v_samples])
    v_render = np.array([v_magnitude(s.p_phi) for s in v_samples])
    v_mallama = np.array([mallama_v(a) for a in alpha])
    resid = v_render - v_mallama
    in1 = alpha <= 50
    in2 = (alpha > 50) & (alpha <= 120)
    geo = {}
    for band, target in MARS_GEOMETRIC_ALBEDO.items():
        p = render_disk_reflectance(data, [0.0], band, resolution_px, spp, build)[0].p_phi
        geo[band] = {"rendered": p, "mallama": target, "error_pct": 100 * (p / target - 1)}
    report = {
        "law": law.params(),
        "resolution_px": resolution_px,
        "spp": spp,
        "phase_deg": alpha.tolist(),
        "p_phi_v": [s.p_phi for s in v_samples],
        "v_rendered_mag": v_render.tolist(),
        "v_mallama_mag": v_mallama.tolist(),
        "residual_mag": resid.tolist(),
        "rms_0_50_mag": float(np.sqrt(np.mean(resid[in1] ** 2))) if in1.any() else float("nan"),
        "rms_50_120_mag": float(np.sqrt(np.mean(resid[in2] ** 2))) if in2.any() else float("nan"),
        "geometric_albedo": geo,
        "references": ["Mallama and Hilton (2018), Astron. Comput. 25, 10", "Mallama et al. (2017), Icarus 282, 19"],
    }
    (out_dir / "phase_curve.json").write_text(json.dumps(report, indent=2))
    _plot(report, out_dir / "phase_curve.png")
    return report


def _plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = np.linspace(0, 120, 241)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(6, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    ax.plot(a, [mallama_v(x) for x in a], "k-", label="Mallama and Hilton (2018)")
    ax.plot(report["phase_deg"], report["v_rendered_mag"], "o", ms=4, label=f"render: {report['law']['law']}")
    ax.invert_yaxis()
    ax.set_ylabel("V(1, alpha), mag")
    ax.legend()
    ax2.axhline(0, color="k", lw=0.5)
    ax2.plot(report["phase_deg"], report["residual_mag"], "o", ms=4)
    ax2.set_xlabel("phase angle, deg")
    ax2.set_ylabel("render - Mallama")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
