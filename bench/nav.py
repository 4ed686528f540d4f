"""Navigation benchmark: every method side by side on the paper's reference sequence, against the paper's numbers.

Datasets (render them first, under ``nice``, in the background):

    nice -n 10 .venv/bin/marsopnav render paper-reference --out out/paper-reference    # Table 7 noise, Basilisk mode
    nice -n 10 .venv/bin/marsopnav render bench/nav-cmos-space.toml --out out/paper-reference-cmos  # physical

    .venv/bin/python bench/nav.py [--runs 10] [--reference DIR] [--cmos DIR] [--limit N]

For each dataset present: ``hough`` (Basilisk's flight settings) with the paper's filter (Table 4, noiseSF 5),
``hough-tuned``, ``limb`` and ``cnn`` (when a model is shipped) with noiseSF 1, all on the same frames, the
per-image latency of each measured side by side in this one run. Checks (the issue's targets): Hough within a
factor 1.5 of the paper's 1.60 % / 3.8 %; the best method <= 0.3 % position and <= 1.0 % velocity RMS; NEES inside
its 95 % bounds at least 90 % of the time for every method. Prints a table and writes ``bench/results/nav.json``
and a full nav-eval report per dataset under ``out/nav-bench/``. The limb detector's edge offset is calibrated on
separate frames of other orbits with the same camera and sensor (``bench/nav-calib-basilisk.toml``,
``bench/nav-calib-cmos.toml``, rendered to ``out/nav-calib-basilisk`` and ``out/nav-calib-cmos``).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import report  # noqa: E402

PAPER_HOUGH = (1.60, 3.8)
PAPER_CNN = (0.72, 1.73)


def _complete(directory: Path) -> bool:
    from marsopnav.datasets.shards import read_manifest

    manifest = read_manifest(directory) if directory.is_dir() else None
    return bool(manifest and manifest.get("complete"))


def run_dataset(name: str, directory: Path, calibration_dir: Path, runs: int, limit: int | None,
                ) -> tuple[list[dict], dict]:
    from marsopnav.nav.cnn import CNNOptions, load_cnn, model_available
    from marsopnav.nav.evaluate import EvalOptions, calibrate_limb, evaluate, parse_methods
    from marsopnav.nav.limb import LimbOptions
    from marsopnav.nav.report import write_report
    from marsopnav.nav.sequences import check_sequences, iter_frames
    from marsopnav.nav.ukf import UKFOptions

    job = check_sequences(directory)
    cnn_ok, cnn_why = model_available()
    methods = parse_methods("all", cnn_ok)
    predictor = load_cnn(CNNOptions()) if cnn_ok else None
    sigma_deg = float(job.get("attitude", {}).get("star_tracker_sigma_deg", 1.0 / 3600.0))
    paper_filter = replace(UKFOptions(), noise_sf=5.0)
    if _complete(calibration_dir):
        calibration = calibrate_limb(list(iter_frames(calibration_dir)))
    else:
        calibration = {"offset_px": 0.0, "correlation_px": LimbOptions().correlation_px,
                       "note": f"{calibration_dir} not rendered: no limb calibration"}
    limb = LimbOptions(edge_offset_px=calibration["offset_px"], correlation_px=calibration["correlation_px"])
    options = EvalOptions(runs=runs, star_tracker_sigma_deg=sigma_deg, limb=limb,
                          ukf_by_method={"hough": paper_filter})
    t0 = time.perf_counter()
    frames = list(iter_frames(directory, limit))
    evaluation = evaluate(frames, methods, options, predictor)
    elapsed = time.perf_counter() - t0
    write_report(evaluation, frames, ROOT / "out" / "nav-bench" / name, str(directory),
                 {"runs": runs, "cnn": "used" if cnn_ok else f"skipped: {cnn_why}", "limb_calibration": calibration})
    rows = []
    for m, s in evaluation["summary"].items():
        rows.append({
            "dataset": name, "method": m, "images": s["images"],
            "pos_rms_pct": s["position_rms_percent"], "vel_rms_pct": s["velocity_rms_percent"],
            "nees_in_95": s["nees_fraction_inside_95"], "nis_in_95": s["nis_fraction_inside_95"],
            "cad_center_rmse_px": s["cad_center_error_px"]["rmse"],
            "cad_radius_rmse_px": s["cad_radius_error_px"]["rmse"],
            "rejected": s["measurements"]["rejected"], "none": s["measurements"]["none"],
            "ms_per_image": s["ms_per_image"]["mean"],
        })
    summary = evaluation["summary"]
    best = min(summary.values(), key=lambda s: s["position_rms_percent"])
    checks = {
        "hough_within_1.5x_of_paper": bool(
            "hough" in summary
            and PAPER_HOUGH[0] / 1.5 <= summary["hough"]["position_rms_percent"] <= PAPER_HOUGH[0] * 1.5
            and PAPER_HOUGH[1] / 1.5 <= summary["hough"]["velocity_rms_percent"] <= PAPER_HOUGH[1] * 1.5),
        "best_method": best["method"],
        "best_pos_le_0.3_pct": bool(best["position_rms_percent"] <= 0.3),
        "best_vel_le_1.0_pct": bool(best["velocity_rms_percent"] <= 1.0),
        "nees_ge_90pct_every_method": {m: bool(s["nees_fraction_inside_95"] >= 0.9) for m, s in summary.items()},
        "cnn": "used" if cnn_ok else f"skipped: {cnn_why}",
        "limb_calibration": calibration,
        "seconds": elapsed,
    }
    return rows, checks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--reference", type=Path, default=ROOT / "out" / "paper-reference")
    ap.add_argument("--cmos", type=Path, default=ROOT / "out" / "paper-reference-cmos")
    ap.add_argument("--limit", type=int, default=None, help="only the first N images of each sequence")
    args = ap.parse_args()
    rows, checks = [], {}
    cases = (("paper-reference", args.reference, ROOT / "out" / "nav-calib-basilisk"),
             ("cmos-space", args.cmos, ROOT / "out" / "nav-calib-cmos"))
    for name, directory, calibration_dir in cases:
        if not (directory / "manifest.json").exists():
            print(f"{name}: {directory} not rendered; skipped (see this file's docstring for the command)")
            continue
        r, c = run_dataset(name, directory, calibration_dir, args.runs, args.limit)
        rows += r
        checks[name] = c
    if not rows:
        sys.exit("no dataset rendered: nothing to benchmark")
    report("nav", f"Navigation on the reference orbit ({args.runs} runs each)",
           ["dataset", "method", "images", "pos_rms_pct", "vel_rms_pct", "nees_in_95", "nis_in_95",
            "cad_center_rmse_px", "cad_radius_rmse_px", "rejected", "none", "ms_per_image"], rows,
           {"paper": {"hough": PAPER_HOUGH, "cnn": PAPER_CNN}, "checks": checks, "runs": args.runs})
    for name, c in checks.items():
        print(name, c)


if __name__ == "__main__":
    main()
