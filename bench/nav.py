"""Navigation benchmark: every method side by side on the paper's reference sequence, against the paper's numbers.

Datasets (render them first, under ``nice``, in the background):

    nice -n 10 .venv/bin/marsopnav render paper-reference --out out/paper-reference    # Table 7 noise, Basilisk mode
    nice -n 10 .venv/bin/marsopnav render bench/nav-cmos-space.toml --out out/paper-reference-cmos  # physical
    nice -n 10 .venv/bin/marsopnav render bench/nav-calib-seq-basilisk.toml --out out/nav-calib-seq-basilisk
    nice -n 10 .venv/bin/marsopnav render bench/nav-calib-seq-cmos.toml --out out/nav-calib-seq-cmos
    nice -n 10 .venv/bin/marsopnav render bench/nav-calib-seq-basilisk-far.toml --out out/nav-calib-seq-basilisk-far
    nice -n 10 .venv/bin/marsopnav render bench/nav-calib-seq-cmos-far.toml --out out/nav-calib-seq-cmos-far

    .venv/bin/python bench/nav.py [--runs 10] [--reference DIR] [--cmos DIR] [--limit N] [--peer PYTHON]
        [--datasets paper-reference,cmos-space] [--calibration-cache out/nav-cache] [--geometry on|off|slow|white]

For each dataset present, on the same frames, the per-image latency of each measured side by side in this one run:
``hough-paper`` (Basilisk's Hough settings through the paper's filter: Basilisk's relativeODuKF semantics,
``nav.evaluate.PAPER_UKF``) and, through our filter (two-body + J2, each method's calibrated error model:
``nav.errormodel``), ``hough``, ``hough-tuned``, ``limb`` and ``cnn`` (when a model is shipped). The limb's edge
offset and every error model are calibrated on sequences of other orbits with the same camera and sensor
(``bench/nav-calib-seq-*.toml``, the 8-orbit and the 16-orbit far set pooled where rendered, as above), never on
the evaluated one. Checks (the issue's targets):
``hough-paper`` within a factor 1.5 of the paper's 1.60 % / 3.8 %; the best of our methods <= 0.3 % position and
<= 1.0 % velocity RMS; NEES inside its single-run 95 % interval for at least 90 % of the (run, step) pairs for
each of our methods (``nav.consistency``). Prints a table and writes ``bench/results/nav.json`` and a full
nav-eval report per dataset under ``out/nav-bench/``. With ``--peer`` (a Python with
``pip install bsk bsk-opnav``, never a project dependency) Basilisk's own houghCircles -> pixelLineConverter ->
relativeODuKF run on 8-bit PNGs of the same frames (``bench/nav_basilisk_peer.py``: Basilisk's ``BSK_OpNavFsw.py``
settings with the paper's noiseSF 5) and print beside ours, with the ratio of our vote count to Basilisk's and
the NEES of relativeODuKF's own covariance. Also printed per dataset: the third-body acceleration our filter leaves
out and the process noise it would imply (``unmodelled_acceleration``).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from common import calibration_measurements, report  # noqa: E402

PAPER_HOUGH = (1.60, 3.8)
PAPER_CNN = (0.72, 1.73)
PAPER_NOISE_SF = 5.0  # Table 4 (Basilisk's BSK_OpNavFsw.py sets 7.5)


def _complete(directory: Path) -> bool:
    from marsopnav.datasets.shards import read_manifest

    manifest = read_manifest(directory) if directory.is_dir() else None
    return bool(manifest and manifest.get("complete"))


def peer_row(name: str, frames: list, peer_python: str) -> dict:
    """Basilisk's own houghCircles -> pixelLineConverter -> relativeODuKF (bench/nav_basilisk_peer.py, run with
    ``peer_python``, an interpreter that has Basilisk; the paper's noiseSF 5) on the same frames, written as the
    8-bit PNGs our Hough sees: uint8 frames as they are, a physical sensor's 16-bit DN through
    ``nav.hough.to_gray8`` (the 1st percentile, the sky's black level, to 0 and the 99.9th to 255: a linear
    per-frame stretch, as an 8-bit flight pipeline's automatic gain does; Basilisk's ``imread`` makes 16-bit PNGs
    nearly black)."""
    import json
    import subprocess

    import cv2
    import numpy as np

    from marsopnav.nav.evaluate import TABLE4_R_ERROR_KM, TABLE4_V_ERROR_KM_PER_S
    from marsopnav.nav.hough import to_gray8
    from marsopnav.scenes.frames import mrp_from_dcm

    export = ROOT / "out" / f"{name}-peer-png8"
    (export / "images").mkdir(parents=True, exist_ok=True)
    for f in frames:  # 8-bit frames, as our Hough sees them (nav.hough.to_gray8; uint8 frames are written as they are)
        cv2.imwrite(str(export / "images" / f"{f.sample_id:08d}.png"), to_gray8(f.image))
    f0 = frames[0]
    sidecar = {
        "noise_sf": PAPER_NOISE_SF,
        "fov_rad": float(2 * np.arctan(f0.camera.width_px / (2 * f0.camera.fx_px))),
        "resolution_px": [f0.camera.width_px, f0.camera.height_px],
        "x0_km": np.concatenate(
            [f0.r_true_km + TABLE4_R_ERROR_KM, f0.v_true_km_per_s + TABLE4_V_ERROR_KM_PER_S]
        ).tolist(),
        "frames": [
            {
                "file": f"{f.sample_id:08d}.png",
                "time_s": f.time_s,
                "sigma_BN": mrp_from_dcm(f.dcm_cn_estimated).tolist(),
                "r_true_km": f.r_true_km.tolist(),
                "v_true_km_per_s": f.v_true_km_per_s.tolist(),
                "valid": f.valid,
            }
            for f in frames
        ],
    }
    side, out = ROOT / "out" / f"{name}-peer-in.json", ROOT / "out" / f"{name}-peer-out.json"
    side.write_text(json.dumps(sidecar))
    t0 = time.perf_counter()
    subprocess.run(
        [peer_python, str(Path(__file__).resolve().parent / "nav_basilisk_peer.py"), str(export), str(side), str(out)],
        check=True,
    )
    elapsed = time.perf_counter() - t0
    res = json.loads(out.read_text())
    centre, radius = [], []
    for r, f in zip(res["rows"], frames):
        if r["circle_px"] is not None and f.valid:
            dx, dy = r["circle_px"][0] - f.circle_true_px[0], r["circle_px"][1] - f.circle_true_px[1]
            centre.append(float(np.hypot(dx, dy)))
            radius.append(float(r["circle_px"][2] - f.circle_true_px[2]))
    rms = lambda v: float(np.sqrt(np.mean(np.square(v)))) if v else float("nan")  # noqa: E731
    from marsopnav.nav.consistency import fraction_inside, normalized_error_squared

    errors = [
        np.subtract(r["r_est_km"] + r["v_est_km_per_s"], r["r_true_km"] + r["v_true_km_per_s"]) for r in res["rows"]
    ]
    nees = normalized_error_squared(np.array(errors), np.array([r["state_covar_km"] for r in res["rows"]]))
    return {
        "dataset": name,
        "method": "basilisk-peer",
        "images": res["images"],
        "pos_rms_pct": res["position_rms_percent"],
        "vel_rms_pct": res["velocity_rms_percent"],
        "nees_in_95": fraction_inside(nees[None], 6)[0],  # relativeODuKF's own covariance (filtDataOutMsg)
        "nis_in_95": float("nan"),
        "cad_center_rmse_px": rms(centre),
        "cad_radius_rmse_px": rms(radius),
        "rejected": 0,
        "none": res["images"] - res["circles_found"],
        "ms_per_image": 1e3 * elapsed / max(res["images"], 1),
        "circle_variance_px2": [r["circle_variance_px2"] for r in res["rows"]],
    }


def unmodelled_acceleration(frames: list) -> dict:
    """The truth's forces our filter leaves out (third bodies: ``scenes.dynamics``, ``job.dynamics = "full"``; the
    filter has two-body + J2) along the evaluated orbit, every 10th frame: ``|a|`` (km/s^2) min/median/max, its
    time scale ``tau = median |a| / median |da/dt|`` (s) and the white-noise density of a first-order
    Gauss-Markov acceleration of that size, ``q = 2 max|a|^2 tau`` (km^2/s^3), against the filter's
    ``UKFOptions.process_noise_km2_per_s3`` (nav/ukf.py's docstring)."""
    from marsopnav.nav.ukf import UKFOptions
    from marsopnav.scenes.dynamics import THIRD_BODY_GM_KM3_PER_S2, body_positions_from_mars_km, third_body_acceleration
    from marsopnav.scenes.ephemeris import parse_utc

    names = tuple(THIRD_BODY_GM_KM3_PER_S2)
    sample = frames[::10]
    acc = []
    for f in sample:
        bodies = body_positions_from_mars_km(parse_utc(f.epoch_utc), 0.0, names)
        acc.append(
            sum(third_body_acceleration(f.r_true_km, d, THIRD_BODY_GM_KM3_PER_S2[n]) for n, d in zip(names, bodies))
        )
    acc = np.array(acc)
    size = np.linalg.norm(acc, axis=1)
    dt = np.diff([f.time_s for f in sample])
    rate = np.linalg.norm(np.diff(acc, axis=0), axis=1) / np.where(dt > 0, dt, np.nan)
    tau = float(np.median(size) / np.nanmedian(rate)) if np.any(np.isfinite(rate)) else float("nan")
    return {
        "third_body_km_per_s2": [float(size.min()), float(np.median(size)), float(size.max())],
        "tau_s": tau,
        "q_km2_per_s3": float(2 * size.max() ** 2 * tau),
        "filter_q_km2_per_s3": UKFOptions().process_noise_km2_per_s3,
    }


def calibrate_cached(
    calibration_dirs: list[Path],
    directory: Path,
    methods: list[str],
    options,
    predictor,
    cache: Path | None,
    fit_options: dict | None = None,
) -> tuple[dict, bool]:
    """``nav.evaluate.calibrate`` on the pooled calibration sets, with the measurement pass (the limb's calibration
    and every method's measurements of every frame) read from ``cache`` when it exists, measured and written to it
    when it does not (``common.calibration_measurements``: the same pickle as ``bench/nav_calibration_cv.py
    --measurements``, frames without their images, so the CV and the bench share one pass). A cache that lacks one
    of the methods, was measured on other calibration sets (manifest sha256, frame count), with other limb or Hough
    options or another CNN model file, or cannot be read exits 2 naming it (remove it to remeasure); it is never
    remeasured or rewritten in place. ``fit_options``: :func:`marsopnav.nav.evaluate.fit_error_models`'
    (``geometry``). Returns the calibration and whether it came from the cache."""
    from marsopnav.nav.evaluate import fit_error_models

    wanted = [m for m in methods if m != "hough-paper"]
    frames, cal, from_cache = calibration_measurements(calibration_dirs, wanted, options, predictor, cache, directory)
    tracks = {m: cal["tracks"][m] for m in wanted}
    models = fit_error_models(tracks, frames, **(fit_options or {}))
    return {"limb": cal["limb"], "limb_options": cal["limb_options"], "models": models}, from_cache


def run_dataset(
    name: str,
    directory: Path,
    calibration_dirs: list[Path],
    runs: int,
    limit: int | None,
    peer_python: str | None = None,
    cache: Path | None = None,
    fit_options: dict | None = None,
) -> tuple[list[dict], dict]:
    from marsopnav.nav.cnn import cnn_for_dataset
    from marsopnav.nav.evaluate import EvalOptions, evaluate, parse_methods
    from marsopnav.nav.report import write_report
    from marsopnav.nav.sequences import check_sequences, iter_frames

    job = check_sequences(directory)
    methods, predictor, cnn_status = cnn_for_dataset(parse_methods("all", cnn_available=True), directory)
    sigma_deg = float(job.get("attitude", {}).get("star_tracker_sigma_deg", 1.0 / 3600.0))
    options = EvalOptions(runs=runs, star_tracker_sigma_deg=sigma_deg)
    t0 = time.perf_counter()
    calibration_dirs = [d for d in calibration_dirs if _complete(d)]
    if calibration_dirs:
        calibrated, cached = calibrate_cached(
            calibration_dirs, directory, methods, options, predictor, cache, fit_options
        )
        options = replace(options, limb=calibrated["limb_options"], error_models=calibrated["models"])
        calibration = {
            "dataset": [str(d.relative_to(ROOT)) for d in calibration_dirs],
            "measurements_cache": str(cache) if cache is not None else None,
            "measurements_from_cache": cached,
            "fit_options": fit_options or {},
            "limb": calibrated["limb"],
            "error_models": {m: e.to_dict() for m, e in calibrated["models"].items()},
            "seconds": time.perf_counter() - t0,
        }
    else:
        calibration = {"note": "no calibration dataset rendered: no calibration (see this file's docstring)"}
    t0 = time.perf_counter()
    frames = list(iter_frames(directory, limit))
    evaluation = evaluate(frames, methods, options, predictor)
    elapsed = time.perf_counter() - t0
    write_report(
        evaluation,
        frames,
        ROOT / "out" / "nav-bench" / name,
        str(directory),
        {"runs": runs, "cnn": cnn_status, "calibration": calibration},
    )
    rows = []
    for m, s in evaluation["summary"].items():
        rows.append(
            {
                "dataset": name,
                "method": m,
                "images": s["images"],
                "pos_rms_pct": s["position_rms_percent"],
                "vel_rms_pct": s["velocity_rms_percent"],
                "nees_in_95": s["nees_fraction_inside_95"],
                "nees_below": s["nees_fraction_below_95"],
                "nees_above": s["nees_fraction_above_95"],
                "nees_pos_in_95": s["nees_position_fraction_inside_95"],
                "nees_vel_in_95": s["nees_velocity_fraction_inside_95"],
                "innovation_autocorrelation": s["innovation_autocorrelation"],
                "nis_in_95": s["nis_fraction_inside_95"],
                "nis_in_95_used_only": s["nis_fraction_inside_95_used_only"],
                "nis_below": s["nis_fraction_below_95"],
                "nis_above": s["nis_fraction_above_95"],
                "nees_in_95_run_avg": s["nees_fraction_inside_95_run_averaged"],
                "cad_center_rmse_px": s["cad_center_error_px"]["rmse"],
                "cad_radius_rmse_px": s["cad_radius_error_px"]["rmse"],
                "rejected": s["measurements"]["rejected"],
                "none": s["measurements"]["none"],
                "ms_per_image": s["ms_per_image"]["mean"],
            }
        )
    summary = evaluation["summary"]
    ours = {m: s for m, s in summary.items() if m != "hough-paper"}
    best = min(ours.values(), key=lambda s: s["position_rms_percent"])
    paper = summary.get("hough-paper")
    checks = {
        "hough_paper_filter_within_1.5x_of_paper": bool(
            paper is not None
            and PAPER_HOUGH[0] / 1.5 <= paper["position_rms_percent"] <= PAPER_HOUGH[0] * 1.5
            and PAPER_HOUGH[1] / 1.5 <= paper["velocity_rms_percent"] <= PAPER_HOUGH[1] * 1.5
        ),
        "best_method": best["method"],
        "best_pos_le_0.3_pct": bool(best["position_rms_percent"] <= 0.3),
        "best_vel_le_1.0_pct": bool(best["velocity_rms_percent"] <= 1.0),
        "nees_ge_90pct_every_method": {m: bool(s["nees_fraction_inside_95"] >= 0.9) for m, s in ours.items()},
        "cnn": cnn_status,
        "unmodelled_acceleration": unmodelled_acceleration(frames),
        "calibration": calibration,
        "seconds": elapsed,
    }
    if peer_python:
        peer = peer_row(name, frames, peer_python)
        rows.append(peer)
        checks["basilisk_peer_within_1.5x_of_paper"] = bool(
            PAPER_HOUGH[0] / 1.5 <= peer["pos_rms_pct"] <= PAPER_HOUGH[0] * 1.5
            and PAPER_HOUGH[1] / 1.5 <= peer["vel_rms_pct"] <= PAPER_HOUGH[1] * 1.5
        )
        ours_hough = next(r for r in rows if r["method"] == "hough")
        checks["hough_cad_errors_equal_basilisk_peer"] = bool(
            abs(peer["cad_center_rmse_px"] - ours_hough["cad_center_rmse_px"]) < 1e-6
            and abs(peer["cad_radius_rmse_px"] - ours_hough["cad_radius_rmse_px"]) < 1e-6
        )
        if paper is not None:
            votes = np.array(
                [
                    m.info["circle_variance_px2"] if m else np.nan
                    for m in evaluation["tracks"]["hough-paper"].measurements
                ]
            )
            ratio = votes / np.array([v if v is not None else np.nan for v in peer.pop("circle_variance_px2")])
            checks["hough_paper_variance_over_basilisk"] = {
                "median": float(np.nanmedian(ratio)),
                "p5": float(np.nanpercentile(ratio, 5)),
                "p95": float(np.nanpercentile(ratio, 95)),
            }
            checks["hough_paper_run0_vs_basilisk_peer_pos_vel_pct"] = [
                paper["position_rms_percent_run0"],
                paper["velocity_rms_percent_run0"],
                peer["pos_rms_pct"],
                peer["vel_rms_pct"],
            ]
    return rows, checks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--reference", type=Path, default=ROOT / "out" / "paper-reference")
    ap.add_argument("--cmos", type=Path, default=ROOT / "out" / "paper-reference-cmos")
    ap.add_argument("--limit", type=int, default=None, help="only the first N images of each sequence")
    ap.add_argument(
        "--peer",
        default=None,
        metavar="PYTHON",
        help="an interpreter with Basilisk (e.g. /tmp/bskvenv/bin/python): add Basilisk's own pipeline",
    )
    ap.add_argument(
        "--datasets",
        default="paper-reference,cmos-space",
        help="which of paper-reference, cmos-space to run (a subset writes bench/results/nav_NAME.json)",
    )
    ap.add_argument(
        "--calibration-cache",
        type=Path,
        default=None,
        metavar="DIR",
        help="read (or write) each sensor's calibration measurement pass as DIR/cv-SENSOR.pkl, the file "
        "bench/nav_calibration_cv.py --measurements uses (e.g. out/nav-cache)",
    )
    ap.add_argument(
        "--geometry",
        default=None,
        choices=("on", "off", "slow", "white"),
        help="the error models' geometry scales for every method (nav/errormodel.py; default: per method, "
        "nav.errormodel.GEOMETRY_METHODS)",
    )
    args = ap.parse_args()
    geometry = {"on": True, "off": False}.get(args.geometry, args.geometry)
    fit_options = {} if geometry is None else {"geometry": geometry}
    rows, checks = [], {}
    cases = (
        ("paper-reference", args.reference, "basilisk"),
        ("cmos-space", args.cmos, "cmos"),
    )
    chosen = [d.strip() for d in args.datasets.split(",") if d.strip()]
    unknown = sorted(set(chosen) - {c[0] for c in cases})
    if unknown or not chosen:
        print(f"--datasets {args.datasets!r}: expected paper-reference and/or cmos-space", file=sys.stderr)
        sys.exit(2)
    for name, directory, sensor in cases:
        if name not in chosen:
            continue
        calibration_dirs = [ROOT / "out" / f"nav-calib-seq-{sensor}{part}" for part in ("", "-far")]
        if not (directory / "manifest.json").exists():
            print(f"{name}: {directory} not rendered; skipped (see this file's docstring for the command)")
            continue
        cache = args.calibration_cache / f"cv-{sensor}.pkl" if args.calibration_cache is not None else None
        r, c = run_dataset(name, directory, calibration_dirs, args.runs, args.limit, args.peer, cache, fit_options)
        rows += r
        checks[name] = c
    if not rows:
        sys.exit("no dataset rendered: nothing to benchmark")
    report(
        "nav" if len(chosen) == len(cases) else "_".join(["nav", *chosen]),
        f"Navigation on the reference orbit ({args.runs} runs each)",
        [
            "dataset",
            "method",
            "images",
            "pos_rms_pct",
            "vel_rms_pct",
            "nees_in_95",
            "nees_below",
            "nees_above",
            "nis_in_95",
            "nees_in_95_run_avg",
            "cad_center_rmse_px",
            "cad_radius_rmse_px",
            "rejected",
            "none",
            "ms_per_image",
        ],
        rows,
        {"paper": {"hough": PAPER_HOUGH, "cnn": PAPER_CNN}, "checks": checks, "runs": args.runs},
    )
    for name, c in checks.items():
        print(name, c)


if __name__ == "__main__":
    main()
