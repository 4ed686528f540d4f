"""MarsNet against issue 8's targets, on held-out episodes rendered with another seed than the training data.

Accuracy and calibration of the model (default: the shipped ``marsnet-lite``) on the valid samples of a dataset
(default ``out/heldout-t6``: ``marsopnav render paper-table6 --set job.seed=1006 ...``, see the README), for the
fp32 model on onnxruntime and OpenCV DNN and the int8 model beside it; for a model with the limb refinement also
the backbone's own coarse circle (what the network learned) beside the refined one (what the fit adds), and both
split by phase angle (thin crescents above 150 deg apart, and RMSE in phase bins); latency per 512 x 512 frame, batch
1, one thread, of onnxruntime, OpenCV DNN and the int8 model against OpenCV's HoughCircles with Basilisk's settings
(:func:`marsopnav.nav.hough.hough_circle`) on the same frames in the same run, interleaved so that a change of the
machine's load hits all alike, as wall time and as the calling thread's CPU time (both engines run single-threaded on
the calling thread, so its CPU time is what the call cost, free of the other processes' share of a loaded machine);
Hough's own accuracy on those frames for context; the training time and rate from the model card; with ``--also DIR``
the fp32 model's accuracy and calibration on further datasets (e.g. nav's ``out/paper-reference``).

Targets: centre and radius RMSE <= 0.5 px each; 1-sigma coverage within 5 points of 68.27 %, 2-sigma within 3
points of 95.45 %; onnxruntime no slower than HoughCircles. The RMSE and coverage verdicts on ``--data`` come with 95 %
intervals from an episode bootstrap (:func:`episode_bootstrap`: episodes resampled with replacement, since the frames
of one orbit are not independent), and a verdict is called firm only when the whole interval is on one side. For the
latency, the backbone alone (the graph cut at its coarse outputs, :func:`backbone_only`) is timed beside the rest, and
the verdict pairs each call with HoughCircles' on the same frame (the median over frames of each frame's median
CPU difference over its repeats, with an episode-bootstrap interval, :func:`paired_cpu`), since the load of a shared
machine moves the medians of separate runs by more than the margin.
Results go to ``bench/results/marsnet.json`` for the default ``--data``, else ``marsnet-<its name>.json``.

    .venv/bin/python bench/marsnet.py [--data out/heldout-t6] [--model MODEL.onnx] [--repeats 3] [--also DIR ...]
        [--bootstrap 2000]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import report

from marsopnav.model.calibration import COVERAGE_1SIGMA, COVERAGE_2SIGMA, calibration_summary
from marsopnav.model.data import LABELS, DatasetSamples, load_samples
from marsopnav.model.evaluate import predict_dataset
from marsopnav.model.inference import load_predictor, resolve_model_path
from marsopnav.nav.hough import HOUGH_SETS, hough_circle

ROOT = Path(__file__).resolve().parents[1]
RMSE_TARGET_PX = 0.5
COVERAGE_SLACK = (0.05, 0.03)


CRESCENT_DEG = 150.0
#: Phase bins (deg) of the RMSE table.
PHASE_BINS_DEG = (0.0, 60.0, 120.0, 150.0, 160.0, 180.0)


def accuracy(pred: dict, truth: np.ndarray, phase_deg: np.ndarray, coarse: bool = False) -> dict:
    """Errors and calibration of the predictions ``pred`` (a predictor's dict; its coarse circle with ``coarse``) over
    all frames, and over the frames below and above :data:`CRESCENT_DEG` of phase."""
    pre = "coarse_" if coarse else ""
    mean = np.stack([pred[pre + k] for k in LABELS], axis=1)
    sigma = np.stack([pred[f"{pre}sigma_{k}"] for k in LABELS], axis=1)
    err = mean - truth

    def stats(sel):
        if not sel.any():
            return {"frames": 0}
        e = err[sel]
        return {
            "frames": int(sel.sum()),
            "rmse_px": np.sqrt(np.mean(e**2, axis=0)).tolist(),
            "median_abs_px": np.median(np.abs(e), axis=0).tolist(),
            "p95_abs_px": np.percentile(np.abs(e), 95, axis=0).tolist(),
            **calibration_summary(e, 2 * np.log(sigma[sel])),
        }

    low = phase_deg <= CRESCENT_DEG
    bins = {}
    for lo, hi in zip(PHASE_BINS_DEG[:-1], PHASE_BINS_DEG[1:]):
        sel = (phase_deg > lo) & (phase_deg <= hi)
        if sel.any():
            bins[f"{lo:g}-{hi:g}"] = {
                "frames": int(sel.sum()),
                "rmse_px": np.sqrt(np.mean(err[sel] ** 2, axis=0)).tolist(),
            }
    return {
        **stats(np.ones(len(err), bool)),
        "phase_le_150": stats(low),
        "phase_gt_150": stats(~low),
        "phase_bins_deg": bins,
    }


def accuracy_row(method: str, acc: dict) -> dict:
    """One table row (x / y / r joined) of :func:`accuracy`'s result, which it keeps under ``detail``."""
    row = {"method": method}
    for i, k in enumerate(("x", "y", "r")):
        row[f"rmse_{k}_px"] = acc["rmse_px"][i]
    row["median_px"] = " / ".join(f"{v:.2f}" for v in acc["median_abs_px"])
    row["p95_px"] = " / ".join(f"{v:.2f}" for v in acc["p95_abs_px"])
    for n in (1, 2):
        row[f"in{n}sig_%"] = " / ".join(f"{100 * c:.1f}" for c in acc[f"within_{n}_sigma"])
    row["nll"] = " / ".join(f"{v:.2f}" for v in acc["nll"])
    if acc["phase_le_150"]["frames"]:
        row["rmse_phase<=150"] = " / ".join(f"{v:.2f}" for v in acc["phase_le_150"]["rmse_px"])
    if acc["phase_gt_150"]["frames"]:
        row["rmse_phase>150"] = " / ".join(f"{v:.2f}" for v in acc["phase_gt_150"]["rmse_px"])
    row["detail"] = acc
    return row


def episode_resamples(episodes, resamples: int = 2000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The episode bootstrap's draws: each frame's episode index ``(N,)`` (``episodes`` ``(N,)`` or ``(N, k)`` keys)
    and, per resample, how often each episode is drawn (``(resamples, episodes)`` floats, a multinomial over the
    episodes with replacement, seeded)."""
    keys, inverse = np.unique(np.asarray(episodes), axis=0, return_inverse=True)
    n_ep = len(keys)
    counts = np.random.default_rng(seed).multinomial(n_ep, np.full(n_ep, 1.0 / n_ep), size=resamples).astype(float)
    return inverse.reshape(-1), counts


def episode_bootstrap(err: np.ndarray, sigma: np.ndarray, episodes, resamples: int = 2000, seed: int = 0) -> dict:
    """95 % intervals (2.5th and 97.5th percentiles) of the RMSE and of the 1- and 2-sigma coverages per output
    (``err``, ``sigma`` ``(N, 3)`` px), resampling whole episodes (``episodes`` ``(N,)`` keys) with replacement
    ``resamples`` times (seeded): each resample is a multinomial count per episode applied to the episodes' sums."""
    inverse, counts = episode_resamples(episodes, resamples, seed)
    n_ep = counts.shape[1]
    z = np.abs(err) / sigma
    per_ep = lambda v: np.stack([np.bincount(inverse, weights=v[:, k], minlength=n_ep) for k in range(3)], 1)  # noqa: E731
    sq, in1, in2 = per_ep(err**2), per_ep((z <= 1.0).astype(float)), per_ep((z <= 2.0).astype(float))
    frames = np.bincount(inverse, minlength=n_ep).astype(float)
    total = counts @ frames
    stats = {
        "rmse_px": np.sqrt((counts @ sq) / total[:, None]),
        "within_1_sigma": (counts @ in1) / total[:, None],
        "within_2_sigma": (counts @ in2) / total[:, None],
    }
    out = {k: np.percentile(v, [2.5, 97.5], axis=0).T.tolist() for k, v in stats.items()}
    return {"episodes": int(n_ep), "resamples": int(resamples), **out}


def verdict(lo: float, hi: float, ok_lo: float, ok_hi: float) -> str:
    """``met`` / ``missed`` when the interval [lo, hi] lies wholly inside / outside [ok_lo, ok_hi], else
    ``undecided``."""
    if ok_lo <= lo and hi <= ok_hi:
        return "met"
    if hi < ok_lo or lo > ok_hi:
        return "missed"
    return "undecided"


def backbone_only(model_path: Path, out_dir: Path) -> Path:
    """The model's graph cut at the backbone's coarse outputs (``onnx.utils.extract_model``), for timing the
    backbone alone (onnxruntime runs every node of a graph whatever outputs are asked for)."""
    from onnx.utils import extract_model

    from marsopnav.model.export import COARSE_OUTPUT_NAMES, INPUT_NAME

    out = out_dir / (model_path.stem + "-backbone.onnx")
    extract_model(str(model_path), str(out), [INPUT_NAME], list(COARSE_OUTPUT_NAMES))
    return out


def no_limb_frames(predictor, directory) -> dict:
    """The refined against the coarse sigmas on the dataset's invalid frames (no lit limb: Mars in shadow or out of
    view), where the refinement has nothing to measure and must return the backbone's sigmas."""
    if not predictor.refines:
        return {"frames": sum(not lab["valid"] for _, lab in DatasetSamples(directory, valid_only=False))}
    everything = predict_dataset(predictor, directory, valid_only=False)
    invalid = ~np.asarray(everything["valid"], bool)
    frames = int(invalid.sum())
    if not frames:
        return {"frames": 0}
    pred = {k: np.asarray(v)[invalid] for k, v in everything.items() if "sigma" in k}
    sig = np.stack([pred[f"sigma_{k}"] for k in LABELS], axis=1)
    coarse = np.stack([pred[f"coarse_sigma_{k}"] for k in LABELS], axis=1)
    return {
        "frames": frames,
        "median_sigma_px": np.median(sig, axis=0).tolist(),
        "median_coarse_sigma_px": np.median(coarse, axis=0).tolist(),
        "min_sigma_over_coarse": np.min(sig / coarse, axis=0).tolist(),
        "frames_sigma_ge_0.999_coarse": int(np.all(sig >= 0.999 * coarse, axis=1).sum()),
    }


def latencies(runners: dict, images: np.ndarray, repeats: int) -> dict:
    """Median and 90th percentile wall ms per frame of each runner and the median CPU ms of the calling thread,
    frames interleaved across runners, the runners' order rotated from frame to frame: each runs first, second, ...
    equally often (with a fixed order a runner's place in it biased its time: two copies of the same model timed one
    after the other differed by 0.09 ms per frame, 95 % interval 0.05-0.13, at a load of 11 on the 2-core machine).
    Also returns each runner's CPU ms per call, the calls in the same order for every runner (so call ``i`` of two
    runners is the same frame at nearly the same moment: :func:`paired_cpu`)."""
    times = {k: [] for k in runners}
    cpu = {k: [] for k in runners}
    names = list(runners)
    for r in range(repeats):
        for j, im in enumerate(images):
            k = (j + r) % len(names)
            for name in names[k:] + names[:k]:
                fn = runners[name]
                t0, c0 = time.perf_counter(), time.thread_time()
                fn(im)
                cpu[name].append((time.thread_time() - c0) * 1e3)
                times[name].append((time.perf_counter() - t0) * 1e3)
    summary = {
        k: {
            "median_ms": float(np.median(v)),
            "p90_ms": float(np.percentile(v, 90)),
            "cpu_median_ms": float(np.median(cpu[k])),
            "calls": len(v),
        }
        for k, v in times.items()
    }
    return summary, {k: np.asarray(v) for k, v in cpu.items()}


def paired_cpu(a_ms, b_ms, episodes, resamples: int = 2000, seed: int = 0) -> dict:
    """The median over frames of each frame's median over its repeats of ``a - b`` (CPU ms of two runners on the same
    call, :func:`latencies`: ``repeats`` passes over the frames, so ``(repeats * frames,)`` in pass order; each call
    paired with the other runner's on the same frame at nearly the same moment, which takes out the load's drift),
    with a 95 % episode-bootstrap interval (:func:`episode_resamples` over the frames' ``episodes`` keys: the repeats
    of one frame, and the frames of one orbit, share their content-dependent cost, so they are not resampled apart),
    and the verdict on "a no slower than b": ``met`` when the whole interval is at or below 0, ``missed`` when above,
    else ``undecided``."""
    inverse, counts = episode_resamples(episodes, resamples, seed)
    d = np.asarray(a_ms) - np.asarray(b_ms)
    if d.size % len(inverse):
        raise ValueError(f"paired_cpu: {d.size} calls are not a whole number of passes over {len(inverse)} frames")
    per_frame = np.median(d.reshape(-1, len(inverse)), axis=0)
    weights = counts[:, inverse].astype(int)  # each frame drawn as often as its episode
    lo, hi = np.percentile([np.median(np.repeat(per_frame, w)) for w in weights], [2.5, 97.5])
    return {
        "median_diff_ms": float(np.median(per_frame)),
        "interval_95_ms": [float(lo), float(hi)],
        "statistic": "median over frames of the per-frame median over repeats of the paired CPU difference",
        "calls": int(d.size),
        "frames": int(len(inverse)),
        "episodes": int(counts.shape[1]),
        "verdict": verdict(lo, hi, -np.inf, 0.0),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT / "out" / "heldout-t6"))
    ap.add_argument("--model", default=None, help="ONNX model (default: the shipped marsnet-lite)")
    ap.add_argument("--repeats", type=int, default=3, help="latency passes over the frames")
    ap.add_argument("--latency-frames", type=int, default=64)
    ap.add_argument("--also", nargs="*", default=[], help="further datasets for the fp32 model's accuracy")
    ap.add_argument("--bootstrap", type=int, default=2000, help="episode-bootstrap resamples of the verdicts")
    args = ap.parse_args()

    import cv2

    model_path = resolve_model_path(args.model)
    samples = load_samples([args.data])
    images = np.stack(samples.images)
    truth = samples.labels
    print(
        f"{len(images)} valid held-out frames ({samples.skipped[0]} invalid skipped) from {args.data}; "
        f"model {model_path}; load average {os.getloadavg()[0]:.1f}"
    )

    rows = []
    phase = samples.meta["phase_deg"]
    int8_path = model_path.with_name(model_path.stem + "-int8.onnx")
    variants = [("onnxruntime fp32", model_path, "onnxruntime"), ("opencv fp32", model_path, "opencv")]
    if int8_path.is_file():
        variants.append(("onnxruntime int8", int8_path, "onnxruntime"))
    predictors, preds = {}, {}
    for name, path, engine in variants:
        predictors[name] = load_predictor(path, engine=engine, threads=1)
        both = predictors[name].refines and engine == "onnxruntime"
        pred = predictors[name].predict(images, coarse=both)  # one pass: the refined and (both) the coarse circle
        preds[name] = pred
        for coarse in (False, True) if both else (False,):
            acc = accuracy(pred, truth, phase, coarse=coarse)
            rows.append(accuracy_row(name + (" coarse (backbone only)" if coarse else ""), acc))

    fp32_pred = preds["onnxruntime fp32"]
    episodes = np.stack([np.asarray(samples.meta["dataset"]), np.asarray(samples.meta["episode"])], 1)  # (N, 2)
    err = np.stack([fp32_pred[k] for k in LABELS], 1) - truth
    sig = np.stack([fp32_pred[f"sigma_{k}"] for k in LABELS], 1)
    boot = episode_bootstrap(err, sig, episodes, args.bootstrap)

    hough = []
    for im in images:
        c = hough_circle(im, HOUGH_SETS["basilisk"])
        hough.append([np.nan] * 3 if c is None else list(c))
    hough = np.asarray(hough)
    found = np.isfinite(hough[:, 0])
    herr = hough[found] - truth[found]
    rows.append(
        {
            "method": "HoughCircles (basilisk)",
            **{f"rmse_{k}_px": float(np.sqrt(np.mean(herr[:, i] ** 2))) for i, k in enumerate(("x", "y", "r"))},
            "detail": {"found_fraction": float(found.mean())},
        }
    )

    ort_fp32 = predictors["onnxruntime fp32"]
    no_limb = no_limb_frames(ort_fp32, args.data)
    for directory in args.also:
        other = load_samples([directory])
        acc = accuracy(ort_fp32.predict(np.stack(other.images)), other.labels, other.meta["phase_deg"])
        rows.append(accuracy_row(f"onnxruntime fp32 on {Path(directory).name} ({len(other.labels)} frames)", acc))

    cv2.setNumThreads(1)
    # Spread over the dataset (the first frames are a few episodes), so the episode bootstrap has episodes to draw.
    lat_idx = np.unique(np.linspace(0, len(images) - 1, min(args.latency_frames, len(images))).round().astype(int))
    lat_frames = images[lat_idx]
    runners = {name: (lambda im, p=p: p.predict(im)) for name, p in predictors.items()}
    runners["HoughCircles (basilisk)"] = lambda im: hough_circle(im, HOUGH_SETS["basilisk"])
    if predictors["onnxruntime fp32"].refines:
        import tempfile

        import onnxruntime as ort

        from marsopnav.model.export import COARSE_OUTPUT_NAMES, INPUT_NAME
        from marsopnav.model.inference import Predictor

        tmp = tempfile.TemporaryDirectory()
        opts = ort.SessionOptions()
        opts.intra_op_num_threads, opts.inter_op_num_threads = 1, 1
        sess = ort.InferenceSession(
            str(backbone_only(model_path, Path(tmp.name))), opts, providers=["CPUExecutionProvider"]
        )
        # Through the same Predictor.predict wrapper as the full model's row (input checks, float64 outputs, sigma
        # dict), so the two rows differ by the refinement alone.
        backbone = Predictor(
            model_path,
            "onnxruntime",
            ort_fp32.config,
            lambda x, coarse=False: sess.run(list(COARSE_OUTPUT_NAMES), {INPUT_NAME: x}),
        )
        runners["onnxruntime fp32, backbone only"] = lambda im: backbone.predict(im)
    for p in predictors.values():  # first calls allocate
        p.predict(lat_frames[0])
    lat, lat_cpu = latencies(runners, lat_frames, args.repeats)
    paired = {
        name: paired_cpu(lat_cpu[name], lat_cpu["HoughCircles (basilisk)"], episodes[lat_idx], args.bootstrap)
        for name in ("onnxruntime fp32", "onnxruntime fp32, backbone only")
        if name in lat_cpu
    }
    for r in rows:
        r.update(lat.get(r["method"], {}))
    if "onnxruntime fp32, backbone only" in lat:
        rows.append({"method": "onnxruntime fp32, backbone only", **lat["onnxruntime fp32, backbone only"]})

    card_path = (
        model_path.with_name("model_card.json")
        if model_path.name == "model.onnx"
        else model_path.with_name(model_path.stem + ".model_card.json")
    )
    card = json.loads(card_path.read_text()) if card_path.is_file() else {}
    training = card.get("training", {})
    fp32 = rows[0]
    cov = [fp32["detail"]["within_1_sigma"], fp32["detail"]["within_2_sigma"]]
    targets = {
        "rmse_le_0.5px": {k: fp32[f"rmse_{k}_px"] <= RMSE_TARGET_PX for k in ("x", "y", "r")},
        "within_1_sigma_68_pm_5": {
            k: abs(cov[0][i] - COVERAGE_1SIGMA) <= COVERAGE_SLACK[0] for i, k in enumerate(("x", "y", "r"))
        },
        "within_2_sigma_95_pm_3": {
            k: abs(cov[1][i] - COVERAGE_2SIGMA) <= COVERAGE_SLACK[1] for i, k in enumerate(("x", "y", "r"))
        },
        "episode_bootstrap_95": {
            "rmse_le_0.5px": {
                k: verdict(*boot["rmse_px"][i], 0.0, RMSE_TARGET_PX) for i, k in enumerate(("x", "y", "r"))
            },
            "within_1_sigma_68_pm_5": {
                k: verdict(
                    *boot["within_1_sigma"][i], COVERAGE_1SIGMA - COVERAGE_SLACK[0], COVERAGE_1SIGMA + COVERAGE_SLACK[0]
                )
                for i, k in enumerate(("x", "y", "r"))
            },
            "within_2_sigma_95_pm_3": {
                k: verdict(
                    *boot["within_2_sigma"][i], COVERAGE_2SIGMA - COVERAGE_SLACK[1], COVERAGE_2SIGMA + COVERAGE_SLACK[1]
                )
                for i, k in enumerate(("x", "y", "r"))
            },
        },
        "onnxruntime_not_slower_than_hough": lat["onnxruntime fp32"]["median_ms"]
        <= lat["HoughCircles (basilisk)"]["median_ms"],
        "onnxruntime_not_slower_than_hough_cpu_time": lat["onnxruntime fp32"]["cpu_median_ms"]
        <= lat["HoughCircles (basilisk)"]["cpu_median_ms"],
        "onnxruntime_not_slower_than_hough_cpu_time_paired": paired["onnxruntime fp32"]["verdict"],
    }
    columns = [
        "method",
        "rmse_x_px",
        "rmse_y_px",
        "rmse_r_px",
        "median_px",
        "p95_px",
        "in1sig_%",
        "in2sig_%",
        "nll",
        "rmse_phase<=150",
        "rmse_phase>150",
        "median_ms",
        "p90_ms",
        "cpu_median_ms",
    ]
    default_data = Path(args.data).resolve() == (ROOT / "out" / "heldout-t6").resolve()
    report(
        "marsnet" if default_data else f"marsnet-{Path(args.data).name}",
        "MarsNet, held-out Table 6 episodes (coverage x / y / r; ms per frame, batch 1, 1 thread: wall, thread CPU)",
        columns,
        rows,
        {
            "data": str(Path(args.data).resolve()),
            "model": str(model_path),
            "samples": int(len(images)),
            "load_average": os.getloadavg(),
            "targets": targets,
            "training": {k: training.get(k) for k in ("seconds", "images_per_s", "device", "threads", "epochs_run")},
            "training_init_run": {
                k: (training.get("init_run") or {}).get(k) for k in ("epochs_run", "seconds", "images_per_s", "best")
            },
            "training_samples": card.get("split", {}).get("train_samples"),
            "frames_phase_le_150": int((phase <= CRESCENT_DEG).sum()),
            "refinement": card.get("refinement"),
            "no_limb_frames": no_limb,
            "cpu_minus_hough_paired": paired,
            "episode_bootstrap_95": boot,
        },
    )
    print("frames without a limb (invalid), onnxruntime fp32:", json.dumps(no_limb))
    for r in rows:
        bins = r.get("detail", {}).get("phase_bins_deg")
        if bins:
            print(
                f"RMSE x / y / r px by phase, {r['method']}: "
                + "; ".join(
                    f"{k} deg ({v['frames']}) " + " / ".join(f"{e:.2f}" for e in v["rmse_px"]) for k, v in bins.items()
                )
            )
    print(
        f"episode bootstrap ({boot['episodes']} episodes, {boot['resamples']} resamples), 95 % intervals, x / y / r: "
        + "; ".join(
            f"{name} " + " / ".join(f"{scale * lo:.2f}-{scale * hi:.2f}" for lo, hi in boot[key])
            for key, name, scale in (
                ("rmse_px", "RMSE px", 1.0),
                ("within_1_sigma", "within 1 sigma %", 100.0),
                ("within_2_sigma", "within 2 sigma %", 100.0),
            )
        )
    )
    for name, p in paired.items():
        print(
            f"CPU ms per frame, {name} minus HoughCircles on the same frame: median {p['median_diff_ms']:+.3f} "
            f"(95 % {p['interval_95_ms'][0]:+.3f} to {p['interval_95_ms'][1]:+.3f}, episode bootstrap; "
            f"{p['calls']} calls = {p['frames']} frames "
            f"x repeats, {p['episodes']} episodes): {p['verdict']}"
        )
    print("targets:", json.dumps(targets))
    init_run = training.get("init_run") or {}
    if init_run.get("seconds") is not None:
        print(
            f"the weights' training (--init run): {init_run['epochs_run']} epochs in {init_run['seconds']:.0f} s, "
            f"{init_run['images_per_s']:.0f} images/s, best epoch {(init_run.get('best') or {}).get('epoch')}"
        )
    if training.get("seconds") is not None and training.get("images_per_s") is not None:
        print(
            f"training: {training.get('seconds', float('nan')):.0f} s on {training.get('device')} "
            f"({training.get('threads')} threads), {training.get('images_per_s', float('nan')):.0f} images/s, "
            f"{training.get('epochs_run')} epochs"
        )


if __name__ == "__main__":
    main()
