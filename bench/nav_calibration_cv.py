"""Leave-one-arc-out cross-validation of the navigation error models on the calibration sequences alone.

    nice -n 10 .venv/bin/python bench/nav_calibration_cv.py [--sensor basilisk|cmos] [--methods limb,hough,...]

For each arc (episode) of the pooled calibration sets (``out/nav-calib-seq-SENSOR`` and ``-far``, rendered as
``bench/nav.py``'s docstring says), the error model of each method is fitted on the other arcs
(``nav.errormodel.fit_error_model``, the options below), and the held-out arc is filtered from the Table 4 initial error
(``nav.evaluate.run_filter``, one run); the table gives the fraction of NEES values inside the single-run 95 % interval
over all held-out arcs, the fractions below and above it, and the RMS % position and velocity errors over the held-out
arcs' valid frames (the first images' convergence from the Table 4 error included). The evaluated reference sequences
are never read: this is how nav/errormodel.py's fitting choices were compared. The limb's edge offset and covariance
scale (``calibrate_limb``) are calibrated once on all arcs before the folds, the held-out arc included, so the limb's
number is optimistic (refitting them per fold means measuring every frame 24 times). Variants: ``--confidence`` (the
slow parts' upper bound; ``none``: the moment estimates), ``--max-lag``, ``--phase-degree``, ``--no-systematic`` (no
systematic part ``mu``), ``--geometry on|off|slow|white`` (the geometry scales of the slow and white parts, or of one),
``--process-noise q1,q2,...`` (the filter's ``q``, km^2/s^3: every value on the same folds; how nav/ukf.py's default is
chosen). ``--measurements FILE`` caches the one measurement pass (the limb's calibration and every method's measurements
of every frame, a pickle without the images; ``common.calibration_measurements``, shared with ``bench/nav.py``): written
when absent, read when present, so variants need not remeasure the 3,600 frames (~30 min at load 8); one measured on
other calibration sets, options or CNN model, lacking a requested method, or unreadable exits 2 (remove it).
Writes ``bench/results/nav_calibration_cv_SENSOR[_VARIANT].json``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from common import calibration_measurements, report  # noqa: E402

# The filter runs with one BLAS thread (nav.evaluate.run_filter, nav/threads.py).


def main() -> None:
    from marsopnav.nav.cnn import cnn_for_dataset
    from marsopnav.nav.consistency import fraction_inside, fractions_outside, percent_error, rms
    from marsopnav.nav.evaluate import EvalOptions, MethodTrack, fit_error_models, run_filter

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sensor", default="basilisk", choices=("basilisk", "cmos"))
    ap.add_argument("--methods", default="limb,hough-tuned,hough,cnn")
    ap.add_argument("--confidence", default="0.95", help="upper-bound confidence of the slow parts, or none")
    ap.add_argument("--max-lag", type=int, default=60)
    ap.add_argument("--phase-degree", type=int, default=None)
    ap.add_argument("--limit-arcs", type=int, default=None, help="hold out only the first N arcs (a quick look)")
    ap.add_argument(
        "--process-noise",
        default=None,
        help="comma-separated q values (km^2/s^3) to compare (default: the filter's UKFOptions value)",
    )
    ap.add_argument("--no-systematic", action="store_true", help="no systematic (mean) part in the error models")
    ap.add_argument(
        "--geometry",
        default=None,
        choices=("on", "off", "slow", "white"),
        help="geometry scales of the slow and white parts, or of one of them (nav/errormodel.py; default: "
        "fit_error_models' per-method default, nav.errormodel.GEOMETRY_METHODS)",
    )
    ap.add_argument(
        "--measurements",
        type=Path,
        default=None,
        help="a pickle of the calibration measurements: written when absent, read (not remeasured) when present",
    )
    args = ap.parse_args()
    if args.no_systematic and args.geometry not in (None, "off"):
        ap.error(f"--geometry {args.geometry} with --no-systematic: the geometry scales need the systematic part")
    dirs = [ROOT / "out" / f"nav-calib-seq-{args.sensor}{part}" for part in ("", "-far")]
    dirs = [d for d in dirs if (d / "manifest.json").exists()]
    if not dirs:
        sys.exit(f"no calibration set for {args.sensor} rendered (see bench/nav.py's docstring)")
    options = EvalOptions(runs=1, star_tracker_sigma_deg=1.0 / 3600.0)
    methods, predictor, cnn_status = cnn_for_dataset(args.methods.split(","), dirs[0])
    if cnn_status.startswith("skipped"):
        print(f"cnn {cnn_status}", file=sys.stderr)
    # the limb calibrated once, on every arc; a cache lacking a method, stale or unreadable exits 2 naming it
    frames, cal, _ = calibration_measurements(dirs, methods, options, predictor, args.measurements)
    options = replace(options, limb=cal["limb_options"])
    tracks = {m: cal["tracks"][m] for m in methods}
    episodes = np.array([f.episode for f in frames])
    arcs = np.unique(episodes)[: args.limit_arcs]
    confidence = None if args.confidence == "none" else float(args.confidence)
    fit = {"confidence": confidence, "phase_degree": args.phase_degree, "systematic": not args.no_systematic}
    if args.geometry is not None:
        fit["geometry"] = {"on": True, "off": False}.get(args.geometry, args.geometry)
    qs = [options.ukf.process_noise_km2_per_s3]
    if args.process_noise:
        qs = [float(q) for q in args.process_noise.split(",")]
    nees = {(m, q): [] for m in tracks for q in qs}
    pos_pct, vel_pct = {k: [] for k in nees}, {k: [] for k in nees}
    for arc in arcs:
        train = episodes != arc
        models = fit_error_models(tracks, frames, args.max_lag, fit_on=train, **fit)
        idx = np.where(~train)[0]
        held = [frames[i] for i in idx]
        for m, q in nees:
            track = MethodTrack(m, [tracks[m].measurements[i] for i in idx], [0.0] * len(idx))
            fold = replace(options, error_models={m: models[m]}, ukf=replace(options.ukf, process_noise_km2_per_s3=q))
            result = run_filter(track, held, fold, np.zeros(len(idx), bool))
            nees[m, q].append(result.nees[0])
            valid = np.array([f.valid for f in held])
            r_true, v_true = np.array([f.r_true_km for f in held]), np.array([f.v_true_km_per_s for f in held])
            pos_pct[m, q].append(percent_error(result.r_est_km[0], r_true)[valid])
            vel_pct[m, q].append(percent_error(result.v_est_km_per_s[0], v_true)[valid])
    rows = []
    for (m, q), per_arc in nees.items():
        values = np.concatenate(per_arc)[None]
        below, above = fractions_outside(values, 6)
        rows.append(
            {
                "sensor": args.sensor,
                "method": m,
                "q_km2_per_s3": q,
                "arcs": len(arcs),
                "nees_in_95": fraction_inside(values, 6)[0],
                "nees_below": below,
                "nees_above": above,
                "pos_rms_pct": rms(np.concatenate(pos_pct[m, q])),
                "vel_rms_pct": rms(np.concatenate(vel_pct[m, q])),
                "per_arc_in_95": [fraction_inside(v[None], 6)[0] for v in per_arc],
            }
        )
    variant = [
        f"{k}-{v}"
        for k, v, d in (
            ("confidence", args.confidence, "0.95"),
            ("max-lag", args.max_lag, 60),
            ("phase-degree", args.phase_degree, None),
            ("process-noise", args.process_noise, None),
            ("no-systematic", args.no_systematic, False),
            ("geometry", args.geometry, None),
        )
        if v != d
    ]
    report(
        "_".join(["nav_calibration_cv", args.sensor, *variant]),
        f"Leave-one-arc-out NEES on the {args.sensor} calibration arcs",
        ["sensor", "method", "q_km2_per_s3", "arcs", "nees_in_95", "nees_below", "nees_above"]
        + ["pos_rms_pct", "vel_rms_pct"],
        rows,
        {
            "confidence": args.confidence,
            "max_lag": args.max_lag,
            "phase_degree": args.phase_degree,
            "systematic": not args.no_systematic,
            "geometry": args.geometry,
            "datasets": [str(d.relative_to(ROOT)) for d in dirs],
        },
    )


if __name__ == "__main__":
    main()
