"""The haze on the real VMC frame: issue 14's limb and twilight numbers of the frame's twin, clear and with the
single-scatter haze, against the real frame (issue 14 part 3), through the twin's own chain.

The twin's pose comes from ``marsopnav twin`` (its ``twin.json``). Each case renders the twin (Mitsuba, the ``vmc``
preset, ``scene.albedo_map_contrast`` :data:`marsopnav.fidelity.REAL_FRAME_MAP_CONTRAST`, 0.35, and the case's haze
and surface law) and passes it through the noiseless chain of ``marsopnav fit-camera``
(:func:`marsopnav.fidelity.camera_fit.model_frame`: the preset's white balance, core-halo PSF, veil and response
curve, the white balance re-solved to the frame's R/G and B/G), measured with the
real frame's masks and scans (:mod:`marsopnav.fidelity.measure`): the Sun-line shape rms, I(0.9 R) / I(0), the light
at -0.7 R, the halo rings, the lit-region IoU at 10 % and the fit's cost (issue 14's targets over their tolerances).
``--refit-camera`` refits the camera per case (:func:`marsopnav.fidelity.camera_fit.fit_camera` at the held
contrast), to show what the haze gives once the camera's halo and veil can trade against it.

    .venv/bin/marsopnav twin ../shared/data/real/15-102_03.53.54_VMC_Img_No_33.raw --camera vmc \\
        --epoch 2015-04-12T03:53:54 --out out/twin --set scene.albedo_map_contrast=0.35
    .venv/bin/python bench/haze_twin.py out/twin/twin.json [--refit-camera] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import report  # noqa: E402

from marsopnav.fidelity import REAL_FRAME_MAP_CONTRAST as CONTRAST  # noqa: E402  (the twin scene's map contrast)


def cases() -> list[tuple[str, float, list[str]]]:
    """(name, optical depth, extra --set strings): clear, each tabulated surface refitted under its haze and held
    roughness (:data:`marsopnav.scenes.phase_curve.MARS_SURFACE_UNDER_HAZE`), and tau 0.05 under the clear law."""
    from marsopnav.fidelity.camera_fit import haze_scene, surface_under_haze
    from marsopnav.scenes.phase_curve import MARS_SURFACE_UNDER_HAZE

    out = [("clear, default law", 0.0, [])]
    for tau, held in MARS_SURFACE_UNDER_HAZE:
        law, albedo_v, _, _ = surface_under_haze(tau, held)
        rough = "" if held is None else f", roughness held at {held:g} deg"
        out.append((f"tau {tau:g}, surface refitted{rough}", tau, haze_scene(tau, law, albedo_v)))
    out.append(("tau 0.05, default law", 0.05, haze_scene(0.05)))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("twin_json", type=Path, help="twin.json written by marsopnav twin")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="extra render override, KEY=VALUE")
    ap.add_argument("--refit-camera", action="store_true", help="refit the camera per case (marsopnav fit-camera)")
    args = ap.parse_args(argv)

    import numpy as np

    from marsopnav.fidelity import camera_fit as cf
    from marsopnav.fidelity.report import twin_tables
    from marsopnav.fidelity.twin import twin_psf
    from marsopnav.renderer.config_schema import RenderImageConfig
    from marsopnav.renderer.setup import build_setup

    record = json.loads(args.twin_json.read_text())
    cf.check_twin_record(record, str(args.twin_json))
    base = [f"scene.albedo_map_contrast={CONTRAST}", *args.sets]
    cfg = RenderImageConfig.model_validate(twin_tables("vmc", record["epoch_utc"], base))
    setup = build_setup(cfg)
    psf = twin_psf(cfg.optics, setup.optics.psf_kernel)
    sensor = setup.sensor
    preset = cf.CameraProperties.of_setup(cfg, sensor, CONTRAST)
    t = cf.frame_targets(record, float(sensor.black_offset_dn))
    rows = [
        {
            "case": "real frame",
            "ratio_0p9_to_centre": t.numbers["sun_ratio_0p9"],
            "past_terminator_m0p7": t.numbers["sun_m0p7"],
            **{f"ring_{k}_px": v for k, v in t.numbers["rings"].items()},
        }
    ]
    for name, tau, sets in cases():
        t0 = time.perf_counter()
        if args.refit_camera:
            fit = cf.fit_camera(record, "vmc", base + sets, cf.CameraFitOptions(contrast_grid=(CONTRAST,)))
            props = cf.CameraProperties(**{**fit["best"], "white_balance_rgb": tuple(fit["best"]["white_balance_rgb"])})
            _, renders, _ = cf.fit_state(fit)
        else:
            renders = cf.TwinRenders(record, "vmc", base + sets, 16, psf)
            props = cf.solve_white_balance(t, *renders.get(CONTRAST), psf, preset)
        cost, terms, num = cf.evaluate(t, renders, props)
        targets = cf.target_values(terms)
        rows.append(
            {
                "case": name,
                "optical_depth": tau,
                "cost": cost,
                "shape_rms": targets["sun_line_shape_rms"],
                "lit_iou": targets["lit_iou"],
                "ratio_0p9_to_centre": num["sun_ratio_0p9"],
                "past_terminator_m0p7": num["sun_m0p7"],
                **{f"ring_{k}_px": v for k, v in num["rings"].items()},
                "camera": dataclasses.asdict(props),
                "seconds": time.perf_counter() - t0,
            }
        )
        print({k: v for k, v in rows[-1].items() if k != "camera"}, flush=True)
    report(
        "haze_twin_refit_camera" if args.refit_camera else "haze_twin",
        "the real VMC frame and its twin, clear and hazy (Sun line, twilight, halo rings, IoU), the fit-camera chain",
        [
            "case",
            "cost",
            "shape_rms",
            "lit_iou",
            "ratio_0p9_to_centre",
            "past_terminator_m0p7",
            "ring_5-10_px",
            "ring_80-inf_px",
        ],
        rows,
        {"twin_json": str(args.twin_json), "sets": base, "refit_camera": args.refit_camera, "np": np.__version__},
    )


if __name__ == "__main__":
    main()
