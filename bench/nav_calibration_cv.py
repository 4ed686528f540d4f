"""Leave-one-arc-out cross-validation of the navigation error models on the calibration sequences alone.

    nice -n 10 .venv/bin/python bench/nav_calibration_cv.py [--sensor basilisk|cmos] [--methods limb,hough,...]

For each arc (episode) of the pooled calibration sets (``out/nav-calib-seq-SENSOR`` and ``-far``, rendered as
``bench/nav.py``'s docstring says), the error model of each method is fitted on the other arcs
(``nav.errormodel.fit_error_model``, the options below), and the held-out arc is filtered from the Table 4 initial
error (``nav.evaluate.run_filter``, one run); the table gives the fraction of NEES values inside the single-run
95 % interval over all held-out arcs, and the fractions below and above it. The evaluated reference sequences are
never read: this is how nav/errormodel.py's fitting choices were compared. The limb's edge offset and covariance
scale (``calibrate_limb``) are calibrated once on all arcs before the folds, the held-out arc included, so the
limb's number is optimistic (refitting them per fold means measuring every frame 24 times). Variants:
``--confidence`` (the slow parts' upper bound; ``none``: the moment estimates), ``--max-lag``, ``--phase-degree``.
Writes
``bench/results/nav_calibration_cv_SENSOR[_VARIANT].json``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from common import report  # noqa: E402


def main() -> None:
    from marsopnav.nav.cnn import cnn_for_dataset
    from marsopnav.nav.consistency import fraction_inside, fractions_outside
    from marsopnav.nav.evaluate import EvalOptions, MethodTrack, calibration_tracks, fit_error_models, run_filter
    from marsopnav.nav.sequences import calibration_frames

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sensor", default="basilisk", choices=("basilisk", "cmos"))
    ap.add_argument("--methods", default="limb,hough-tuned,hough,cnn")
    ap.add_argument("--confidence", default="0.95", help="upper-bound confidence of the slow parts, or none")
    ap.add_argument("--max-lag", type=int, default=60)
    ap.add_argument("--phase-degree", type=int, default=None)
    ap.add_argument("--limit-arcs", type=int, default=None, help="hold out only the first N arcs (a quick look)")
    args = ap.parse_args()
    dirs = [ROOT / "out" / f"nav-calib-seq-{args.sensor}{part}" for part in ("", "-far")]
    dirs = [d for d in dirs if (d / "manifest.json").exists()]
    if not dirs:
        sys.exit(f"no calibration set for {args.sensor} rendered (see bench/nav.py's docstring)")
    frames = calibration_frames(dirs)
    methods, predictor, _ = cnn_for_dataset(args.methods.split(","), dirs[0])
    options = EvalOptions(runs=1, star_tracker_sigma_deg=1.0 / 3600.0)
    cal = calibration_tracks(frames, methods, options, predictor)  # the limb calibrated once, on every arc
    options = replace(options, limb=cal["limb_options"])
    tracks = cal["tracks"]
    episodes = np.array([f.episode for f in frames])
    arcs = np.unique(episodes)[: args.limit_arcs]
    confidence = None if args.confidence == "none" else float(args.confidence)
    fit = {"confidence": confidence, "phase_degree": args.phase_degree}
    nees = {m: [] for m in tracks}
    for arc in arcs:
        train = episodes != arc
        models = fit_error_models(tracks, frames, args.max_lag, fit_on=train, **fit)
        idx = np.where(~train)[0]
        held = [frames[i] for i in idx]
        for m in tracks:
            track = MethodTrack(m, [tracks[m].measurements[i] for i in idx], [0.0] * len(idx))
            res = run_filter(track, held, replace(options, error_models={m: models[m]}), np.zeros(len(idx), bool))
            nees[m].append(res.nees[0])
    rows = []
    for m in tracks:
        values = np.concatenate(nees[m])[None]
        below, above = fractions_outside(values, 6)
        rows.append(
            {
                "sensor": args.sensor,
                "method": m,
                "arcs": len(arcs),
                "nees_in_95": fraction_inside(values, 6)[0],
                "nees_below": below,
                "nees_above": above,
                "per_arc_in_95": [fraction_inside(v[None], 6)[0] for v in nees[m]],
            }
        )
    variant = [
        f"{k}-{v}"
        for k, v, d in (
            ("confidence", args.confidence, "0.95"),
            ("max-lag", args.max_lag, 60),
            ("phase-degree", args.phase_degree, None),
        )
        if v != d
    ]
    report(
        "_".join(["nav_calibration_cv", args.sensor, *variant]),
        f"Leave-one-arc-out NEES on the {args.sensor} calibration arcs",
        ["sensor", "method", "arcs", "nees_in_95", "nees_below", "nees_above"],
        rows,
        {
            "confidence": args.confidence,
            "max_lag": args.max_lag,
            "phase_degree": args.phase_degree,
            "datasets": [str(d.relative_to(ROOT)) for d in dirs],
        },
    )


if __name__ == "__main__":
    main()
