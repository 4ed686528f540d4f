"""Render benchmark: seconds per 512 x 512 image of the default scene for the old and the new render method side by
side (``render.method = "mitsuba"``: Mitsuba's integrators over the whole film with spectral Monte Carlo;
``"convex"``: the analytic-ellipsoid kernel over the disk's pixels with stratified wavelengths), the JIT compile and
build time of a new scene, and the interior error against a high-spp reference.

Error (issue 12): the relative RMS difference ``sqrt(mean(((img - ref) / ref)^2))`` over pixels at least 3 px from
the limb and the terminator (REFERENCE section 6), for the electron-rate image (what the sensor sees) and the
radiance image; the reference is a 2048-spp render with the old method (256 with ``--quick``), so a bias of the
new method counts as error. The load average is printed and stored: the machine may be shared.

    .venv/bin/python bench/render.py [--quick] [--skip-laws]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import report

from marsopnav.config import build_setup, load_render_config
from marsopnav.renderer.render import clear_scene_cache
from marsopnav.scenes.shape import ellipsoid_normals, ray_ellipsoid


def interior_mask(setup, margin_px: int = 3) -> np.ndarray:
    """Pixels whose centres see lit surface at least ``margin_px`` from the limb and the terminator."""
    import cv2

    intr, pose = setup.intrinsics, setup.pose
    xx, yy = np.meshgrid(np.arange(intr.width_px), np.arange(intr.height_px))
    d_b = intr.rays(xx, yy) @ pose.dcm_cn @ setup.dcm_bn.T
    p_b = setup.dcm_bn @ pose.position_km
    t = ray_ellipsoid(p_b, d_b, setup.inputs.spec.radii_km)
    hit = np.isfinite(t)
    pts = p_b + np.where(hit, t, 0)[..., None] * d_b
    lit = ellipsoid_normals(pts, setup.inputs.spec.radii_km) @ (setup.dcm_bn @ setup.sun_direction_inertial) > 0
    k = 2 * margin_px + 1
    return cv2.erode((hit & lit).astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)


def rel_error(img, ref, mask) -> float:
    """Relative RMS difference over ``mask`` (bias included)."""
    return float(np.sqrt(np.mean(((img[mask] - ref[mask]) / ref[mask]) ** 2)))


def time_renders(setup, n: int) -> float:
    ts = []
    for k in range(n):
        setup.seed = 100 + k
        t0 = time.perf_counter()
        setup.render()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


SHARED_DEM = Path(__file__).resolve().parents[2] / "shared" / "data" / "mars" / "megt90n000cb.img"


def law_rows(reps: int) -> list[dict]:
    """Seconds per default-scene image (16 spp) for each law, with relief and with haze, relative to Lambert."""
    # Lommel-Seeliger (single scattering only) cannot reach Mars' geometric albedo 0.17: it gets albedo 0.9.
    variants = [
        (law, [f"scene.photometry={law}"] + (["scene.albedo=0.9"] if law == "lommel_seeliger" else []))
        for law in ("lambert", "lommel_seeliger", "lunar_lambert", "minnaert", "hapke")
    ]
    if SHARED_DEM.exists():
        variants.append(("hapke + MOLA DEM (level 8 mesh)", [f"scene.dem={SHARED_DEM}", "scene.mesh_level=8"]))
    variants.append(("hapke + dust haze tau 0.5", ["scene.atmosphere={optical_depth=0.5}"]))
    rows, base = [], None
    for name, sets in variants:
        clear_scene_cache()
        cfg, base_dir = load_render_config(None, sets)
        setup = build_setup(cfg, base_dir)
        setup.render()
        t = time_renders(setup, reps if "haze" not in name else 2)
        base = base or t
        rows.append({"case": name, "s_per_image": t, "relative_to_lambert": t / base})
        print(rows[-1], flush=True)
    return rows


def limb_edge_px(img: np.ndarray, cx: float, cy: float, radius_px: float, sun_cam: np.ndarray) -> float:
    """Mean radius (px) where the lit limb's profile falls to half its value 3 px inside, within 30 deg of the Sun's
    azimuth in the image."""
    import cv2

    az0 = np.arctan2(sun_cam[1], sun_cam[0])
    radii = []
    for az in az0 + np.radians(np.linspace(-30, 30, 13)):
        r = np.arange(radius_px - 6, radius_px + 6, 0.05)
        xs = (cx + r * np.cos(az)).astype(np.float32)
        ys = (cy + r * np.sin(az)).astype(np.float32)
        prof = cv2.remap(img.astype(np.float32), xs[None, :], ys[None, :], cv2.INTER_LINEAR)[0]
        ref = np.interp(radius_px - 3, r, prof)
        below = np.nonzero((r > radius_px - 3) & (prof < 0.5 * ref))[0]
        if len(below) and ref > 0:
            radii.append(r[below[0]])
    return float(np.mean(radii)) if radii else float("nan")


def haze_rows(spp: int) -> list[dict]:
    """Limb shift and render cost of dust haze (tau 0.5 and 0.9) at the paper's ranges, 256 x 256 px, 55 deg."""
    rows = []
    for range_km in (5000.0, 10000.0, 20000.0):
        pos = [range_km * np.cos(np.radians(40)), -range_km * np.sin(np.radians(40)), 0.0]
        common = [
            f"camera.position_km={pos}",
            "camera.resolution_px=[256,256]",
            f"render.spp={spp}",
            "scene.sun_direction=[1.0, 0.0, 0.0]",
            "scene.sun_distance_au=1.52",
        ]
        results = {}
        for tau in (0.0, 0.5, 0.9):
            clear_scene_cache()
            sets = common + ([f"scene.atmosphere={{optical_depth={tau}}}"] if tau else [])
            cfg, base_dir = load_render_config(None, sets)
            setup = build_setup(cfg, base_dir)
            t0 = time.perf_counter()
            res = setup.render()
            lab = res.labels
            edge = limb_edge_px(
                res.electrons_per_s, lab.center_x_px, lab.center_y_px, lab.radius_px, lab.sun_direction_cam
            )
            results[tau] = (edge, time.perf_counter() - t0)
        for tau in (0.5, 0.9):
            rows.append(
                {
                    "range_km": range_km,
                    "optical_depth": tau,
                    "limb_shift_px": results[tau][0] - results[0.0][0],
                    "s_per_image": results[tau][1],
                    "cost_vs_clear": results[tau][1] / results[0.0][1],
                }
            )
            print(rows[-1], flush=True)
    return rows


def speed_rows(spps, reps: int, ref_spp: int) -> tuple[list[dict], list[dict]]:
    """Both methods at each spp, with and without the Viking map, against one old-method reference per map; and
    the two methods' references against each other (the new method's bias, measured at high spp). The two methods'
    timed renders alternate, so a change of the machine's load hits both alike; CPU seconds (this process and its
    threads) are recorded beside the wall-clock seconds."""
    rows, refs = [], []
    methods = ("mitsuba", "convex")
    for albedo_map in ["viking", "none"]:
        base = [f"scene.albedo_map={albedo_map}"]
        refs_here = {}
        for method in methods:
            clear_scene_cache()
            cfg, base_dir = load_render_config(
                None, base + [f"render.spp={ref_spp}", "render.seed=999", f"render.method={method}"]
            )
            ref_setup = build_setup(cfg, base_dir)
            refs_here[method] = ref_setup.render()
        ref = refs_here["mitsuba"]
        mask = interior_mask(ref_setup)
        refs.append(
            {
                "albedo_map": albedo_map,
                "reference_spp": ref_spp,
                "convex_vs_mitsuba_mean_pct": 100
                * float(np.mean(refs_here["convex"].electrons_per_s[mask] / ref.electrons_per_s[mask] - 1)),
                "convex_vs_mitsuba_rms_pct": 100
                * rel_error(refs_here["convex"].electrons_per_s, ref.electrons_per_s, mask),
            }
        )
        print(refs[-1], flush=True)
        for spp in spps:
            clear_scene_cache()
            setups, firsts, first_s = {}, {}, {}
            for method in methods:
                cfg, _ = load_render_config(None, base + [f"render.spp={spp}", f"render.method={method}"])
                setups[method] = build_setup(cfg, base_dir)
                t0 = time.perf_counter()
                firsts[method] = setups[method].render()
                first_s[method] = time.perf_counter() - t0
            wall = {m: [] for m in methods}
            cpu = {m: [] for m in methods}
            for k in range(reps):
                for method in methods:
                    setups[method].seed = 100 + k
                    t0, c0 = time.perf_counter(), time.process_time()
                    setups[method].render()
                    wall[method].append(time.perf_counter() - t0)
                    cpu[method].append(time.process_time() - c0)
            for method in methods:
                per_image, first = float(np.median(wall[method])), firsts[method]
                rows.append(
                    {
                        "albedo_map": albedo_map,
                        "method": method,
                        "spp": spp,
                        "variant": first.variant,
                        "s_per_image": per_image,
                        "images_per_s": 1.0 / per_image,
                        "cpu_s_per_image": float(np.median(cpu[method])),
                        "first_render_s": first_s[method],
                        "jit_and_build_s": first_s[method] - per_image,
                        "error_electrons_pct": 100 * rel_error(first.electrons_per_s, ref.electrons_per_s, mask),
                        "error_radiance_pct": 100
                        * rel_error(first.radiance_w_per_m2_sr, ref.radiance_w_per_m2_sr, mask),
                        "interior_pixels": int(mask.sum()),
                        "load_average_1min": os.getloadavg()[0],
                    }
                )
                print(rows[-1], flush=True)
    return rows, refs


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions and a 256-spp reference")
    ap.add_argument("--skip-laws", action="store_true", help="skip the photometric-law, relief and haze timings")
    args = ap.parse_args(argv)
    reps = 3 if args.quick else 8
    ref_spp = 256 if args.quick else 2048
    load_start = os.getloadavg()
    rows, refs = speed_rows([4, 16, 32, 64], reps, ref_spp)
    extra = {
        "reference_spp": ref_spp,
        "reference_method": "mitsuba",
        "references": refs,
        "aims": {"images_per_s": 4, "error_pct": 0.3},
        "load_average_start": load_start,
    }
    if not args.skip_laws:
        laws = law_rows(reps)
        haze = haze_rows(16 if args.quick else 64)
        extra.update({"laws": laws, "haze": haze})
        report(
            "render_laws",
            "seconds per 512 x 512 default image (16 spp) by law, relief and haze",
            ["case", "s_per_image", "relative_to_lambert"],
            laws,
        )
        report(
            "render_haze",
            "dust haze: limb shift (half-maximum, lit limb) and cost, 256 x 256 px",
            ["range_km", "optical_depth", "limb_shift_px", "s_per_image", "cost_vs_clear"],
            haze,
        )
    extra["load_average_end"] = os.getloadavg()
    print(f"load average (1, 5, 15 min): start {load_start}, end {extra['load_average_end']} on {os.cpu_count()} cores")
    report(
        "render",
        "512 x 512 render of the default scene (paper camera, reference orbit, 2 cores): old and new method",
        [
            "albedo_map",
            "method",
            "spp",
            "s_per_image",
            "cpu_s_per_image",
            "images_per_s",
            "jit_and_build_s",
            "error_electrons_pct",
            "error_radiance_pct",
            "load_average_1min",
        ],
        rows,
        extra,
    )


if __name__ == "__main__":
    main()
