"""The single-scatter haze estimator against Mitsuba's volumetric path tracer, and its cost against a clear render.

A spherical Mars (radius 3389.5 km, so that the path tracer's layer shells and the estimator's tables describe the
same medium), the default Hapke law without a map, the Johnson V response, seen from 12,500 km at phase 60 deg
(the real VMC frame's geometry), for each optical depth:

* view A, the whole disk (128 x 128 px, 40 deg): the disk-integrated flux ``sum L Omega`` (haze annulus included);
* view B, zoomed on the sunward limb (64 x 64 px, about 5 km per pixel): the limb profile, the radiance averaged
  in 1-pixel bins of distance to the limb (the label conic), from 100 km inside to 60 km outside.

The reference is ``model = "volumetric"`` with ``max_depth`` 32 (every order that matters) at many samples; its
Monte-Carlo error is estimated from two renders of different seeds (flux) and from the spread within each bin
(limb). Two shells (:data:`SHELLS`): a homogeneous 30 km layer, where the path tracer's rays cross one boundary,
and the default eight layers, where Mitsuba's ray offsets at Mars scale (about 0.25 km, restarted along the
normal at each of up to 16 boundary crossings) lower a grazing ray by up to a few kilometres and so brighten the
path tracer's limb: there the reference itself is biased near the limb (measured with an optically thin haze,
tau 0.005, where single scattering is exact: the path tracer 9 % above it beyond the limb, 3 % with one layer).
Timing rows: the default 512 x 512 scene, clear and with the estimator, 16 spp.

    .venv/bin/python bench/haze.py [--quick] [--tau 0.3 0.9]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import report  # noqa: E402

R_KM = 3389.5
RANGE_KM = 12500.0
PHASE_DEG = 60.0


#: The shells compared: one homogeneous 30 km layer (one boundary for the path tracer's rays to cross), and the
#: default eight exponential layers, whose boundaries the path tracer's ray offsets bias at grazing incidence.
SHELLS = {"homogeneous-30km": {"layers": 1, "top_km": 30.0}, "default-8-layers": {}}


def _config(
    tau: float | None, model: str, view: str, spp: int, seed: int = 0, max_depth: int = 32, shell: dict | None = None
) -> dict:
    a = np.radians(PHASE_DEG)
    scene = {
        "albedo_map": "none",
        "radii_km": [R_KM, R_KM, R_KM],
        "sun_direction": [float(np.cos(a)), float(np.sin(a)), 0.0],
        "sun_distance_au": 1.0,
    }
    if tau is not None:
        scene["atmosphere"] = {"optical_depth": tau, "model": model, **(shell or {})}
        if model == "volumetric":
            scene["atmosphere"]["max_depth"] = max_depth
    camera = {
        "orbit": None,
        "position_km": [RANGE_KM, 0.0, 0.0],
        "up": [0.0, 0.0, 1.0],
        "spectral_response": "johnson:V",
    }
    if view == "disk":
        camera.update({"look_at_km": [0.0, 0.0, 0.0], "resolution_px": [128, 128], "fov_deg": 40.0})
    else:
        limb = [R_KM**2 / RANGE_KM, R_KM * np.sqrt(1 - (R_KM / RANGE_KM) ** 2), 0.0]
        camera.update({"look_at_km": [float(x) for x in limb], "resolution_px": [64, 64], "fov_deg": 1.52})
    method = "mitsuba" if model == "volumetric" and tau is not None else "auto"
    return {"scene": scene, "camera": camera, "render": {"spp": spp, "seed": seed, "method": method}}


def _render(data: dict):
    import marsopnav

    t0 = time.perf_counter()
    frame = marsopnav.render_image(data)
    return frame, time.perf_counter() - t0


def _flux(frame, data: dict) -> float:
    from marsopnav.config import RenderImageConfig

    intr = RenderImageConfig.model_validate(data).camera.intrinsics()
    return float(np.sum(frame.radiance_w_per_m2_sr.astype(np.float64) * intr.pixel_solid_angle_sr()))


def _limb_distance_km(frame) -> np.ndarray:
    """Signed distance of each pixel centre to the limb conic (km at the limb, positive outside)."""
    conic = np.asarray(frame.labels["conic_px"], dtype=float)
    h, w = frame.radiance_w_per_m2_sr.shape
    ys, xs = np.mgrid[0:h, 0:w]
    u = np.stack([xs, ys, np.ones_like(xs)], -1).astype(float)
    val = np.einsum("...i,ij,...j->...", u, conic, u)
    grad = np.linalg.norm(2 * np.einsum("...i,ij->...j", u, conic)[..., :2], axis=-1)
    km_per_px = np.sqrt(RANGE_KM**2 - R_KM**2) * np.radians(1.52) / w
    return val / grad * km_per_px


def _profile(frame, edges_km: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bin means and their standard errors."""
    dist = _limb_distance_km(frame)
    img = frame.radiance_w_per_m2_sr.astype(np.float64)
    means, errs = [], []
    for lo, hi in zip(edges_km[:-1], edges_km[1:]):
        v = img[(dist >= lo) & (dist < hi)]
        means.append(float(v.mean()))
        errs.append(float(v.std() / np.sqrt(max(len(v), 1))))
    return np.array(means), np.array(errs)


def compare(tau: float, shell_name: str, ref_spp_disk: int, ref_spp_limb: int, spp: int) -> dict:
    edges = np.arange(-100.0, 61.0, 5.0)
    shell = SHELLS[shell_name]
    out = {"shell": shell_name, "optical_depth": tau}

    def cfg(model, view, n, seed=0):
        return _config(tau if model else None, model, view, n, seed, shell=shell)

    clear, _ = _render(cfg("", "disk", spp))
    out["flux_clear"] = _flux(clear, cfg("", "disk", spp))
    est_disk, t_est = _render(cfg("single-scatter", "disk", spp))
    out["flux_estimator"] = _flux(est_disk, cfg("single-scatter", "disk", spp))
    refs = []
    for seed in (1, 2):
        data = cfg("volumetric", "disk", ref_spp_disk // 2, seed)
        frame, t_ref = _render(data)
        refs.append(_flux(frame, data))
    out["flux_volpath"] = float(np.mean(refs))
    out["flux_volpath_mc_error_pct"] = float(100 * abs(refs[0] - refs[1]) / 2 / np.mean(refs))
    out["flux_error_pct"] = 100 * (out["flux_estimator"] / out["flux_volpath"] - 1)
    out["flux_haze_effect_pct"] = 100 * (out["flux_volpath"] / out["flux_clear"] - 1)
    out["volpath_disk_s"] = t_ref
    out["estimator_disk_s"] = t_est
    est_limb, _ = _render(cfg("single-scatter", "limb", 4 * spp))
    ref_limb, t_ref_limb = _render(cfg("volumetric", "limb", ref_spp_limb, 3))
    clear_limb, _ = _render(cfg("", "limb", 4 * spp))
    p_est, _ = _profile(est_limb, edges)
    p_ref, e_ref = _profile(ref_limb, edges)
    p_clear, _ = _profile(clear_limb, edges)
    peak = float(np.max(p_ref))
    strong = p_ref > 0.1 * peak
    rel = (p_est - p_ref) / np.where(p_ref > 0, p_ref, np.nan)
    out.update(
        {
            "limb_bins_km": (0.5 * (edges[:-1] + edges[1:])).tolist(),
            "limb_estimator": p_est.tolist(),
            "limb_volpath": p_ref.tolist(),
            "limb_volpath_se": e_ref.tolist(),
            "limb_clear": p_clear.tolist(),
            "limb_max_rel_error_pct": float(100 * np.nanmax(np.abs(rel[strong]))),
            "limb_max_error_of_peak_pct": float(100 * np.max(np.abs(p_est - p_ref)) / peak),
            "limb_rms_rel_error_pct": float(100 * np.sqrt(np.nanmean(rel[strong] ** 2))),
            "limb_volpath_mc_se_of_peak_pct": float(100 * np.max(e_ref) / peak),
            "volpath_limb_s": t_ref_limb,
        }
    )
    print({k: v for k, v in out.items() if not isinstance(v, list)}, flush=True)
    return out


def cost_rows(reps: int) -> list[dict]:
    """Seconds per default 512 x 512 image at 16 spp, clear and with the estimator (tau 0.5)."""
    import marsopnav

    rows = []
    base = {"render.spp": 16}
    hazy = {**base, "scene.atmosphere": {"optical_depth": 0.5, "model": "single-scatter"}}
    times = {}
    for name, sets in (("clear", base), ("single-scatter tau 0.5", hazy)):
        marsopnav.render_image(None, overrides=sets)  # compile and build tables
        ts = []
        for _ in range(reps):
            t0 = time.process_time()
            marsopnav.render_image(None, overrides=sets)
            ts.append(time.process_time() - t0)
        times[name] = float(np.median(ts))
        rows.append({"case": name, "cpu_s_per_image": times[name]})
    for r in rows:
        r["cost_vs_clear"] = r["cpu_s_per_image"] / times["clear"]
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer reference samples (for a try, not a result)")
    ap.add_argument("--tau", type=float, nargs="+", default=[0.3, 0.9])
    ap.add_argument("--shell", nargs="+", default=list(SHELLS), choices=list(SHELLS))
    ap.add_argument("--skip-cost", action="store_true")
    args = ap.parse_args(argv)
    ref_disk, ref_limb = (128, 256) if args.quick else (1024, 2048)
    load = os.getloadavg()
    rows = [compare(tau, shell, ref_disk, ref_limb, 64) for shell in args.shell for tau in args.tau]
    extra = {"reference_spp_disk": ref_disk, "reference_spp_limb": ref_limb, "load_average_start": load}
    if not args.skip_cost:
        extra["cost"] = cost_rows(3 if args.quick else 6)
        report(
            "haze_cost",
            "512 x 512 default image, 16 spp (CPU s)",
            ["case", "cpu_s_per_image", "cost_vs_clear"],
            extra["cost"],
        )
    extra["load_average_end"] = os.getloadavg()
    report(
        "haze",
        "single-scatter haze estimator vs volumetric path tracer (sphere, Hapke, V, phase 60 deg, 12,500 km)",
        [
            "shell",
            "optical_depth",
            "flux_error_pct",
            "flux_volpath_mc_error_pct",
            "flux_haze_effect_pct",
            "limb_max_rel_error_pct",
            "limb_rms_rel_error_pct",
            "limb_max_error_of_peak_pct",
            "limb_volpath_mc_se_of_peak_pct",
        ],
        rows,
        extra,
    )


if __name__ == "__main__":
    main()
