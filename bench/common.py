"""Shared benchmark plumbing: a results table printed with rich and written as JSON under bench/results/."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def report(name: str, title: str, columns: list[str], rows: list[dict], extra: dict | None = None) -> Path:
    """Print ``rows`` as a table and write ``bench/results/NAME.json``; returns the JSON path."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for c in columns:
        table.add_column(c)
    for r in rows:
        table.add_row(*[f"{r.get(c):.4g}" if isinstance(r.get(c), float) else str(r.get(c, "")) for c in columns])
    Console().print(table)
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps({"benchmark": name, "machine": machine(), "rows": rows, **(extra or {})}, indent=2))
    print(f"wrote {path}")
    return path


def calibration_fingerprint(directories: list[Path], methods: list[str], options, model_path: Path | None) -> dict:
    """What the calibration measurement pass depends on, stored with its pickle and compared on load: per calibration
    dataset its name, the sha256 of its ``manifest.json`` and its frame count (``n_samples``); the options the
    measurements read (``options.limb`` before its calibration, ``options.hough``, ``options.hough_tuned``; the
    star-tracker sigma is not one: the filter draws the attitude error, the measurements use the rendered estimated
    attitude); and, when ``cnn`` is measured, the sha256 of ``model_path``. The code version is not compared (remove
    the pickle after a measurement-code change)."""
    from dataclasses import asdict

    from marsopnav.datasets.shards import sha256_file

    datasets = []
    for d in directories:
        manifest = Path(d) / "manifest.json"
        datasets.append(
            {
                "name": Path(d).name,
                "manifest_sha256": sha256_file(manifest),
                "frames": int(json.loads(manifest.read_text()).get("n_samples", -1)),
            }
        )
    fingerprint = {
        "datasets": datasets,
        "options": {k: asdict(getattr(options, k)) for k in ("limb", "hough", "hough_tuned")},
    }
    if "cnn" in methods:
        fingerprint["cnn_model_sha256"] = sha256_file(Path(model_path)) if model_path is not None else None
    return fingerprint


def _refuse(path: Path, why: str):
    import sys

    print(f"{path}: {why}; remove it to remeasure", file=sys.stderr)
    sys.exit(2)


def load_calibration_cache(path: Path, fingerprint: dict, methods: list[str]) -> dict:
    """The calibration measurement pickle at ``path`` (:func:`calibration_measurements`), checked against
    ``fingerprint`` (:func:`calibration_fingerprint`) and required to hold every one of ``methods``; exits 2 naming
    the file and what differs when it is unreadable, lacks those keys or was measured on other inputs."""
    import pickle

    try:
        with open(path, "rb") as fh:
            cal = pickle.load(fh)
    except (
        OSError,
        pickle.UnpicklingError,
        EOFError,
        AttributeError,
        ImportError,
        IndexError,
        TypeError,
        ValueError,
    ) as exc:
        _refuse(path, f"not a readable calibration pickle ({type(exc).__name__}: {exc})")
    keys = ("frames", "fingerprint", "limb", "limb_options", "tracks")
    if not isinstance(cal, dict) or any(k not in cal for k in keys):
        have = sorted(cal) if isinstance(cal, dict) else type(cal).__name__
        _refuse(path, f"not a calibration pickle of this version (needs keys {', '.join(keys)}; has {have})")
    stored = cal["fingerprint"]
    for key in ("datasets", "options"):
        if stored.get(key) != fingerprint[key]:
            _refuse(path, f"measured with {key} {stored.get(key)}, not {fingerprint[key]}")
    missing = [m for m in methods if m not in cal["tracks"]]
    if missing:
        _refuse(path, f"no cached measurements for {', '.join(missing)}")
    if "cnn" in methods and stored.get("cnn_model_sha256") != fingerprint.get("cnn_model_sha256"):
        _refuse(
            path,
            f"cnn measured with the model of sha256 {stored.get('cnn_model_sha256')}, "
            f"not {fingerprint.get('cnn_model_sha256')}",
        )
    return cal


def calibration_measurements(
    directories: list[Path], methods: list[str], options, predictor, cache: Path | None, evaluated: Path | None = None
) -> tuple[list, dict, bool]:
    """The calibration measurement pass (``nav.evaluate.calibration_tracks``: the limb's calibration and every
    method's measurements of every frame of the pooled ``directories``), read from the pickle ``cache`` when it
    exists (:func:`load_calibration_cache`: exits 2 when it is stale, unreadable or lacks a method), measured and
    written to it otherwise (frames without their images). Shared by ``bench/nav.py --calibration-cache`` and
    ``bench/nav_calibration_cv.py --measurements``. Returns ``(frames, calibration_tracks' dict, from_cache)``."""
    import pickle
    from dataclasses import replace

    from marsopnav.nav.evaluate import calibration_tracks
    from marsopnav.nav.sequences import calibration_frames, check_calibration_setup

    model_path = None
    if "cnn" in methods:
        from marsopnav.model.inference import resolve_model_path

        model_path = getattr(predictor, "path", None) or resolve_model_path(None)
    fingerprint = calibration_fingerprint(directories, methods, options, model_path)
    if cache is not None and cache.exists():
        check_calibration_setup(directories, evaluated)
        cal = load_calibration_cache(cache, fingerprint, methods)
        return cal["frames"], cal, True
    frames = calibration_frames(directories, evaluated)
    cal = calibration_tracks(frames, methods, options, predictor)
    frames = [replace(f, image=None) for f in frames]
    if cache is not None:
        from marsopnav import git_commit

        cache.parent.mkdir(parents=True, exist_ok=True)
        with open(cache, "wb") as fh:
            pickle.dump({"frames": frames, "fingerprint": fingerprint, "git_commit": git_commit(), **cal}, fh)
    return frames, cal, False
