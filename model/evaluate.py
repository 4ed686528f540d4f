"""Evaluating a model on a dataset directory: errors, their dependence on the geometry and the noise, and calibration.

Errors are prediction minus truth (the CAD circle labels), px, over the valid samples. Reported per output (x, y,
r): RMSE, median and 95th percentile of the absolute error; the same RMSE in quantile bins of ``range_km``,
``phase_deg`` and each dispersed ``drawn.*`` parameter that varies in the data (Table 6: the Basilisk noise
parameters ``gaussian``, ``hot_dead``, ``cosmic_rays``, ``blur``, and the orbit draws); calibration
(:mod:`marsopnav.model.calibration`): the fractions within 1 and 2 predicted sigma, the z-score histogram and the
NLL. Written as ``report.json``, ``summary.md`` and PNG plots in the report directory.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from marsopnav.renderer.imageio import atomic_path, write_json

from .calibration import COVERAGE_1SIGMA, COVERAGE_2SIGMA, calibration_summary
from .data import LABELS, DatasetSamples, to_grey
from .inference import load_predictor

N_BINS = 5


def predict_dataset(predictor, directory, valid_only: bool = True, batch: int = 32, progress=None) -> dict:
    """Predictions over a dataset directory: a dict of ``(N,)`` arrays (the predictor's keys, the labels as
    ``true_*``, ``sample_id``, ``valid``, ``range_km``, ``phase_deg``, the ``drawn.*`` columns, ``latency_ms``; with a
    refining model also the backbone's ``coarse_*``). Frames of another sensor than the model's are refused
    (:class:`marsopnav.model.errors.SensorMismatchError`, exit 2) before anything is predicted."""
    samples = DatasetSamples(directory, valid_only=valid_only)
    rows: dict[str, list] = {}
    images, labs = [], []
    checked = set()

    def flush():
        if not images:
            return
        t0 = time.perf_counter()
        pred = predictor.predict(np.stack(images), coarse=predictor.refines)  # one pass gives both circles
        ms = (time.perf_counter() - t0) * 1e3 / len(images)
        for k, v in pred.items():
            rows.setdefault(k, []).extend(v.tolist())
        rows.setdefault("latency_ms", []).extend([ms] * len(images))
        for lab in labs:
            for k in ("sample_id", "valid", "range_km", "phase_deg", *samples.drawn):
                rows.setdefault(k, []).append(lab.get(k))
            for k in LABELS:
                rows.setdefault(f"true_{k}", []).append(lab[k])
        if progress is not None:
            progress(len(images))
        images.clear()
        labs.clear()

    for image, lab in samples:
        sensor = (lab["sensor_mode"], lab["sensor"])
        if sensor not in checked:
            predictor.check_sensor(*sensor, where=f"{directory}: sample {lab['sample_id']}")
            checked.add(sensor)
        images.append(to_grey(image) if np.ndim(image) == 3 else np.asarray(image))
        labs.append(lab)
        if len(images) == batch:
            flush()
    flush()
    out = {k: np.asarray([np.nan if v is None else v for v in vals]) for k, vals in rows.items()}
    out["skipped_invalid"] = samples.skipped
    return out


def error_stats(err: np.ndarray) -> dict:
    """RMSE, median and 95th percentile of ``|err|`` per output of an ``(N, 3)`` array (px)."""
    a = np.abs(err)
    return {
        "rmse_px": dict(zip(LABELS, np.sqrt(np.mean(err**2, axis=0)).tolist())),
        "median_abs_px": dict(zip(LABELS, np.median(a, axis=0).tolist())),
        "p95_abs_px": dict(zip(LABELS, np.percentile(a, 95, axis=0).tolist())),
    }


def binned_rmse(values: np.ndarray, err: np.ndarray, n_bins: int = N_BINS) -> dict | None:
    """RMSE per output in quantile bins of ``values`` ``(N,)``; None when the values do not vary."""
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v)
    if ok.sum() < 2 or np.ptp(v[ok]) == 0:
        return None
    edges = np.unique(np.quantile(v[ok], np.linspace(0, 1, n_bins + 1)))
    which = np.clip(np.searchsorted(edges, v[ok], side="right") - 1, 0, len(edges) - 2)
    e = err[ok]
    bins = []
    for b in range(len(edges) - 1):
        sel = which == b
        if sel.any():
            bins.append(
                {
                    "low": float(edges[b]),
                    "high": float(edges[b + 1]),
                    "count": int(sel.sum()),
                    "rmse_px": dict(zip(LABELS, np.sqrt(np.mean(e[sel] ** 2, axis=0)).tolist())),
                }
            )
    return {"bins": bins}


def evaluate(directory, model=None, report_dir=None, engine: str = "onnxruntime", progress=None) -> dict:
    """Evaluate ``model`` (default: the shipped one) on ``directory``; write the report when ``report_dir`` is given."""
    predictor = load_predictor(model, engine=engine)
    pred = predict_dataset(predictor, directory, progress=progress)
    truth = np.stack([pred[f"true_{k}"] for k in LABELS], axis=1)
    mean = np.stack([pred[k] for k in LABELS], axis=1)
    sigma = np.stack([pred[f"sigma_{k}"] for k in LABELS], axis=1)
    err = mean - truth
    coarse = None
    if predictor.refines:  # the backbone's circle before the limb refinement, for comparison
        coarse_err = np.stack([pred[f"coarse_{k}"] for k in LABELS], axis=1) - truth
        coarse_sigma = np.stack([pred[f"coarse_sigma_{k}"] for k in LABELS], axis=1)
        coarse = {**error_stats(coarse_err), "calibration": calibration_summary(coarse_err, 2 * np.log(coarse_sigma))}
    report = {
        "dataset": str(Path(directory).resolve()),
        "model": str(predictor.path),
        "engine": predictor.engine,
        "samples": int(len(err)),
        "skipped_invalid": int(pred["skipped_invalid"]),
        **error_stats(err),
        "calibration": {
            **calibration_summary(err, 2 * np.log(sigma)),
            "gaussian_within_1_sigma": COVERAGE_1SIGMA,
            "gaussian_within_2_sigma": COVERAGE_2SIGMA,
        },
        "latency_ms_per_image": float(np.mean(pred["latency_ms"])),
        "coarse": coarse,
        "binned": {},
    }
    for key in ["range_km", "phase_deg", *sorted(k for k in pred if k.startswith("drawn."))]:
        b = binned_rmse(pred[key], err)
        if b is not None:
            report["binned"][key] = b
    if report_dir is not None:
        out = Path(report_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "report.json", report)
        _plots(out, report, err / sigma)
        with atomic_path(out / "summary.md") as tmp:
            tmp.write_text(summary_markdown(report))
    return report


def summary_markdown(report: dict) -> str:
    cal = report["calibration"]
    lines = [
        "# MarsNet evaluation",
        "",
        f"- dataset: `{report['dataset']}` ({report['samples']} valid samples, "
        f"{report['skipped_invalid']} invalid skipped)",
        f"- model: `{report['model']}` on {report['engine']}",
        f"- latency: {report['latency_ms_per_image']:.2f} ms per image (batches of 32)",
        "",
        "| output | RMSE px | median px | p95 px | within 1 sigma | within 2 sigma | NLL |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, k in enumerate(LABELS):
        lines.append(
            f"| {k} | {report['rmse_px'][k]:.3f} | {report['median_abs_px'][k]:.3f} | "
            f"{report['p95_abs_px'][k]:.3f} | {100 * cal['within_1_sigma'][i]:.1f} % | "
            f"{100 * cal['within_2_sigma'][i]:.1f} % | {cal['nll'][i]:.3f} |"
        )
    if report.get("coarse"):
        c, cc = report["coarse"], report["coarse"]["calibration"]
        for i, k in enumerate(LABELS):
            lines.append(
                f"| {k}, coarse (before the limb refinement) | {c['rmse_px'][k]:.3f} | {c['median_abs_px'][k]:.3f} | "
                f"{c['p95_abs_px'][k]:.3f} | {100 * cc['within_1_sigma'][i]:.1f} % | "
                f"{100 * cc['within_2_sigma'][i]:.1f} % | {cc['nll'][i]:.3f} |"
            )
    lines += [
        "",
        f"Gaussian: {100 * COVERAGE_1SIGMA:.1f} % within 1 sigma, {100 * COVERAGE_2SIGMA:.1f} % within 2.",
        "",
    ]
    for key, b in report["binned"].items():
        lines += [f"## RMSE by {key}", "", "| bin | count | x px | y px | r px |", "|---|---|---|---|---|"]
        for row in b["bins"]:
            r = row["rmse_px"]
            lines.append(
                f"| {row['low']:.4g} - {row['high']:.4g} | {row['count']} | {r[LABELS[0]]:.3f} | "
                f"{r[LABELS[1]]:.3f} | {r[LABELS[2]]:.3f} |"
            )
        lines.append("")
    return "\n".join(lines) + "\n"


def _plots(out: Path, report: dict, z: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def save(fig, name):
        fig.tight_layout()
        with atomic_path(out / name) as tmp:
            fig.savefig(tmp, dpi=90, format="png")
        plt.close(fig)

    fig, ax = plt.subplots(1, 3, figsize=(12, 3.4))
    grid = np.linspace(-5, 5, 201)
    for i, k in enumerate(LABELS):
        ax[i].hist(np.clip(z[:, i], -5, 5), bins=40, range=(-5, 5), density=True, alpha=0.7)
        ax[i].plot(grid, np.exp(-0.5 * grid**2) / np.sqrt(2 * np.pi), "k-", lw=1)
        ax[i].set(title=f"z = error / sigma: {k}", xlabel="z")
    save(fig, "z_histogram.png")
    for key, b in report["binned"].items():
        fig, ax = plt.subplots(figsize=(5, 3.4))
        mid = [0.5 * (r["low"] + r["high"]) for r in b["bins"]]
        for k in LABELS:
            ax.plot(mid, [r["rmse_px"][k] for r in b["bins"]], "o-", label=k)
        ax.set(xlabel=key, ylabel="RMSE, px", title=f"error by {key}")
        ax.legend()
        save(fig, f"rmse_by_{key.replace('.', '_')}.png")
