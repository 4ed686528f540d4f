"""Basilisk peer for bench/nav.py: Basilisk's own houghCircles -> pixelLineConverter -> relativeODuKF on the images
that ``marsopnav export --format png`` wrote, with the settings of Basilisk's ``BSK_OpNavFsw.py``.

Runs in a separate environment that has Basilisk (never a project dependency)::

    python3.11 -m venv /tmp/bskvenv && /tmp/bskvenv/bin/pip install bsk bsk-opnav
    /tmp/bskvenv/bin/python bench/nav_basilisk_peer.py EXPORT_DIR SIDECAR.json OUT.json

``SIDECAR.json`` (written by ``bench/nav.py --peer``) lists per image the file name, ``time_s``, the star tracker's
attitude ``sigma_BN`` (camera frame = body frame), the truth ``r_true_km``/``v_true_km_per_s``, ``valid``, and the
camera's ``fov_rad`` and ``resolution_px``, and the filter's initial state (the Table 4 error). ``OUT.json`` gets
per-image estimates (km, km/s), the filter's state covariance (``filtDataOutMsg.covar``, km and km/s), the circles found
and the percent-error RMS as REFERENCE section 1 defines it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from Basilisk.architecture import messaging
from Basilisk.fswAlgorithms import houghCircles, pixelLineConverter, relativeODuKF

NS = 1_000_000_000


def main(export_dir: str, sidecar: str, out: str) -> None:
    meta = json.loads(Path(sidecar).read_text())
    images = Path(export_dir) / "images"

    cam = messaging.CameraConfigMsgPayload()
    cam.fieldOfView = float(meta["fov_rad"])
    cam.resolution = [int(v) for v in meta["resolution_px"]]
    cam.sigma_CB = [0.0, 0.0, 0.0]
    cam.cameraID = 1
    cam_msg = messaging.CameraConfigMsg().write(cam)
    image_msg = messaging.CameraImageMsg()
    att_msg = messaging.NavAttMsg()

    hough = houghCircles.HoughCircles()
    hough.imageInMsg.subscribeTo(image_msg)
    hough.expectedCircles = 1
    hough.cannyThresh = 200
    hough.voteThresh = 25
    hough.houghMinDist = 50
    hough.houghMinRadius = 20
    hough.blurrSize = 9
    hough.noiseSF = 1
    hough.dpValue = 1
    hough.houghMaxRadius = 0

    pixel = pixelLineConverter.pixelLineConverter()
    pixel.circlesInMsg.subscribeTo(hough.opnavCirclesOutMsg)
    pixel.cameraConfigInMsg.subscribeTo(cam_msg)
    pixel.attInMsg.subscribeTo(att_msg)
    pixel.planetTarget = 2

    ukf = relativeODuKF.relativeODuKF()
    ukf.opNavInMsg.subscribeTo(pixel.opNavOutMsg)
    ukf.planetIdInit = 2
    ukf.alpha, ukf.beta, ukf.kappa, ukf.noiseSF = 0.02, 2.0, 0.0, float(meta.get("noise_sf", 7.5))
    ukf.stateInit = [1e3 * x for x in meta["x0_km"]]
    ukf.covarInit = np.diag([1e6] * 3 + [0.02e6] * 3).reshape(36).tolist()
    q = np.identity(6)
    q[:3, :3] *= 1e-3 * 1e-3
    q[3:, 3:] *= 1e-4 * 1e-4
    ukf.qNoise = q.reshape(36).tolist()

    for m in (hough, pixel, ukf):  # what a Basilisk simulation does at InitializeSimulation
        m.SelfInit()
    for m in (hough, pixel, ukf):
        m.Reset(0)
    rows = []
    for frame in meta["frames"]:
        t_ns = int(round(frame["time_s"] * NS))
        payload = messaging.CameraImageMsgPayload()
        payload.valid = 1
        payload.timeTag = t_ns
        payload.cameraID = 1
        image_msg.write(payload, t_ns)
        att = messaging.NavAttMsgPayload()
        att.sigma_BN = frame["sigma_BN"]
        att.timeTag = frame["time_s"]
        att_msg.write(att, t_ns)
        hough.filename = str(images / frame["file"])
        hough.UpdateState(t_ns)
        pixel.UpdateState(t_ns)
        ukf.UpdateState(t_ns)
        circles = hough.opnavCirclesOutMsg.read()
        nav = ukf.navStateOutMsg.read()
        covar = np.asarray(ukf.filtDataOutMsg.read().covar, dtype=float)[:36].reshape(6, 6) / 1e6  # m -> km
        rows.append(
            {
                "file": frame["file"],
                "valid": frame["valid"],
                "circle_px": [circles.circlesCenters[0], circles.circlesCenters[1], circles.circlesRadii[0]]
                if circles.valid
                else None,
                "circle_variance_px2": circles.uncertainty[0] if circles.valid else None,
                "covar_N_km2": (np.asarray(pixel.opNavOutMsg.read().covar_N) / 1e6).tolist() if circles.valid else None,
                "r_est_km": [x / 1e3 for x in nav.r_BN_N],
                "v_est_km_per_s": [x / 1e3 for x in nav.v_BN_N],
                "state_covar_km": covar.tolist(),
                "r_true_km": frame["r_true_km"],
                "v_true_km_per_s": frame["v_true_km_per_s"],
            }
        )

    def pct(est, true):
        e, t = np.asarray(est), np.asarray(true)
        return 100 * np.linalg.norm(e - t, axis=1) / np.linalg.norm(t, axis=1)

    valid = [r for r in rows if r["valid"]]
    pos = pct([r["r_est_km"] for r in valid], [r["r_true_km"] for r in valid])
    vel = pct([r["v_est_km_per_s"] for r in valid], [r["v_true_km_per_s"] for r in valid])
    result = {
        "position_rms_percent": float(np.sqrt(np.mean(pos**2))),
        "velocity_rms_percent": float(np.sqrt(np.mean(vel**2))),
        "circles_found": sum(r["circle_px"] is not None for r in rows),
        "images": len(rows),
        "rows": rows,
    }
    Path(out).write_text(json.dumps(result))
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}))


if __name__ == "__main__":
    main(*sys.argv[1:4])
