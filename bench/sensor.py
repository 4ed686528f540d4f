"""Camera-model benchmark: milliseconds per 512 x 512 frame for the full optics + sensor chain and for each stage.

The input is a synthetic photo-electron rate image (a Lambert-shaded disk on black sky, the kind of image the
renderer produces) in two sizes: "disk" (radius 150 px, a quarter of the frame lit) and "full" (every pixel lit, the
worst case for the Poisson sampler). The chain, in the order the light meets it: Brown-Conrady distortion of the
ideal (pinhole) render (cached lookup) -> PSF in the focal plane (Gaussian, sigma 1 px: a 9 x 9 direct convolution)
-> motion smear (3 px) -> sensor (``cmos-space`` preset, auto-exposure, shot and dark noise, cosmic rays, read
noise, blooming, ADC). The same chain with the wide core-halo PSF (Gaussian core sigma 2.5 px plus a power-law halo
holding 3 % of the energy out to 128 px: a 257 x 257 kernel, applied by FFT) is timed too (issue 14). Times are
medians over repetitions, after a warm-up
call that builds the cached fixed pattern and distortion tables (their one-off cost is reported on its own).

    .venv/bin/python bench/sensor.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import report  # noqa: E402

from marsopnav.renderer import optics, sensor  # noqa: E402
from marsopnav.renderer.camera import Intrinsics  # noqa: E402

SIZE = 512


def scene(kind: str) -> np.ndarray:
    """Electron rate, e-/s: a Lambert disk lit from the upper left (radius 150 px) or a fully lit frame."""
    yy, xx = np.mgrid[:SIZE, :SIZE].astype(np.float64)
    if kind == "full":
        return (2e6 * (0.6 + 0.4 * np.cos(xx / 40.0) * np.sin(yy / 55.0))).astype(np.float32)
    r = 150.0
    x, y = (xx - 255.5) / r, (yy - 255.5) / r
    z2 = 1.0 - x * x - y * y
    n = np.stack([x, y, np.sqrt(np.clip(z2, 0, None))])
    sun = np.array([-0.5, -0.3, 0.81])
    shade = np.clip(np.tensordot(sun / np.linalg.norm(sun), n, axes=1), 0, None)
    return np.where(z2 > 0, 2e6 * shade, 0.0).astype(np.float32)


def median_ms(fn, reps: int) -> float:
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts))


def stages(rate: np.ndarray, intr: Intrinsics, coeffs, kernels: dict, smear: np.ndarray, params) -> tuple[dict, float]:
    """The timed callables for one input image: name -> function of no argument, and the exposure chosen."""
    psf, airy, big_psf, halo_psf = kernels["gaussian"], kernels["airy"], kernels["big"], kernels["halo"]
    rng = np.random.default_rng(0)
    distorted = optics.distort_image(rate, intr, coeffs)
    blurred = optics.apply_psf(distorted, psf)
    smeared = optics.apply_psf(blurred, smear)
    t = sensor.auto_exposure(smeared, params)
    dark_e = float(sensor.dark_current_at(params) * t)
    fixed = sensor.fixed_pattern(params, rate.shape)
    mean = smeared * np.float32(t) * fixed.prnu + np.float32(dark_e) * fixed.dark_factor
    uniform = (smeared == 0) & ~fixed.hot
    electrons = sensor._poisson(mean, uniform, dark_e, rng)

    def chain(kernel=psf):
        img = optics.distort_image(rate, intr, coeffs)
        img = optics.apply_psf(img, kernel)
        img = optics.apply_psf(img, smear)
        return sensor.expose(img, params, rng)

    def adc():
        dn = np.floor(electrons * np.float32(1 / params.gain_e_per_dn) + np.float32(0.5 + params.black_offset_dn))
        np.clip(dn, 0, params.max_dn, out=dn)
        return dn.astype(np.uint16)

    halo_name = f"PSF, core-halo ({halo_psf.shape[0]} x {halo_psf.shape[1]}, FFT)"
    fns = {
        "full chain (distortion + PSF + smear + sensor)": chain,
        "full chain with the core-halo PSF": lambda: chain(halo_psf),
        "PSF, Gaussian sigma 1 px (9 x 9, direct)": lambda: optics.apply_psf(rate, psf),
        f"PSF, Airy f/4 600 nm ({airy.shape[0]} x {airy.shape[1]}, direct)": lambda: optics.apply_psf(rate, airy),
        "PSF, Gaussian sigma 5 px (41 x 41, FFT)": lambda: optics.apply_psf(rate, big_psf),
        halo_name: lambda: optics.apply_psf(rate, halo_psf),
        "distortion (cached lookup, flux-conserving)": lambda: optics.distort_image(rate, intr, coeffs),
        f"motion smear ({smear.shape[0]} x {smear.shape[1]} kernel)": lambda: optics.apply_psf(blurred, smear),
        "sensor: expose (all of it)": lambda: sensor.expose(smeared, params, rng),
        "  auto-exposure (99.9th percentile)": lambda: sensor.auto_exposure(smeared, params),
        "  shot + dark noise (Poisson)": lambda: sensor._poisson(mean, uniform, dark_e, rng),
        "  read noise (Gaussian)": lambda: rng.standard_normal(rate.shape, dtype=np.float32),
        "  cosmic rays (draw + rasterize)": lambda: sensor.cosmic_ray_image(
            sensor.draw_cosmic_rays(params, rate.shape, t, rng), rate.shape
        ),
        "  ADC (gain, quantize, offset, clip)": adc,
    }
    return fns, t


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args(argv)
    reps = 10 if args.quick else 40

    intr = Intrinsics.from_fov((SIZE, SIZE), (10.0, 10.0), 55.0)
    coeffs = optics.BrownConrady(k1=-0.1, k2=0.02, p1=1e-3, p2=-5e-4)
    kernels = {
        "gaussian": optics.gaussian_psf(1.0),
        "airy": optics.airy_psf(600.0, 4.0, intr.pixel_pitch_mm * 1e3),
        "big": optics.gaussian_psf(5.0),
        "halo": optics.core_halo_psf(
            optics.gaussian_psf(2.5), 0.03, halo_scale_px=5.0, halo_power=3.0, halo_radius_px=128
        ),
    }
    # 3.5 deg/s about +y for 0.1 s: a 3 px smear along -x.
    smear = optics.motion_smear_kernel(optics.image_rate_px_per_s([0.0, 3.5], intr.fx_px), 0.1)
    params = sensor.sensor_params_from_dict({"preset": "cmos-space"})

    t0 = time.perf_counter()
    optics.distort_image(np.zeros((SIZE, SIZE), np.float32), intr, coeffs)
    distortion_setup_ms = 1e3 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    sensor.fixed_pattern(params, (SIZE, SIZE))
    pattern_setup_ms = 1e3 * (time.perf_counter() - t0)

    rows = []
    per_kind = {}
    for kind in ("disk", "full"):
        rate = scene(kind)
        fns, t = stages(rate, intr, coeffs, kernels, smear, params)
        per_kind[kind] = {name: median_ms(fn, reps) for name, fn in fns.items()}
        per_kind[kind]["_exposure_s"] = t

    for name in per_kind["disk"]:
        if name.startswith("_"):
            continue
        rows.append({"stage": name, "disk_ms": per_kind["disk"][name], "full_frame_ms": per_kind["full"][name]})
    for name, ms in (("distortion tables", distortion_setup_ms), ("fixed pattern", pattern_setup_ms)):
        rows.append({"stage": f"one-off: {name} (first call)", "disk_ms": ms, "full_frame_ms": ms})
    report(
        "sensor",
        f"Camera model, ms per {SIZE} x {SIZE} frame (median of {reps})",
        ["stage", "disk_ms", "full_frame_ms"],
        rows,
        extra={
            "preset": "cmos-space",
            "exposure_s": {k: v["_exposure_s"] for k, v in per_kind.items()},
            "aim_ms": 20.0,
        },
    )


if __name__ == "__main__":
    main()
