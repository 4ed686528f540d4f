"""``nav_eval``: the navigation evaluation as one Python call (the ``marsopnav nav-eval`` command is a thin layer).

See :mod:`marsopnav.nav.evaluate` for what is measured and filtered and :mod:`marsopnav.nav.report` for the files.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path


def nav_eval(
    seq_dir,
    report,
    method: str = "all",
    runs: int = 1,
    seed: int = 0,
    model=None,
    noise_sf: float = 1.0,
    limb_offset_px: float | None = None,
    calibration=None,
    limit: int | None = None,
    progress=None,
) -> dict:
    """Evaluate every requested method on the sequences of ``seq_dir`` and write the report into ``report``.

    ``method``: ``hough``, ``hough-paper``, ``hough-tuned``, ``limb``, ``cnn`` (comma-separated) or ``all``
    (``cnn`` only when a model is available); ``model``: an ONNX file for ``cnn`` (default: the shipped one);
    ``calibration``: a dataset (or a list of datasets, pooled) of sequences of other orbits with known truth (same
    camera and sensor, e.g. ``bench/nav-calib-seq-*.toml``) on which the limb detector's edge offset and every
    method's error model are measured (:func:`marsopnav.nav.evaluate.calibrate`; without it each method is filtered
    with its own covariance as white noise); ``limb_offset_px`` sets the limb's edge offset directly.
    ``progress(stage, total)`` returns a callable advanced once per frame (``None``: silent). Returns the summary
    written to ``summary.json``; errors are :class:`marsopnav.scenes.errors.MarsOpNavError` subclasses naming the
    problem.
    """
    from .cnn import cnn_for_dataset
    from .evaluate import EvalOptions, calibrate, evaluate, parse_methods
    from .report import write_report
    from .sequences import calibration_frames, check_sequences, count_frames, iter_frames
    from .ukf import UKFOptions

    seq_dir = Path(seq_dir)
    job = check_sequences(seq_dir)
    methods, predictor, cnn_status = cnn_for_dataset(
        parse_methods(method, cnn_available=True), seq_dir, str(model) if model else None, required=method != "all"
    )
    sigma_deg = float(job.get("attitude", {}).get("star_tracker_sigma_deg", 1.0 / 3600.0))
    options = EvalOptions(
        runs=runs, seed=seed, star_tracker_sigma_deg=sigma_deg, ukf=replace(UKFOptions(), noise_sf=noise_sf)
    ).check()
    calibrated = None
    if calibration is not None:
        calibration = [calibration] if isinstance(calibration, (str, Path)) else list(calibration)
        calibrated = calibrate(calibration_frames(calibration, seq_dir), methods, options, predictor)
        options = replace(options, limb=calibrated["limb_options"], error_models=calibrated["models"])
    if limb_offset_px is not None:
        options = replace(options, limb=replace(options.limb, edge_offset_px=float(limb_offset_px)).check())
    total = count_frames(seq_dir) if limit is None else min(limit, count_frames(seq_dir))
    step = progress("reading", total) if progress else None
    frames = []
    for f in iter_frames(seq_dir, limit):
        frames.append(f)
        if step:
            step()
    step = progress(f"measuring ({', '.join(methods)})", len(frames)) if progress else None
    evaluation = evaluate(frames, methods, options, predictor, progress=step)
    extra = {
        "job": job.get("name"),
        "runs": runs,
        "seed": seed,
        "noise_sf": noise_sf,
        "limb_edge_offset_px": options.limb.edge_offset_px,
        "calibration": None
        if calibrated is None
        else {
            "dataset": [str(c) for c in calibration],
            "limb": calibrated["limb"],
            "error_models": {m: e.to_dict() for m, e in calibrated["models"].items()},
        },
        "cnn": cnn_status,
    }
    return write_report(evaluation, frames, Path(report), str(seq_dir), extra)
