"""nav-eval's report: ``summary.json``, ``summary.md``, ``estimates.parquet`` and plots (frame N, km, km/s, px).

``estimates.parquet`` has one row per method, run and image: ``method``, ``run``, ``sample_id``, ``episode``,
``time_s``, ``r_est_km``, ``r_true_km``, ``v_est_km_per_s``, ``v_true_km_per_s``, ``sigma_r_km``,
``sigma_v_km_per_s`` (3-vectors; sigma = square roots of the covariance diagonal), ``measurement``
(``used``/``rejected``/``none``), ``nees`` and ``nis``.
Plots: ``errors_<method>.png``, run 0's position and velocity errors with their 3-sigma bounds per axis (the paper's
Figure 10 layout), and ``cad_errors.png``, every method's CAD centre and radius errors along the orbit.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from marsopnav.renderer.imageio import atomic_path

from .evaluate import cad_errors

PAPER = {"hough": (1.60, 3.8), "cnn": (0.72, 1.73)}


def _table(evaluation: dict, frames: list) -> pa.Table:
    cols: dict[str, list] = {
        k: []
        for k in (
            "method",
            "run",
            "sample_id",
            "episode",
            "time_s",
            "r_est_km",
            "r_true_km",
            "v_est_km_per_s",
            "v_true_km_per_s",
            "sigma_r_km",
            "sigma_v_km_per_s",
            "measurement",
            "nees",
            "nis",
        )
    }
    for m, res in evaluation["results"].items():
        sig = np.sqrt(np.maximum(np.diagonal(res.cov, axis1=-2, axis2=-1), 0.0))
        for run in range(res.r_est_km.shape[0]):
            for i, f in enumerate(frames):
                cols["method"].append(m)
                cols["run"].append(run)
                cols["sample_id"].append(f.sample_id)
                cols["episode"].append(f.episode)
                cols["time_s"].append(f.time_s)
                cols["r_est_km"].append(res.r_est_km[run, i].tolist())
                cols["r_true_km"].append(f.r_true_km.tolist())
                cols["v_est_km_per_s"].append(res.v_est_km_per_s[run, i].tolist())
                cols["v_true_km_per_s"].append(f.v_true_km_per_s.tolist())
                cols["sigma_r_km"].append(sig[run, i, :3].tolist())
                cols["sigma_v_km_per_s"].append(sig[run, i, 3:].tolist())
                cols["measurement"].append(str(res.status[run, i]))
                cols["nees"].append(float(res.nees[run, i]))
                cols["nis"].append(float(res.nis[run, i]))
    vec = pa.list_(pa.float64(), 3)
    types = {
        "method": pa.string(),
        "run": pa.int32(),
        "sample_id": pa.int64(),
        "episode": pa.int64(),
        "time_s": pa.float64(),
        "measurement": pa.string(),
        "nees": pa.float64(),
        "nis": pa.float64(),
    }
    return pa.table({k: pa.array(v, type=types.get(k, vec)) for k, v in cols.items()})


def _fmt(x, digits=3) -> str:
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{digits}g}"


def markdown(summary: dict, header: str) -> str:
    """The side-by-side table of ``summary.md``."""
    lines = [
        f"# nav-eval: {header}",
        "",
        "| method | CAD centre RMSE / p95 px | CAD radius RMSE / p95 px | position RMS % | velocity RMS % | "
        "paper pos / vel % | NEES in 95 % | NEES below / above | NIS in 95 % | NEES in 95 %, run-averaged* "
        "| used / rejected / none | ms per image |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m, s in summary.items():
        paper = PAPER.get(m)
        meas = s["measurements"]
        lines.append(
            f"| {m} | {_fmt(s['cad_center_error_px']['rmse'])} / {_fmt(s['cad_center_error_px']['p95'])} "
            f"| {_fmt(s['cad_radius_error_px']['rmse'])} / {_fmt(s['cad_radius_error_px']['p95'])} "
            f"| {_fmt(s['position_rms_percent'])} | {_fmt(s['velocity_rms_percent'])} "
            f"| {f'{paper[0]} / {paper[1]}' if paper else '-'} | {_fmt(s['nees_fraction_inside_95'])} "
            f"| {_fmt(s.get('nees_fraction_below_95'))} / {_fmt(s.get('nees_fraction_above_95'))} "
            f"| {_fmt(s['nis_fraction_inside_95'])} | {_fmt(s.get('nees_fraction_inside_95_run_averaged'))} "
            f"| {meas['used']} / {meas['rejected']} / {meas['none']} "
            f"| {_fmt(s['ms_per_image']['mean'])} |"
        )
    lines += [
        "",
        "Percent errors: 100 |x_est - x_true| / |x_true| per step over the steps with a valid image, RMS "
        "over all runs (REFERENCE section 1). NEES/NIS in 95 %: fraction of (run, step) values inside the "
        "two-sided 95 % chi-square interval of one run (6 and 3 degrees of freedom); below / above: outside it, "
        "too conservative / overconfident; NIS over every measurement offered, rejected ones included. "
        "*Run-averaged: Bar-Shalom's "
        "N-run test (mean over runs against chi2(N n) / N), which assumes independent runs; these runs share the "
        "images, so it rejects even a consistent filter (nav/consistency.py).",
    ]
    return "\n".join(lines) + "\n"


def _plots(evaluation: dict, frames: list, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    t_min = np.array([f.time_s for f in frames]) / 60.0
    r_true = np.array([f.r_true_km for f in frames])
    v_true = np.array([f.v_true_km_per_s for f in frames])
    for m, res in evaluation["results"].items():
        fig, axes = plt.subplots(3, 2, figsize=(11, 7), sharex=True)
        sig = np.sqrt(np.maximum(np.diagonal(res.cov[0], axis1=-2, axis2=-1), 0.0))
        for k in range(3):
            for col, (err, s, unit) in enumerate(
                ((res.r_est_km[0] - r_true, sig[:, :3], "km"), (res.v_est_km_per_s[0] - v_true, sig[:, 3:], "km/s"))
            ):
                ax = axes[k, col]
                ax.plot(t_min, err[:, k], lw=0.8, label="error")
                ax.plot(t_min, 3 * s[:, k], "r--", lw=0.6, label="3 sigma")
                ax.plot(t_min, -3 * s[:, k], "r--", lw=0.6)
                ax.set_ylabel(f"{'rv'[col]}_{'xyz'[k]} [{unit}]")
        axes[0, 0].legend(fontsize=7)
        axes[-1, 0].set_xlabel("time [min]")
        axes[-1, 1].set_xlabel("time [min]")
        fig.suptitle(f"{m}: filter errors (frame N, run 0) and 3-sigma bounds")
        fig.tight_layout()
        path = out / f"errors_{m}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path.name)
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for m, track in evaluation["tracks"].items():
        centre, radius = cad_errors(track, frames)
        axes[0].plot(t_min, centre, ".", ms=2, label=m)
        axes[1].plot(t_min, radius, ".", ms=2, label=m)
    axes[0].set_ylabel("centre error [px]")
    axes[1].set_ylabel("radius error [px]")
    axes[1].set_xlabel("time [min]")
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=7)
    fig.suptitle("CAD circle errors along the orbit")
    fig.tight_layout()
    fig.savefig(out / "cad_errors.png", dpi=90)
    plt.close(fig)
    written.append("cad_errors.png")
    return written


def write_report(evaluation: dict, frames: list, out_dir: Path, header: str, extra: dict | None = None) -> dict:
    """Write the report files into ``out_dir``; returns the summary dict written to ``summary.json``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"source": header, **(extra or {}), "methods": evaluation["summary"]}
    with atomic_path(out / "estimates.parquet") as tmp:
        pq.write_table(_table(evaluation, frames), tmp, compression="zstd")
    summary["plots"] = _plots(evaluation, frames, out)
    with atomic_path(out / "summary.json") as tmp:
        Path(tmp).write_text(json.dumps(summary, indent=2))
    with atomic_path(out / "summary.md") as tmp:
        Path(tmp).write_text(markdown(evaluation["summary"], header))
    return summary
