"""The measurement methods' errors on rendered frames with known truth (a factory dataset, e.g. ``vmc-sim2real``).

:func:`methods_on_renders` reads each valid sample of a dataset, demosaics a Bayer image by the same path as the
real frame (:func:`marsopnav.fidelity.realframe.demosaic`), runs the methods of
:func:`marsopnav.fidelity.report.methods_on_frame` (the sample's own attitude standing for the star tracker's) and
compares each with the sample's CAD circle label. Together with the errors on the real frame and on its twin
(``marsopnav twin``), this is the sim-to-real comparison of issue 10, part 4.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from marsopnav.datasets.loader import ShardDataset
from marsopnav.renderer.config_schema import CameraConfig
from marsopnav.scenes.constants import MARS_RADII_KM
from marsopnav.scenes.ephemeris import parse_utc
from marsopnav.scenes.errors import UserInputError
from marsopnav.scenes.orientation import dcm_body_from_inertial

from .realframe import demosaic
from .report import method_errors, methods_on_frame

LABELS = (
    "sample_id",
    "center_x_px",
    "center_y_px",
    "radius_px",
    "valid",
    "dcm_cn",
    "sun_direction_cam",
    "epoch_utc",
    "disk_in_frame",
)


def dataset_intrinsics(directory: Path):
    """The pinhole intrinsics of a dataset's camera (its job's ``[camera]`` table in ``manifest.json``)."""
    manifest = Path(directory) / "manifest.json"
    if not manifest.is_file():
        raise UserInputError(f"{directory}: no manifest.json (not a dataset written by `marsopnav render`)")
    cam = json.loads(manifest.read_text())["job"]["base"].get("camera", {})
    keys = ("resolution_px", "sensor_size_mm", "fov_deg", "focal_length_mm", "principal_point_px")
    return CameraConfig.model_validate({k: cam[k] for k in keys if k in cam}).intrinsics()


def methods_on_renders(directory: Path, limit: int | None = None, model_path: str | None = None) -> dict:
    """Per method: the number of valid frames, failures, and the median and rms centre error and the median absolute
    radius error (px) against the CAD circle labels; also the per-frame errors (``frames``)."""
    ds = ShardDataset(directory, labels=LABELS)
    intr = dataset_intrinsics(directory)
    frames = []
    for i in range(len(ds) if limit is None else min(limit, len(ds))):
        image, lab = ds[i]
        if not lab["valid"]:
            continue
        img = np.asarray(image, dtype=np.float32)
        bayer = img.ndim == 2 and _is_bayer(directory)
        grey = demosaic(img).mean(axis=0) if bayer else img
        dcm_cn = np.asarray(lab["dcm_cn"], dtype=float).reshape(3, 3)
        sun_n = dcm_cn.T @ np.asarray(lab["sun_direction_cam"], dtype=float)
        dcm_bn = dcm_body_from_inertial(parse_utc(lab["epoch_utc"]).days_tdb_since_j2000)
        # The CNN sees the image as recorded (the mosaic it learned from), the other methods the demosaiced grey.
        methods = methods_on_frame(grey, intr, dcm_cn, dcm_bn, sun_n, MARS_RADII_KM, model_path, img if bayer else None)
        truth = {k: float(lab[k]) for k in ("center_x_px", "center_y_px", "radius_px")}
        frames.append(
            {
                "sample_id": int(lab["sample_id"]),
                "disk_in_frame": lab["disk_in_frame"],
                "errors": method_errors(methods, truth),
            }
        )
    return {"frames_used": len(frames), "summary": summarize(frames), "frames": frames}


def _is_bayer(directory: Path) -> bool:
    cam = json.loads((Path(directory) / "manifest.json").read_text())["job"]["base"].get("camera", {})
    return cam.get("cfa", "none") == "rggb"


def summarize(frames: list[dict]) -> dict:
    """Per method over ``frames``' errors: ``n``, ``failures``, centre error median and rms, radius error median
    of the absolute value (px)."""
    out = {}
    names = sorted({m for f in frames for m in f["errors"]})
    for name in names:
        errs = [f["errors"][name] for f in frames if name in f["errors"]]
        ok = [e for e in errs if "error" not in e]
        c = np.array([e["center_error_px"] for e in ok])
        r = np.array([e["radius_error_px"] for e in ok])
        out[name] = {
            "n": len(ok),
            "failures": len(errs) - len(ok),
            "center_error_px_median": float(np.median(c)) if len(c) else None,
            "center_error_px_rms": float(np.sqrt(np.mean(c**2))) if len(c) else None,
            "radius_error_px_median_abs": float(np.median(np.abs(r))) if len(r) else None,
        }
        if len(ok) < len(errs):
            out[name]["failure_reason"] = next(e["error"] for e in errs if "error" in e)
    return out
