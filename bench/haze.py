"""The single-scatter haze estimator against Mitsuba's volumetric path tracer, and its cost against a clear render.

A spherical Mars (radius 3389.5 km, so that the path tracer's layer shells and the estimator's tables describe the
same medium), the default Hapke law without a map, the Johnson V response, seen from 12,500 km at phase 60 deg
(the real VMC frame's geometry), for each optical depth:

* view A, the whole disk (128 x 128 px, 40 deg): the disk-integrated flux ``sum L Omega`` (haze annulus included);
* view B, zoomed on the sunward limb (64 x 64 px, about 5 km per pixel): the limb profile, the radiance averaged
  in 1-pixel bins of its pixel centre's angular distance to the limb (the same distance the Monte Carlo bins its
  rays by), from 100 km inside to 60 km outside; graded over the bins above 10 % of the reference's peak.

Two references: ``model = "volumetric"`` (Mitsuba's path tracer) with ``max_depth`` 32 (every order that matters)
at many samples, its Monte-Carlo error estimated from two renders of different seeds (flux) and from the spread
within each bin (limb); and the NumPy Monte-Carlo solution of :mod:`marsopnav.scenes.haze_monte_carlo` (double
precision, no ray offsets; ``--mc-rays`` paths per view, its error from the paths' spread), which checks the path
tracer itself. Two shells (:data:`SHELLS`): a homogeneous 30 km layer, where the path tracer's rays cross one
boundary, and the default eight layers, where Mitsuba's ray offsets at Mars scale (about 0.25 km, restarted along
the normal at each of up to 16 boundary crossings) lower a grazing ray and so brighten the path tracer's limb.
Timing rows: the default 512 x 512 scene, clear and with the estimator, 16 spp. ``--diagnostics`` runs instead
only the estimator's NumPy disk integral against the Monte Carlo at phases 0 / 60 / 100 / 130 deg
(:func:`diagnostic_rows`, ``bench/results/haze_diagnostics.json``; a few minutes).

    .venv/bin/python bench/haze.py [--quick] [--tau 0.3 0.9] [--mc-rays N] [--diagnostics]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, machine, report  # noqa: E402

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


def _limb_view_directions(xy_px: np.ndarray) -> np.ndarray:
    """Unit directions ``(N, 3)`` of view B's rays through image points ``xy_px`` ``(N, 2)`` (pixels from the image
    centre, x right, y down): the camera of :func:`_config`'s limb view, 64 px over 1.52 deg about the limb point."""
    cam = np.array([RANGE_KM, 0.0, 0.0])
    limb = np.array([R_KM**2 / RANGE_KM, R_KM * np.sqrt(1 - (R_KM / RANGE_KM) ** 2), 0.0])
    fwd = (limb - cam) / np.linalg.norm(limb - cam)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    tan_px = np.tan(np.radians(1.52) / 2) / 32.0
    v = fwd + (xy_px[:, :1] * tan_px) * right + (xy_px[:, 1:] * tan_px) * down
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _limb_distance_of(directions: np.ndarray) -> np.ndarray:
    """Distance (km, positive outside) from the limb of the sphere, at the limb's range, of view B's rays: their
    angle from the direction to the centre minus the limb's angular radius, times the range to the limb."""
    angle = np.arccos(np.clip(directions @ np.array([-1.0, 0.0, 0.0]), -1.0, 1.0))
    return (angle - np.arcsin(R_KM / RANGE_KM)) * np.sqrt(RANGE_KM**2 - R_KM**2)


def _limb_distance_km(frame) -> np.ndarray:
    """Signed distance of each pixel centre of view B to the limb (km at the limb, positive outside), exactly as the
    Monte-Carlo reference bins its rays (:func:`_limb_distance_of`). (The label conic's ``value / gradient``, used
    before, is only first order in the distance: it put a pixel 50 km out 0.33 km too low, 60 km out 0.47 km, which
    darkens the profile's steep outer bins by roughly 3-5 % against the reference, estimated from their slope.)"""
    h, w = frame.radiance_w_per_m2_sr.shape
    ys, xs = np.mgrid[0:h, 0:w]
    xy = np.stack([xs.ravel() + 0.5 - w / 2, ys.ravel() + 0.5 - h / 2], axis=1).astype(float)
    return _limb_distance_of(_limb_view_directions(xy)).reshape(h, w)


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


def _mc_setup(tau: float, shell: dict, n: int, rng):
    """The Monte-Carlo reference's medium, law, per-ray albedos (one wavelength each, drawn from the V band's
    solar-weighted response) and Sun (:mod:`marsopnav.scenes.haze_monte_carlo`)."""
    import dataclasses

    from marsopnav.scenes import haze_single_scatter as hs
    from marsopnav.scenes.atmosphere import DustHaze
    from marsopnav.scenes.photometry import Hapke
    from marsopnav.scenes.reflectance import albedo_shape, mars_albedo_v
    from marsopnav.scenes.spectra import solar_irradiance_1au, spectral_response

    law = Hapke()
    weight = spectral_response("johnson:V") * solar_irradiance_1au()
    bins = rng.choice(len(weight), size=n, p=weight / weight.sum())
    albedo = mars_albedo_v(law) * albedo_shape(law, "mars")[bins]
    medium = hs.shell_of(DustHaze(optical_depth=tau, **shell), R_KM)
    airless = dataclasses.replace(medium, extinction_per_km=0.0 * medium.extinction_per_km)
    a = np.radians(PHASE_DEG)
    return medium, airless, law, albedo, np.array([np.cos(a), np.sin(a), 0.0]), float(np.sum(weight))


def mc_reference(tau: float, shell_name: str, n_disk: int, n_limb: int, edges_km: np.ndarray, seed: int = 11) -> dict:
    """The NumPy Monte-Carlo reference (double precision, no ray offsets): the haze's flux ratio to the airless
    sphere over the same rays and wavelengths (view A: directions uniform in the cone of the shell), and the limb
    profile of view B (pixel centres uniform over the image, each ray jittered within its pixel, binned by its
    centre's angular distance to the limb, as the renders' pixels are binned), W m^-2 sr^-1 like the renders."""
    from marsopnav.scenes import haze_monte_carlo as mc

    rng = np.random.default_rng(seed)
    medium, airless, law, albedo, sun, e_band = _mc_setup(tau, SHELLS[shell_name], n_disk, rng)
    half = np.arcsin((R_KM + medium.top_km) / RANGE_KM)
    o, d, _ = mc.cone_rays([RANGE_KM, 0.0, 0.0], half, n_disk, rng)
    clear = mc.trace(airless, law, albedo, o, d, sun, rng, max_events=1).radiance
    hazy = mc.trace(medium, law, albedo, o, d, sun, rng)
    ratio = hazy.radiance.mean() / clear.mean()
    ratio_se = (hazy.radiance - ratio * clear).std() / np.sqrt(n_disk) / clear.mean()
    # View B: the camera of _config's limb view (64 px over 1.52 deg about the limb point).
    _, _, law, albedo, _, _ = _mc_setup(tau, SHELLS[shell_name], n_limb, rng)
    cam = np.array([RANGE_KM, 0.0, 0.0])
    centre = rng.uniform(-32.0, 32.0, (n_limb, 2))
    d = _limb_view_directions(centre + rng.uniform(-0.5, 0.5, (n_limb, 2)))
    dist_km = _limb_distance_of(_limb_view_directions(centre))
    radiance = mc.trace(medium, law, albedo, np.tile(cam, (n_limb, 1)), d, sun, rng).radiance * e_band
    k = np.digitize(dist_km, edges_km) - 1
    inside = (k >= 0) & (k < len(edges_km) - 1)
    count = np.bincount(k[inside], minlength=len(edges_km) - 1)
    total = np.bincount(k[inside], radiance[inside], minlength=len(edges_km) - 1)
    square = np.bincount(k[inside], radiance[inside] ** 2, minlength=len(edges_km) - 1)
    mean = total / np.maximum(count, 1)
    se = np.sqrt(np.maximum(square / np.maximum(count, 1) - mean**2, 0.0) / np.maximum(count, 1))
    return {"flux_ratio": float(ratio), "flux_ratio_se": float(ratio_se), "limb": mean, "limb_se": se}


def _limb_errors(p_est: np.ndarray, p_ref: np.ndarray) -> tuple[float, float]:
    """Largest and rms relative error (%) of a profile over the bins above 10 % of the reference's peak."""
    strong = p_ref > 0.1 * np.max(p_ref)
    rel = (p_est[strong] - p_ref[strong]) / p_ref[strong]
    return float(100 * np.max(np.abs(rel))), float(100 * np.sqrt(np.mean(rel**2)))


def compare(tau: float, shell_name: str, ref_spp_disk: int, ref_spp_limb: int, spp: int, n_mc: int = 1_000_000) -> dict:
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
    t0 = time.process_time()
    ref_mc = mc_reference(tau, shell_name, n_mc, n_mc, edges)
    out["mc_s"] = time.process_time() - t0
    out["flux_mc"] = out["flux_clear"] * ref_mc["flux_ratio"]
    out["flux_mc_error_pct"] = 100 * ref_mc["flux_ratio_se"] / ref_mc["flux_ratio"]
    out["flux_error_vs_mc_pct"] = 100 * (out["flux_estimator"] / out["flux_mc"] - 1)
    out["volpath_vs_mc_flux_pct"] = 100 * (out["flux_volpath"] / out["flux_mc"] - 1)
    out["limb_mc"] = ref_mc["limb"].tolist()
    out["limb_mc_se"] = ref_mc["limb_se"].tolist()
    out["limb_max_rel_error_vs_mc_pct"], out["limb_rms_rel_error_vs_mc_pct"] = _limb_errors(p_est, ref_mc["limb"])
    out["volpath_vs_mc_limb_max_pct"], out["volpath_vs_mc_limb_rms_pct"] = _limb_errors(p_ref, ref_mc["limb"])
    out["limb_mc_se_of_peak_pct"] = float(100 * np.max(ref_mc["limb_se"]) / np.max(ref_mc["limb"]))
    print({k: v for k, v in out.items() if not isinstance(v, list)}, flush=True)
    return out


def tables_build_seconds() -> dict:
    """Wall and CPU seconds of a cold build of the estimator's tables (the default eight layers at tau 0.5 over
    the Mars-sized sphere, ground albedo 0.15; :func:`build_haze_tables`, no cache), and of a read from the disk
    cache (:mod:`marsopnav.scenes.haze_table_cache`, a fresh temporary folder)."""
    import tempfile

    from marsopnav.scenes import haze_single_scatter as hs
    from marsopnav.scenes import haze_table_cache as hc
    from marsopnav.scenes.atmosphere import DustHaze

    haze = DustHaze(optical_depth=0.5, model="single-scatter")
    w0, c0 = time.perf_counter(), time.process_time()
    tables = hs.build_haze_tables(haze, R_KM, 0.15)
    out = {"cold_wall_s": time.perf_counter() - w0, "cold_cpu_s": time.process_time() - c0, "load": os.getloadavg()}
    with tempfile.TemporaryDirectory() as tmp:  # the tables just built, stored, then read back as a hit
        key = hc.table_key(haze, R_KM, 0.15)
        path = hc.cache_path(Path(tmp), key)
        hc.store_tables(path, key, tables)
        w0 = time.perf_counter()
        assert hc.load_tables(path, key, haze, R_KM) is not None
        out["cache_hit_wall_s"] = time.perf_counter() - w0
    print("tables:", out, flush=True)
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


#: The phases of the diagnostics' disk integrals (deg).
DIAGNOSTIC_PHASES_DEG = (0.0, 60.0, 100.0, 130.0)


def diagnostic_rows(tau: float, shell_name: str, n_rays: int, seed: int = 5) -> list[dict]:
    """The estimator's NumPy disk integral against the Monte Carlo at other phases (``--diagnostics``): the
    disk-integrated reflectance ``p Phi(alpha)`` of the sphere seen from infinity (rays parallel over the shell's
    disk), over a black ground (the haze alone: :func:`haze_disk_reflectance`) and over the default Hapke law at its
    V albedo (:func:`disk_integrated_reflectance` with the haze; one albedo for both, the tables' ground its Bond
    albedo), ``n_rays`` Monte-Carlo paths per case (its standard error from their spread)."""
    import math

    from marsopnav.scenes import haze_monte_carlo as mc
    from marsopnav.scenes import haze_single_scatter as hs
    from marsopnav.scenes.atmosphere import DustHaze
    from marsopnav.scenes.phase_curve import bond_albedo, disk_integrated_reflectance
    from marsopnav.scenes.photometry import Hapke, Lambert
    from marsopnav.scenes.reflectance import mars_albedo_v

    law = Hapke()
    w = mars_albedo_v(law)
    haze = DustHaze(optical_depth=tau, **SHELLS[shell_name])
    shell = hs.shell_of(haze, R_KM)
    outer = shell.radius_km + shell.top_km
    rng = np.random.default_rng(seed)
    rows = []
    for ground, mc_law, albedo in (("black", Lambert(), 0.0), ("hapke", law, w)):
        tables = hs.haze_tables(haze, R_KM, 0.0 if ground == "black" else bond_albedo(law, w))
        for alpha in DIAGNOSTIC_PHASES_DEG:
            rho, psi = outer * np.sqrt(rng.random(n_rays)), 2 * np.pi * rng.random(n_rays)
            o = np.stack([np.full(n_rays, 10 * R_KM), rho * np.cos(psi), rho * np.sin(psi)], axis=1)
            d = np.tile([-1.0, 0.0, 0.0], (n_rays, 1))
            a = math.radians(alpha)
            tally = mc.trace(shell, mc_law, np.full(n_rays, albedo), o, d, np.array([math.cos(a), math.sin(a), 0]), rng)
            scale = math.pi * outer**2 / R_KM**2
            ref, se = scale * tally.total(), scale * tally.radiance.std() / math.sqrt(n_rays)
            if ground == "black":
                est = float(hs.haze_disk_reflectance(tables, alpha)[0])
            else:
                est = float(disk_integrated_reflectance(law, alpha, w, 48, tables))
            rows.append(
                {
                    "shell": shell_name,
                    "optical_depth": tau,
                    "ground": ground,
                    "phase_deg": alpha,
                    "p_phi_estimator": est,
                    "p_phi_mc": ref,
                    "mc_se_pct": 100 * se / ref,
                    "error_vs_mc_pct": 100 * (est / ref - 1),
                }
            )
            print(rows[-1], flush=True)
    return rows


def main(argv=None) -> None:
    from marsopnav.renderer.imageio import write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer reference samples (for a try, not a result)")
    ap.add_argument("--tau", type=float, nargs="+", default=[0.3, 0.9])
    ap.add_argument("--shell", nargs="+", default=list(SHELLS), choices=list(SHELLS))
    ap.add_argument("--skip-cost", action="store_true")
    ap.add_argument("--mc-rays", type=int, default=1_000_000, help="rays of the Monte-Carlo reference per view")
    ap.add_argument(
        "--diagnostics",
        action="store_true",
        help="only the NumPy disk integrals against the Monte Carlo at phases 0/60/100/130 deg "
        "(bench/results/haze_diagnostics.json; --mc-rays paths per case)",
    )
    args = ap.parse_args(argv)
    if args.diagnostics:
        load = os.getloadavg()
        rows = [diagnostic_rows(tau, shell, args.mc_rays) for shell in args.shell for tau in args.tau]
        report(
            "haze_diagnostics",
            "estimator's NumPy disk integral vs the Monte Carlo (sphere seen from infinity, Hapke at its V albedo)",
            ["shell", "optical_depth", "ground", "phase_deg", "error_vs_mc_pct", "mc_se_pct"],
            [r for block in rows for r in block],
            {"mc_rays_per_case": args.mc_rays, "load_average_start": load, "load_average_end": os.getloadavg()},
        )
        return
    ref_disk, ref_limb = (128, 256) if args.quick else (1024, 2048)
    load = os.getloadavg()
    extra = {"reference_spp_disk": ref_disk, "reference_spp_limb": ref_limb, "load_average_start": load}
    extra["tables_build_s"] = tables_build_seconds()
    rows = []
    cases = [(shell, tau) for shell in args.shell for tau in args.tau]
    for shell, tau in cases:
        rows.append(compare(tau, shell, ref_disk, ref_limb, 64, args.mc_rays))
        # The rows so far, so that a run stopped before its end still leaves its finished cases on disk.
        RESULTS.mkdir(exist_ok=True)
        partial = {"benchmark": "haze", "machine": machine(), "rows": rows, **extra, "complete": False}
        partial["cases_left"] = [f"{s} tau {t}" for s, t in cases[len(rows) :]]
        write_json(RESULTS / "haze.partial.json", partial)  # atomic; NaN as null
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
            "flux_error_vs_mc_pct",
            "flux_mc_error_pct",
            "volpath_vs_mc_flux_pct",
            "limb_max_rel_error_vs_mc_pct",
            "limb_rms_rel_error_vs_mc_pct",
            "volpath_vs_mc_limb_max_pct",
            "volpath_vs_mc_limb_rms_pct",
            "limb_mc_se_of_peak_pct",
        ],
        rows,
        {**extra, "complete": True},
    )
    (RESULTS / "haze.partial.json").unlink(missing_ok=True)


if __name__ == "__main__":
    main()
