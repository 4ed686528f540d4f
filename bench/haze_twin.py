"""The haze on the real VMC frame: the Sun-line profile, the light past the terminator and the halo rings of the
frame's twin, clear and with the single-scatter haze, against the real frame (issue 14 part 3).

The twin's pose comes from ``marsopnav twin`` (its ``twin.json``); the renders use the ``vmc`` preset (core-halo PSF,
white balance) with ``scene.albedo_map_contrast`` 0.458 (issue 14 part 1) and are blurred by the preset's PSF; the
numbers are :mod:`marsopnav.fidelity.measure`'s, on the real frame and on the twin (scaled to the real disk by
least squares over the lit interior, no sensor noise): the Sun-line shape rms (twin - real, each normalised at its
maximum, over -0.95..0.95 R, as ``twin`` computes it), I(0.9 R) / I(0), the light at -0.7 R and the halo rings.
``--refit-halo`` refits the PSF's halo fraction per case to the real frame's five halo rings (least squares on
their log ratios), to show how far the haze and the halo trade against each other.

    .venv/bin/marsopnav twin ../shared/data/real/15-102_03.53.54_VMC_Img_No_33.raw --camera vmc \\
        --epoch 2015-04-12T03:53:54 --out out/twin
    .venv/bin/python bench/haze_twin.py out/twin/twin.json [--refit-halo] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import report  # noqa: E402

#: The map contrast of the twin's scene when this bench was measured (the README's numbers); the refitted scene
#: (fidelity/validate.py REAL_FRAME_SCENE) has 0.35, and the refitted vmc preset a response curve and a veil that
#: this bench's linear chain (kernel only) does not apply.
CONTRAST = 0.458


def _law_sets(law) -> list[str]:
    p = law.params()
    body = ", ".join(f"{k}={v}" for k, v in p.items() if k != "law")
    return [f'scene.photometry={{law="{p["law"]}", {body}}}']


def cases() -> list[tuple[str, float, list[str]]]:
    """(name, optical depth, extra --set strings): clear, the "with haze" set, and two optical depths under the
    default law."""
    from marsopnav.scenes.phase_curve import MARS_HAPKE_UNDER_HAZE, MARS_HAZE_OPTICAL_DEPTH

    return [
        ("no haze, default law", 0.0, []),
        ("with-haze set", MARS_HAZE_OPTICAL_DEPTH, _law_sets(MARS_HAPKE_UNDER_HAZE)),
        ("tau 0.05, default law", 0.05, []),
        ("tau 0.3, default law", 0.3, []),
    ]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("twin_json", type=Path, help="twin.json written by marsopnav twin")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="extra render override, KEY=VALUE")
    ap.add_argument(
        "--refit-halo",
        action="store_true",
        help="refit the core-halo PSF's halo fraction per case to the real halo rings (the haze-halo degeneracy)",
    )
    args = ap.parse_args(argv)

    from marsopnav.fidelity import measure
    from marsopnav.fidelity.limb import Circle
    from marsopnav.fidelity.realframe import load_frame
    from marsopnav.fidelity.report import twin_tables
    from marsopnav.renderer.camera import Pose
    from marsopnav.renderer.config_schema import RenderImageConfig
    from marsopnav.renderer.optics import apply_psf, gaussian_psf
    from marsopnav.renderer.setup import build_setup

    tw = json.loads(args.twin_json.read_text())
    if not Path(tw["image"]).exists():
        raise SystemExit(f"{tw['image']}: the real frame named in {args.twin_json} is not here")
    pose = Pose(np.array(tw["pose"]["position_km"]), np.array(tw["pose"]["dcm_cn"]))
    c = tw["limb_circle_px"]
    circle = Circle(c["center_x_px"], c["center_y_px"], c["radius_px"], c["rms_px"])
    sun_cam = np.array(tw["sun_direction_cam"])
    sun_angle = float(np.degrees(np.arctan2(sun_cam[1], sun_cam[0])))
    base = [f"scene.albedo_map_contrast={CONTRAST}", *args.sets]

    def setup_for(sets):
        cfg = RenderImageConfig.model_validate(twin_tables("vmc", tw["epoch_utc"], sets, pose, spp=16, seed=0))
        return build_setup(cfg), cfg.optics

    s0, optics = setup_for(base)
    if args.refit_halo and (optics.psf != "core-halo" or optics.psf_core != "gaussian" or optics.halo_fraction == 0):
        raise SystemExit("--refit-halo needs the preset's optics to be a Gaussian core with a halo")
    frame = load_frame(tw["image"], s0.intrinsics.width_px, s0.intrinsics.height_px, 8)
    grey = frame.grey_dn.astype(np.float64)
    rows_ok = measure.good_rows(grey)
    clean = np.where(rows_ok[:, None], grey, np.median(grey))
    real_background = measure.background(grey, circle, rows_ok)
    dark = real_background["dark_dn"]
    interior = measure.disk_interior(grey.shape, circle, measure.lit_mask(clean) & rows_ok[:, None])
    real_line = measure.sun_line_profile(clean, circle, sun_angle)
    real_profile = np.array(real_line["profile"], dtype=float)
    pos = np.array(real_line["position_r"])
    real_rings = real_background["halo_fraction"]
    rows = [
        {
            "case": "real frame",
            "ratio_0p9_to_centre": real_line["ratio_0p9_to_centre"],
            "past_terminator_m0p7": real_line["past_terminator_m0p7"],
            **{f"ring_{k}_px": v for k, v in real_rings.items()},
        }
    ]
    for name, tau, sets in cases():
        haze = [f'scene.atmosphere={{optical_depth={tau}, model="single-scatter"}}'] if tau > 0 else []
        setup, _ = setup_for(base + sets + haze)
        t0 = time.perf_counter()
        e = np.asarray(setup.render().electrons_per_s, dtype=np.float64)
        seconds = time.perf_counter() - t0
        gains = setup.sensor.white_balance_rgb
        lin = np.mean([e[:, :, k] * gains[k] for k in range(3)], axis=0)
        preset = apply_psf(lin, setup.optics.psf_kernel).astype(np.float64)
        fraction = None
        g = preset
        if args.refit_halo:
            # The preset's kernel is (1 - f0) core + f0 halo: the halo's image follows from the core's, and any
            # fraction f is (1 - f) core + f halo; f fitted (grid, 0.005) to the log ratios of the five rings.
            f0 = optics.halo_fraction
            core = apply_psf(lin, gaussian_psf(optics.psf_sigma_px)).astype(np.float64)
            halo = (preset - (1.0 - f0) * core) / f0
            best = None
            for f in np.arange(0.0, 0.6001, 0.005):
                trial = (1.0 - f) * core + f * halo
                sc = float(np.sum((clean - dark)[interior] * trial[interior]) / np.sum(trial[interior] ** 2))
                tr = measure.background(trial * sc + dark, circle, rows_ok)["halo_fraction"]
                cost = float(np.sum([np.log(max(tr[k], 1e-6) / real_rings[k]) ** 2 for k in real_rings]))
                if best is None or cost < best[0]:
                    best = (cost, f, trial)
            _, fraction, g = best
        scale = float(np.sum((clean - dark)[interior] * g[interior]) / np.sum(g[interior] ** 2))
        model = g * scale + dark
        line = measure.sun_line_profile(model, circle, sun_angle)
        profile = np.array(line["profile"], dtype=float)
        on = (np.abs(pos) <= 0.95) & np.isfinite(real_profile) & np.isfinite(profile)
        rings = measure.background(model, circle, rows_ok)["halo_fraction"]
        rows.append(
            {
                "case": name,
                "optical_depth": tau,
                "halo_fraction_fitted": fraction,
                "ring_log_rms": float(np.sqrt(np.mean([np.log(rings[k] / real_rings[k]) ** 2 for k in rings]))),
                "shape_rms": float(np.sqrt(np.mean((profile[on] - real_profile[on]) ** 2))),
                "ratio_0p9_to_centre": line["ratio_0p9_to_centre"],
                "past_terminator_m0p7": line["past_terminator_m0p7"],
                **{f"ring_{k}_px": v for k, v in rings.items()},
                "render_s": seconds,
            }
        )
        print(rows[-1], flush=True)
    report(
        "haze_twin_refit_halo" if args.refit_halo else "haze_twin",
        "the real VMC frame and its twin, clear and hazy (Sun line, twilight, halo rings)",
        [
            "case",
            "halo_fraction_fitted",
            "shape_rms",
            "ratio_0p9_to_centre",
            "past_terminator_m0p7",
            "ring_5-10_px",
            "ring_80-inf_px",
            "ring_log_rms",
        ],
        rows,
        {"twin_json": str(args.twin_json), "sets": base, "refit_halo": args.refit_halo},
    )


if __name__ == "__main__":
    main()
