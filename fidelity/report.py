"""``marsopnav twin``: fit a real frame, render its twin through the camera preset, measure, write the files.

:func:`make_twin` runs :func:`marsopnav.fidelity.twin.fit_geometry`, renders the fitted pose with Mitsuba through
the preset's camera (scene as configured, default: the fitted Hapke law and the Viking map), refines the camera
chain on the render (:func:`marsopnav.fidelity.twin.refine_camera`: exposure, vignetting and the PSF's core width;
the preset's halo is kept), captures the twin through the sensor
(RGGB mosaic, noise, 8 bits) and demosaics it by the renderer's path, then compares real and twin with
:mod:`marsopnav.fidelity.measure` and runs the navigation layer's measurement methods on the real frame.

Files in the output folder: ``real.png``, ``twin.png`` (8-bit R, G, B as the camera delivers them),
``side_by_side.png``, ``difference.png`` (signed grey difference twin - real, blue negative, red positive, the
scale in ``twin.json``), ``twin.json`` and the figures ``edge_spread.png``, ``sun_line.png``, ``colour.png``,
``background.png``, ``halo.png``, ``albedo_detail.png``. ``twin.json``'s ``realism`` holds issue 14's targets, real
and twin side by side (:func:`marsopnav.fidelity.realism.realism_table`), ``methods_table`` the methods' errors on
the real frame, the twin and held-out renders (:func:`marsopnav.fidelity.realism.methods_table`).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from marsopnav.renderer.camera import Pose
from marsopnav.renderer.capture import OpticsSetup, capture
from marsopnav.renderer.config_load import apply_overrides
from marsopnav.renderer.config_schema import RenderImageConfig
from marsopnav.renderer.imageio import write_json
from marsopnav.renderer.setup import build_setup
from marsopnav.scenes.frames import quaternion_from_dcm
from marsopnav.scenes.shape import planetocentric_lonlat_deg

from . import measure
from .forward import Surface, radial_vignetting
from .presets import camera_preset
from .realframe import Frame, demosaic, load_frame
from .realism import methods_table, realism_table
from .twin import TwinOptions, chain_signal, fit_geometry, nav_camera, psf_for_edge_width, refine_camera, twin_psf


def twin_tables(
    camera: str,
    epoch_utc: str,
    overrides: list[str] | None = None,
    pose: Pose | None = None,
    spp: int = 16,
    seed: int = 0,
) -> dict:
    """The raw render configuration of the camera preset ``camera`` at ``epoch_utc`` and ``pose`` (a placeholder
    pose 20,000 km out on +x when None), ``--set`` overrides applied last."""
    tables = camera_preset(camera)
    tables["scene"] = {"epoch_utc": epoch_utc}
    tables["render"] = {"spp": spp, "seed": seed}
    if pose is None:
        tables["camera"]["position_km"] = [20000.0, 0.0, 0.0]
    else:
        tables["camera"]["position_km"] = [float(x) for x in pose.position_km]
        tables["camera"]["attitude_quaternion"] = [float(x) for x in quaternion_from_dcm(pose.dcm_cn)]
    data = apply_overrides(tables, overrides or [])
    if pose is not None:  # the fitted pose wins over any override of it
        data["camera"]["position_km"] = tables["camera"]["position_km"]
        data["camera"]["attitude_quaternion"] = tables["camera"]["attitude_quaternion"]
        for k in ("orbit", "attitude_mrp", "look_at_km", "up"):
            data["camera"].pop(k, None)
    return data


def surface_of(setup) -> Surface:
    """The fast model's view of a render setup's scene."""
    spec = setup.inputs.spec
    amap = setup.inputs.albedo_map_rgb
    if amap is not None and amap.shape[2] == 3:
        amap = amap.mean(axis=2, keepdims=True)
    return Surface(spec.law, spec.albedo_v, amap, spec.radii_km, setup.dcm_bn, setup.sun_direction_inertial)


def _to8(rgb: np.ndarray) -> np.ndarray:
    """``(3, H, W)`` DN -> ``(H, W, 3)`` uint8."""
    return np.clip(np.rint(np.moveaxis(rgb, 0, 2)), 0, 255).astype(np.uint8)


def _write_rgb(path: Path, rgb8: np.ndarray) -> None:
    import cv2

    cv2.imwrite(str(path), np.ascontiguousarray(rgb8[:, :, ::-1]))


def methods_on_frame(
    frame_grey: np.ndarray,
    intr,
    dcm_cn: np.ndarray,
    dcm_bn: np.ndarray,
    sun_inertial: np.ndarray,
    radii_km,
    model_path: str | None = None,
    recorded: np.ndarray | None = None,
) -> dict:
    """The navigation layer's measurement methods on a frame ``(H, W)`` (DN), the attitude ``dcm_cn`` standing for
    the star tracker's: ``{method: {center_x_px, center_y_px, radius_px}}`` (``error`` instead when a method gives
    no measurement; the CAD circle for limb and CNN, the fitted circle for Hough). The CNN (``model_path``, or the
    shipped default) sees ``recorded``, the image as the camera recorded it (a Bayer mosaic, as in the shards it
    learned from), or the grey frame when None."""
    from marsopnav.nav.hough import HOUGH_SETS, hough_circle
    from marsopnav.nav.limb import LimbFailure, limb_measurement

    cam = nav_camera(intr)
    out = {}
    img8 = np.clip(np.rint(frame_grey), 0, 255).astype(np.uint8)
    sun_cam = dcm_cn @ sun_inertial
    sun_img = sun_cam[:2] / max(np.linalg.norm(sun_cam[:2]), 1e-12)
    for name, opts in HOUGH_SETS.items():
        c = hough_circle(img8, opts, sun_img)
        out[f"hough_{name}"] = (
            {"error": "no circle found"}
            if c is None
            else {"center_x_px": float(c[0]), "center_y_px": float(c[1]), "radius_px": float(c[2])}
        )
    try:
        m = limb_measurement(
            np.asarray(frame_grey, dtype=np.float64), cam, dcm_cn, dcm_bn, sun_inertial, radii_km=radii_km
        )
        out["limb"] = {
            "center_x_px": float(m.circle_px[0]),
            "center_y_px": float(m.circle_px[1]),
            "radius_px": float(m.circle_px[2]),
        }
    except LimbFailure as exc:
        out["limb"] = {"error": str(exc)}
    out["cnn"] = _cnn_on_frame(frame_grey if recorded is None else recorded, cam, model_path)
    return out


def method_errors(methods: dict, truth: dict) -> dict:
    """Per method: centre offset ``(dx, dy)``, its length and the radius error (px) against ``truth``."""
    out = {}
    for name, m in methods.items():
        if "error" in m:
            out[name] = {"error": m["error"]}
            continue
        dx, dy = m["center_x_px"] - truth["center_x_px"], m["center_y_px"] - truth["center_y_px"]
        out[name] = {
            "dx_px": dx,
            "dy_px": dy,
            "center_error_px": float(np.hypot(dx, dy)),
            "radius_error_px": m["radius_px"] - truth["radius_px"],
        }
    return out


def sim_to_real_gap(real_errors: dict, twin_errors: dict) -> dict:
    """Per method: the real frame's centre and radius errors minus the twin's (px, magnitudes): what the method
    loses on the real frame that it does not lose on its render."""
    out = {}
    for name in real_errors:
        r, t = real_errors[name], twin_errors.get(name, {})
        if "error" in r or "error" in t:
            out[name] = {"error": r.get("error") or t.get("error")}
            continue
        out[name] = {
            "center_gap_px": r["center_error_px"] - t["center_error_px"],
            "radius_gap_px": abs(r["radius_error_px"]) - abs(t["radius_error_px"]),
        }
    return out


_PREDICTORS: dict = {}


def _cnn_on_frame(image: np.ndarray, cam, model_path: str | None) -> dict:
    from marsopnav.scenes.errors import MarsOpNavError

    try:
        from marsopnav.nav.cnn import CNNOptions, cnn_measurements, load_cnn, model_available
    except ImportError as exc:
        return {"error": f"the navigation layer's CNN method cannot be imported ({exc})"}

    ok, why = model_available(model_path)
    if not ok:
        return {"error": f"no CNN model: {why}"}
    try:
        if model_path not in _PREDICTORS:
            _PREDICTORS[model_path] = load_cnn(CNNOptions(model_path=model_path))
        img = np.clip(np.rint(np.asarray(image, dtype=np.float64)), 0, 255).astype(np.uint8)
        m = cnn_measurements(_PREDICTORS[model_path], [img], cam, CNNOptions(model_path=model_path))[0]
    except MarsOpNavError as exc:
        return {"error": str(exc)}
    return {
        "center_x_px": float(m.circle_px[0]),
        "center_y_px": float(m.circle_px[1]),
        "radius_px": float(m.circle_px[2]),
    }


def make_twin(
    image: Path,
    camera: str,
    epoch_utc: str,
    out_dir: Path,
    overrides: list[str] | None = None,
    options: TwinOptions = TwinOptions(),
    spp: int = 16,
    seed: int = 0,
    figures: bool = True,
    model_path: str | None = None,
    heldout: Path | None = None,
) -> dict:
    """Fit, render, measure and write the twin of ``image``; returns the ``twin.json`` dict. ``model_path``: the CNN
    to run (default: the shipped one); ``heldout``: a dataset of renders whose methods' errors are added
    (:func:`marsopnav.fidelity.heldout.methods_on_renders`)."""
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    base = RenderImageConfig.model_validate(twin_tables(camera, epoch_utc, overrides, spp=spp, seed=seed))
    setup0 = build_setup(base)
    intr = setup0.intrinsics
    bits = getattr(setup0.sensor, "bit_depth", 8)
    frame = load_frame(image, intr.width_px, intr.height_px, bits)
    grey = frame.grey_dn.astype(np.float64)
    surface = surface_of(setup0)
    fit = fit_geometry(grey, intr, surface, options)
    t_fit = time.perf_counter() - t0

    cfg = RenderImageConfig.model_validate(twin_tables(camera, epoch_utc, overrides, fit.pose, spp, seed))
    setup = build_setup(cfg)
    result = setup.render()
    # The electron rate as the sensor weighs it: a colour camera's white balance scales each channel's sites before
    # the ADC, so the demosaiced grey the fit compares with is the mean of the balanced channels.
    wb = np.asarray(getattr(setup.sensor, "white_balance_rgb", None) or (1.0, 1.0, 1.0), dtype=np.float64)
    e = np.asarray(result.electrons_per_s, dtype=np.float64)
    e = np.repeat(e[:, :, None], 3, axis=2) if e.ndim == 2 else e * wb
    rows_ok = measure.good_rows(grey)
    weight = np.broadcast_to(rows_ok[:, None], grey.shape).astype(float)
    dark_dn = measure.background(grey, fit.circle, rows_ok)["dark_dn"]
    angles = limb_angles(fit)
    clean = np.where(rows_ok[:, None], grey, np.median(grey))
    real_width = measure.edge_spread(clean, fit.circle, angles)["width_10_90_px_median"]
    psf = twin_psf(cfg.optics, setup.optics.psf_kernel)
    # The camera's black level and response curve are the preset's (camera properties); the frame's sky, which the
    # halo and the veil light, is not its black level.
    sensor = setup.sensor
    black_dn = float(getattr(sensor, "black_offset_dn", 0))
    gamma = float(getattr(sensor, "response_gamma", 1.0))
    sigma_px = psf_for_edge_width(e, fit.circle, angles, real_width, psf, gamma=gamma)
    chain = refine_camera(e, grey, intr, weight, black_dn, psf, sigma_px, fit.camera.vignetting, gamma)

    # The twin through the sensor: the exposure that gives the fitted amplitude through the sensor's response; the
    # PSF the preset's with the fitted core.
    vmap = radial_vignetting(intr, chain.vignetting)
    optics = OpticsSetup(
        setup.optics.distortion, psf.kernel(chain.psf_sigma_px), vmap, setup.optics.psf_name, psf.veiling_glare
    )
    if sensor is not None and hasattr(sensor, "gain_e_per_dn"):
        sensor = dataclasses.replace(sensor, exposure_s=chain.exposure_s(sensor.full_well_e, sensor.gain_e_per_dn))
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(10,)))
    shot = capture(result.electrons_per_s, result.labels, intr, optics, sensor, (0.0, 0.0, 0.0), rng)
    mosaic = np.asarray(shot.image, dtype=np.float32)
    full_scale = float(2 ** getattr(sensor, "bit_depth", 8) - 1)
    saturated = float(np.mean(mosaic >= full_scale))
    # Sites whose well filled (the sensor's own count, before the gains and the curve): such a site reads a flat DN
    # below the ADC's top code when its gain is under 1, which the top-code count above does not see.
    well_full = int(shot.columns.get("sensor_saturated_pixels", 0))
    twin_rgb = demosaic(mosaic) if mosaic.ndim == 2 else np.moveaxis(mosaic, 2, 0)
    twin_grey = twin_rgb.mean(axis=0)

    # A Lambert twin at the same pose and disk flux, through the same (noiseless) chain: the law's shape on the Sun
    # line.
    lam_cfg = RenderImageConfig.model_validate(
        apply_overrides(cfg.model_dump(mode="json"), ["scene.photometry=lambert", "render.spp=8"])
    )
    lam = build_setup(lam_cfg).render()
    le = np.asarray(lam.electrons_per_s, dtype=np.float64)
    le = le * wb if le.ndim == 3 else np.repeat(le[:, :, None], 3, axis=2)
    le *= float(np.sum(e) / max(np.sum(le), 1e-30))
    lam_signal = chain_signal(le, psf, chain.psf_sigma_px, chain.gamma, chain.scale, vmap)
    lambert_grey = chain.amplitude_dn * lam_signal.mean(axis=0) + chain.black_dn

    record = measurements(
        frame, grey, twin_rgb, twin_grey, mosaic if mosaic.ndim == 2 else None, lambert_grey, fit, rows_ok, black_dn
    )
    # The best estimate of the real frame's truth: the CAD circle of the fitted pose (the twin's own label), with the
    # horizon fit's covariance carried to pixels (centre: f sigma_xy / z; radius: its range term).
    cr, ct = record["colour"]["real"], record["colour"]["twin"]
    if getattr(sensor, "white_balance_rgb", None) is not None and "r_over_g_sites" in cr and "r_over_g_sites" in ct:
        record["colour"]["white_balance_fit"] = {
            "current": [float(g) for g in wb],
            "fitted": [
                float(wb[0] * (cr["r_over_g_sites"] / ct["r_over_g_sites"]) ** (1.0 / chain.gamma)),
                float(wb[1]),
                float(wb[2] * (cr["b_over_g_sites"] / ct["b_over_g_sites"]) ** (1.0 / chain.gamma)),
            ],
            "how": "one fixed-point step: each gain times the real / twin ratio of its sites to G's, to the power "
            "1 / response_gamma (the ratios go as the gains to that power; quantisation and noise move them by "
            "under 1 %)",
        }
    lab = result.labels
    r_cam = np.asarray(fit.geometry.r_cam_km)
    sig = np.sqrt(np.diag(fit.r_cam_limb_cov_km2))
    truth = {
        "center_x_px": float(lab.center_x_px),
        "center_y_px": float(lab.center_y_px),
        "radius_px": float(lab.radius_px),
        "sigma_center_px": float(intr.fx_px * np.hypot(sig[0], sig[1]) / r_cam[2]),
        "sigma_radius_px": float(lab.radius_px * sig[2] / np.linalg.norm(r_cam)),
        "how": "CAD circle of the twin's fitted pose (horizon fit on the IAU ellipsoid with the fitted attitude); "
        "sigma from the horizon fit's covariance only (the fast model's systematic errors are not in it)",
    }
    radii = setup.inputs.spec.radii_km
    args = (intr, fit.pose.dcm_cn, setup.dcm_bn, surface.sun_inertial, radii, model_path)
    real_methods = methods_on_frame(grey, *args, frame.mosaic_dn)
    twin_methods = methods_on_frame(twin_grey, *args, mosaic if mosaic.ndim == 2 else None)
    lon, lat = planetocentric_lonlat_deg(setup.dcm_bn @ fit.pose.position_km)
    sun_cam = fit.pose.dcm_cn @ surface.sun_inertial
    diff = twin_grey - grey
    lit = measure.lit_mask(grey) & rows_ok[:, None]
    real_errors = method_errors(real_methods, truth)
    twin_errors = method_errors(twin_methods, truth)
    record["sim_to_real_gap_px"] = sim_to_real_gap(real_errors, twin_errors)
    # The truth estimate is the limb method's own answer on the real frame; its systematic error is about that
    # method's error on the twin, whose truth (the same CAD circle: the twin is rendered at the fitted pose) is exact.
    if "error" not in twin_errors.get("limb", {"error": ""}):
        truth["systematic_center_px"] = twin_errors["limb"]["center_error_px"]
        truth["systematic_radius_px"] = abs(twin_errors["limb"]["radius_error_px"])
        truth["how"] += "; systematic error about the limb method's error on the twin (exact truth there)"
    if heldout is not None:
        from .heldout import methods_on_renders

        held = methods_on_renders(heldout, model_path=model_path)
        record["heldout"] = {"dataset": str(heldout), "frames_used": held["frames_used"], "summary": held["summary"]}
        record["sim_to_real_gap_vs_heldout_px"] = {
            name: (
                {"error": e.get("error") or held["summary"].get(name, {}).get("failure_reason", "no frames")}
                if "error" in e or not held["summary"].get(name, {}).get("n")
                else {
                    "center_gap_px": e["center_error_px"] - held["summary"][name]["center_error_px_median"],
                    "radius_gap_px": abs(e["radius_error_px"]) - held["summary"][name]["radius_error_px_median_abs"],
                }
            )
            for name, e in real_errors.items()
        }
    record.update(
        {
            "image": str(image),
            "camera": camera,
            "epoch_utc": epoch_utc,
            "pose": {
                "position_km": fit.pose.position_km.tolist(),
                "dcm_cn": fit.pose.dcm_cn.tolist(),
                "attitude_quaternion": quaternion_from_dcm(fit.pose.dcm_cn).tolist(),
                "range_km": float(np.linalg.norm(fit.pose.position_km)),
                "sub_spacecraft_lon_deg": float(lon),
                "sub_spacecraft_lat_deg": float(lat),
                "r_cam_km": list(fit.geometry.r_cam_km),
                "phase_deg": fit.geometry.phase_deg,
                "sun_angle_deg": fit.geometry.sun_angle_deg,
                "azimuth_deg": fit.geometry.azimuth_deg,
            },
            "sun_direction_cam": sun_cam.tolist(),
            "sun_direction_inertial": surface.sun_inertial.tolist(),
            "fit": {
                "parameters_sigma": fit.sigma,
                "fast_model_residual_rms_dn": fit.residual_rms_dn,
                "grid_best": fit.grid_best,
                "azimuth_scan_best": sorted(fit.azimuth_scan, key=lambda d: -d["ncc"])[:5],
                "r_cam_limb_km": fit.r_cam_limb_km.tolist(),
                "r_cam_limb_sigma_km": np.sqrt(np.diag(fit.r_cam_limb_cov_km2)).tolist(),
                "seconds": t_fit,
            },
            "camera_fitted": {
                "exposure_s": getattr(sensor, "exposure_s", None),
                "amplitude_dn": chain.amplitude_dn,
                "amplitude_scale_e_per_s": chain.scale,
                "response_gamma": chain.gamma,
                "black_dn": chain.black_dn,
                "black_from": "the camera preset (held: the frame's sky is lit by the halo and the veil)",
                "dark_dn_real": dark_dn,
                "psf_sigma_px": chain.psf_sigma_px,
                "psf_from": "core sigma: the real lit limb's 10-90 % width; the rest of the kernel: the preset",
                "psf": psf.describe(chain.psf_sigma_px),
                "vignetting_at_corner": chain.vignetting,
                "sigma": chain.sigma,
                "twin_saturated_fraction": saturated,
                "twin_well_full_sites": well_full,
            },
            "residuals": {
                "noiseless_chain_rms_dn": chain.rms_dn,
                "twin_minus_real_rms_dn": float(np.sqrt(np.mean(diff[rows_ok] ** 2))),
                "twin_minus_real_rms_dn_lit": float(np.sqrt(np.mean(diff[lit] ** 2))),
                "twin_minus_real_mean_dn_lit": float(np.mean(diff[lit])),
            },
            "limb_circle_px": fit.circle.as_dict(),
            "limb_angles_rad": angles.tolist(),
            "frame_shape_px": list(grey.shape),
            "methods": real_methods,
            "truth_estimate": truth,
            "method_errors": {"real": method_errors(real_methods, truth), "twin": method_errors(twin_methods, truth)},
            "methods_on_twin": twin_methods,
            "render": {
                "variant": result.variant,
                "spp": cfg.render.spp,
                "seconds": result.render_time_s,
                "law": cfg.scene.photometry.law,
                "albedo_map": cfg.scene.albedo_map,
            },
            "seconds_total": time.perf_counter() - t0,
        }
    )
    record["realism"] = [row.as_dict() for row in realism_table(record)]
    record["methods_table"] = methods_table(record)
    out_dir.mkdir(parents=True, exist_ok=True)
    real8, twin8 = _to8(frame.rgb_dn), _to8(twin_rgb)
    _write_rgb(out_dir / "real.png", real8)
    _write_rgb(out_dir / "twin.png", twin8)
    _write_rgb(
        out_dir / "side_by_side.png",
        np.concatenate([real8, np.full((real8.shape[0], 8, 3), 255, np.uint8), twin8], axis=1),
    )
    scale = float(max(np.percentile(np.abs(diff[rows_ok]), 99.5), 1.0))
    record["difference_png_scale_dn"] = scale
    _write_rgb(out_dir / "difference.png", _diverging(diff / scale))
    if figures:
        record["figures"] = write_figures(out_dir, record, grey, twin_grey)
    write_json(out_dir / "twin.json", record)
    return record


def _diverging(x: np.ndarray) -> np.ndarray:
    """-1 .. 1 -> blue .. white .. red, ``(H, W, 3)`` uint8."""
    x = np.clip(x, -1, 1)
    r = np.where(x > 0, 1.0, 1.0 + x)
    b = np.where(x < 0, 1.0, 1.0 - x)
    g = 1.0 - np.abs(x)
    return (255 * np.stack([r, g, b], axis=2)).astype(np.uint8)


def limb_angles(fit, count: int = 180) -> np.ndarray:
    """Up to ``count`` distinct position angles (rad, about the limb circle's centre) of the fit's lit-limb points:
    where the edge is scanned, on the real frame and on its twin alike."""
    c = fit.circle
    a = np.unique(
        np.round(np.arctan2(fit.limb_points_px[:, 1] - c.center_y_px, fit.limb_points_px[:, 0] - c.center_x_px), 2)
    )
    return a[:: max(1, len(a) // count)]


def measurements(
    frame: Frame,
    grey: np.ndarray,
    twin_rgb: np.ndarray,
    twin_grey: np.ndarray,
    twin_mosaic: np.ndarray | None,
    lambert_grey: np.ndarray,
    fit,
    rows_ok: np.ndarray,
    black_dn: float = 0.0,
) -> dict:
    """The real-versus-twin numbers of :mod:`marsopnav.fidelity.measure` (part of ``twin.json``); the halo rings
    are measured above the camera's black level ``black_dn`` (the same camera: real and twin)."""
    circle = fit.circle
    angles = limb_angles(fit)
    clean = np.where(rows_ok[:, None], grey, np.median(grey))
    twin_clean = np.where(rows_ok[:, None], twin_grey, np.median(twin_grey))
    edge = {"real": measure.edge_spread(clean, circle, angles), "twin": measure.edge_spread(twin_clean, circle, angles)}
    sun_angle = float(np.degrees(np.arctan2(*(fit.pose.dcm_cn @ fit.sun_inertial)[1::-1])))
    sun = {
        "real": measure.sun_line_profile(clean, circle, sun_angle),
        "twin_hapke": measure.sun_line_profile(twin_clean, circle, sun_angle),
        "twin_lambert": measure.sun_line_profile(lambert_grey, circle, sun_angle),
    }
    rp, tp = np.array(sun["real"]["profile"], dtype=float), np.array(sun["twin_hapke"]["profile"], dtype=float)
    pos = np.array(sun["real"]["position_r"])
    on_disk = (np.abs(pos) <= 0.95) & np.isfinite(rp) & np.isfinite(tp)
    sun["shape_rms_twin_minus_real"] = float(np.sqrt(np.mean((tp[on_disk] - rp[on_disk]) ** 2)))
    lit_real = measure.lit_mask(clean) & rows_ok[:, None]
    interior = measure.disk_interior(grey.shape, circle, lit_real)
    bg_real = measure.background(grey, circle, rows_ok, black_dn=black_dn)
    bg_twin = measure.background(twin_grey, circle, rows_ok, black_dn=black_dn)
    sky_r = tuple(float(np.median(frame.rgb_dn[k][measure.radius_map(grey.shape, circle) > 1.5])) for k in range(3))
    sky_t = tuple(float(np.median(twin_rgb[k][measure.radius_map(grey.shape, circle) > 1.5])) for k in range(3))
    colour = {
        "real": measure.colour_ratios(frame.rgb_dn, interior, sky_r, frame.mosaic_dn),
        "twin": measure.colour_ratios(twin_rgb, interior, sky_t, twin_mosaic),
    }
    detail = measure.albedo_detail(clean, twin_clean, interior)
    iou = {}
    for frac in (0.1, 0.25):
        a = measure.lit_mask(clean, frac) & rows_ok[:, None]
        b = measure.lit_mask(twin_clean, frac) & rows_ok[:, None]
        iou[f"{frac:.2f}"] = float(np.sum(a & b) / max(np.sum(a | b), 1))
    return {
        "edge_spread": edge,
        "sun_line": sun,
        "colour": colour,
        "background": {"real": bg_real, "twin": bg_twin},
        "albedo_detail": detail,
        "lit_region_iou": iou["0.25"],
        "lit_region_iou_by_threshold": iou,
    }


def write_figures(out_dir: Path, record: dict, grey: np.ndarray, twin_grey: np.ndarray) -> list[str]:
    """The measurement figures (PNG) of a twin record; returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(out_dir / name, dpi=90)
        plt.close(fig)
        names.append(name)

    e = record["edge_spread"]
    fig, ax = plt.subplots(figsize=(6, 4))
    for key, style in (("real", "k-"), ("twin", "r--")):
        if e[key].get("n"):
            ax.plot(
                e[key]["offsets_px"],
                e[key]["mean_profile"],
                style,
                label=f"{key}: 10-90 % {e[key]['width_10_90_px_median']:.2f} px (n = {e[key]['n']})",
            )
    ax.set_xlabel("distance from the lit limb, px (outwards)")
    ax.set_ylabel("normalised intensity")
    ax.set_title("Lit-limb edge spread")
    ax.legend()
    save(fig, "edge_spread.png")

    s = record["sun_line"]
    fig, ax = plt.subplots(figsize=(6, 4))
    for key, style in (("real", "k-"), ("twin_hapke", "r--"), ("twin_lambert", "b:")):
        prof = np.array([np.nan if v is None else v for v in s[key]["profile"]])
        ax.plot(s[key]["position_r"], prof, style, label=f"{key}: I(0.9R)/I(0) = {s[key]['ratio_0p9_to_centre']:.2f}")
    ax.set_xlabel("position along the Sun line, disk radii (+1: lit limb)")
    ax.set_ylabel("intensity / maximum")
    ax.set_title(f"Sun-line profile (shape rms twin - real {s['shape_rms_twin_minus_real']:.3f})")
    ax.legend(fontsize=8)
    save(fig, "sun_line.png")

    c = record["colour"]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    x = np.arange(2)
    ax.bar(x - 0.2, [c["real"]["r_over_g"], c["real"]["b_over_g"]], 0.4, label="real")
    ax.bar(x + 0.2, [c["twin"]["r_over_g"], c["twin"]["b_over_g"]], 0.4, label="twin")
    ax.set_xticks(x, ["R/G", "B/G"])
    ax.set_title("Colour ratios over the disk")
    ax.legend()
    save(fig, "colour.png")

    b = record["background"]
    fig, ax = plt.subplots(figsize=(6, 4))
    rings = list(b["real"]["halo_dn"])
    for k, key in enumerate(("real", "twin")):
        ax.bar(
            np.arange(len(rings)) + (k - 0.5) * 0.4,
            [b[key]["halo_dn"][r] or 0 for r in rings],
            0.4,
            label=f"{key}: dark {b[key]['dark_dn']:.1f} DN, noise {b[key]['noise_dn']:.2f} DN, "
            f"hot {b[key]['hot_pixels']}",
        )
    ax.set_xticks(np.arange(len(rings)), [f"{r} px" for r in rings])
    ax.set_ylabel("mean excess over the dark level, DN")
    ax.set_title("Light outside the limb (halo) and the sky")
    ax.legend(fontsize=7)
    save(fig, "background.png")

    fig, ax = plt.subplots(figsize=(6, 4))
    for key, style in (("real", "k.-"), ("twin", "r.--")):
        prof = b[key]["halo_profile"]
        d, f = np.array(prof["distance_px"]), np.array(prof["fraction"])
        keep = f > 0
        ax.loglog(d[keep], f[keep], style, label=key)
    psf = record["camera_fitted"]["psf"]
    ax.set_xlabel("distance outside the lit limb, px")
    ax.set_ylabel("mean excess over the sky / disk level")
    ax.set_title(f"Halo: real vs twin (PSF {psf['kind']}, halo fraction {psf.get('halo_fraction', 0):.3f})")
    ax.legend()
    save(fig, "halo.png")

    d = record["albedo_detail"]
    circle = record["limb_circle_px"]
    from .limb import Circle

    circ = Circle(circle["center_x_px"], circle["center_y_px"], circle["radius_px"], circle["rms_px"])
    lit = measure.disk_interior(grey.shape, circ, measure.lit_mask(grey))
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, img, title in ((axes[0], grey, "real"), (axes[1], twin_grey, "twin")):
        bp = measure.band_pass(img, lit)
        ax.imshow(bp, cmap="gray", vmin=-0.1, vmax=0.1)
        ax.set_title(f"{title}: band-pass rms {d['band_pass_rms_' + title]:.3f}")
        ax.axis("off")
    fig.suptitle(
        f"Albedo detail: NCC {d['ncc_zero_shift']:.2f} (best {d['ncc_best']:.2f} at shift {d['best_shift_px']} px)"
    )
    save(fig, "albedo_detail.png")
    return names
