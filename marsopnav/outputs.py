"""Files written by ``marsopnav render-image``: images in physical units, a preview and the labels."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from marsopnav import __version__, git_commit
from marsopnav.renderer.imageio import tonemap_preview, write_exr, write_json, write_png


def render_metadata(cfg, setup, result) -> dict:
    """Provenance and calibration that travel with a render's labels."""
    intr = setup.intrinsics
    return {
        "marsopnav_version": __version__,
        "code_commit": git_commit(),
        "mitsuba_variant": result.variant,
        "render_method": setup.inputs.spec.method,
        "render_time_s": result.render_time_s,
        "epoch_utc": setup.epoch.utc_iso,
        "epoch_tdb_jd": setup.epoch.tdb_jd1 + setup.epoch.tdb_jd2,
        "intrinsics": {
            "width_px": intr.width_px,
            "height_px": intr.height_px,
            "fx_px": intr.fx_px,
            "fy_px": intr.fy_px,
            "cx_px": intr.cx_px,
            "cy_px": intr.cy_px,
            "pixel_pitch_mm": intr.pixel_pitch_mm,
            "focal_length_mm": intr.focal_length_mm,
        },
        "aperture_area_m2": setup.aperture_area_m2,
        "dcm_bn": setup.dcm_bn.tolist(),
        "spectral_response": cfg.camera.spectral_response,
        "units": {
            "radiance.exr": "W m^-2 sr^-1 (integral of L(lambda) R(lambda) over wavelength)",
            "electrons_per_s.exr": "photo-electrons per second per pixel",
        },
        "config": cfg.model_dump(mode="json"),
    }


def render_record(cfg, setup, result, shot=None) -> dict:
    """What ``labels.json`` holds: the truth labels, the sensor's columns and parameters (with a ``shot``) and the
    provenance (:func:`render_metadata`)."""
    labels = result.labels.to_dict()
    if shot is not None:
        labels.update({k: v for k, v in shot.columns.items() if k != "sensor"})
        labels["sensor_params"] = json.loads(shot.columns["sensor"]) if "sensor" in shot.columns else None
    labels["metadata"] = render_metadata(cfg, setup, result)
    return labels


def write_render_outputs(directory: Path, cfg, setup, result, shot=None) -> list[Path]:
    """Write a render's outputs into ``directory`` (``raw.png`` too when a sensor ``shot`` is given)."""
    d = Path(directory)
    paths = [d / "radiance.exr", d / "electrons_per_s.exr", d / "preview.png", d / "labels.json"]
    write_exr(paths[0], result.radiance_w_per_m2_sr)
    write_exr(paths[1], result.electrons_per_s)
    write_png(paths[2], tonemap_preview(result.electrons_per_s))  # RGB for a colour filter array
    if shot is not None and shot.image.dtype in (np.uint8, np.uint16):
        paths.insert(3, d / "raw.png")
        write_png(paths[3], shot.image)
    write_json(paths[-1], render_record(cfg, setup, result, shot))
    return paths
