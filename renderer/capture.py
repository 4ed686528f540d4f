"""From the rendered photo-electron rate to the image the camera records: optics, then the sensor.

Order (REFERENCE section 5, and :mod:`marsopnav.renderer.optics`): Brown-Conrady distortion (the ideal pinhole
render resampled, flux conserved), the PSF, any extra vignetting map, motion smear over the exposure (physical
sensors only: the smear's length is rate times exposure), then the detector:
:func:`marsopnav.renderer.sensor.expose` for a physical sensor (uint16 DN), or for the ``paper-basilisk`` mode the
render tone-mapped to 8 bits (linear scale putting the 99.5th percentile of lit pixels at white, sRGB
encoded, as a display render) and :func:`marsopnav.renderer.basilisk_camera.corrupt` (uint8). With no sensor the
image is the electron rate itself (float32).

With distortion on, the labels gain the distorted CAD centre and 72 points of the distorted limb (the ideal labels
stay as they are).

The three detector modes share one small protocol, :class:`Detector` (``record``): :class:`PhysicalDetector`,
:class:`BasiliskDetector` and :class:`NoDetector`; :func:`detector` picks one for a sensor's parameters.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .basilisk_camera import BasiliskParams, corrupt
from .camera import Intrinsics
from .imageio import tonemap_preview
from .optics import (
    BrownConrady,
    apply_psf,
    distort_image,
    distort_limb,
    distorted_center,
    image_rate_px_per_s,
    motion_smear_kernel,
    roll_smear_px,
    veiling_glare,
)
from .sensor import SensorParams, auto_exposure, bayer_mosaic, expose

LIMB_POINTS = 72


@dataclass(frozen=True)
class OpticsSetup:
    """Optics applied to the render: distortion, a PSF kernel (or None), a transmission map (or None) and the
    veiling glare's fraction (after the PSF, per channel: :func:`marsopnav.renderer.optics.veiling_glare`)."""

    distortion: BrownConrady = BrownConrady()
    psf_kernel: np.ndarray | None = None
    vignetting_map: np.ndarray | None = None
    psf_name: str = "none"
    veiling_glare: float = 0.0


@dataclass
class Capture:
    """The recorded image and the per-image columns that describe how it was made."""

    image: np.ndarray
    columns: dict = field(default_factory=dict)


def _scalars(info: dict, prefix: str) -> dict:
    out = {}
    for k, v in info.items():
        if isinstance(v, (bool, np.bool_)):
            out[prefix + k] = bool(v)
        elif isinstance(v, (int, float, np.integer, np.floating)):
            out[prefix + k] = v.item() if isinstance(v, np.generic) else v
        elif isinstance(v, str):
            out[prefix + k] = v
    return out


def _per_channel(fn, img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return np.asarray(fn(img), dtype=np.float32)
    return np.stack([np.asarray(fn(img[:, :, k]), dtype=np.float32) for k in range(img.shape[2])], axis=2)


def capture(
    electrons_per_s: np.ndarray,
    labels,
    intr: Intrinsics,
    optics: OpticsSetup,
    sensor,
    attitude_rate_deg_per_s,
    rng: np.random.Generator,
) -> Capture:
    """The image a camera with ``optics`` and ``sensor`` records of ``electrons_per_s`` (e-/s per pixel).

    A colour render ``(H, W, 3)`` (R, G, B behind a colour filter array) passes the optics per channel, then a
    physical sensor sees its RGGB Bayer mosaic (:func:`marsopnav.renderer.sensor.bayer_mosaic`, R at even rows
    and columns); the ``paper-basilisk`` mode corrupts the tone-mapped colour image, as Basilisk does.
    """
    img = np.asarray(electrons_per_s, dtype=np.float32)
    cols: dict = {
        "optics_psf": optics.psf_name,
        "distortion": [
            optics.distortion.k1,
            optics.distortion.k2,
            optics.distortion.k3,
            optics.distortion.p1,
            optics.distortion.p2,
        ],
    }
    if not optics.distortion.is_identity:
        img = _per_channel(lambda x: distort_image(x, intr, optics.distortion), img)
        if np.isfinite(labels.center_x_px):
            cx, cy = distorted_center((labels.center_x_px, labels.center_y_px), intr, optics.distortion)
            cols.update(center_x_distorted_px=float(cx), center_y_distorted_px=float(cy))
        else:
            cols.update(center_x_distorted_px=None, center_y_distorted_px=None)
        try:
            if not np.all(np.isfinite(labels.conic)):
                raise ValueError("Mars is behind the camera")
            limb = distort_limb(labels.conic, intr, optics.distortion, n=LIMB_POINTS)
            cols["limb_distorted_px"] = np.asarray(limb, dtype=float).ravel().tolist()
        except ValueError:
            cols["limb_distorted_px"] = None  # no ellipse in the image (behind the camera, or a hyperbola near Mars)
    if optics.psf_kernel is not None:
        img = _per_channel(lambda x: apply_psf(x, optics.psf_kernel), img)
    if optics.veiling_glare > 0:
        img = _per_channel(lambda x: veiling_glare(x, optics.veiling_glare), img)
    if optics.vignetting_map is not None:
        img = img * (optics.vignetting_map if img.ndim == 2 else optics.vignetting_map[:, :, None])
    image, recorded = detector(sensor).record(img, intr, np.asarray(attitude_rate_deg_per_s, dtype=float), rng)
    cols.update(recorded)
    return Capture(image, cols)


class Detector(Protocol):
    """A detector mode: the image it records of an electron-rate image (after the optics) and its columns."""

    def record(
        self, img: np.ndarray, intr: Intrinsics, attitude_rate_deg_per_s: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, dict]: ...


@dataclass(frozen=True)
class NoDetector:
    """``sensor.mode = "none"``: the electron rate itself (float32, e-/s)."""

    def record(self, img, intr, attitude_rate_deg_per_s, rng):
        return img.astype(np.float32), {"sensor_mode": "none", "exposure_s": float("nan")}


@dataclass(frozen=True)
class BasiliskDetector:
    """The ``paper-basilisk`` mode: tone-mapped to 8 bits, then Basilisk's corruptions (uint8)."""

    params: BasiliskParams

    def record(self, img, intr, attitude_rate_deg_per_s, rng):
        img8 = tonemap_preview(img)
        if img8.ndim == 3:  # Basilisk works on OpenCV's BGR order
            out, info = corrupt(np.ascontiguousarray(img8[:, :, ::-1]), self.params, rng)
            out = np.ascontiguousarray(out[:, :, ::-1])
        else:
            out, info = corrupt(img8, self.params, rng)
        cols = {
            "sensor_mode": "basilisk",
            "exposure_s": float("nan"),
            "sensor": json.dumps(dataclasses.asdict(self.params)),
        }
        cols.update(_scalars(info, "sensor_"))
        return out, cols


@dataclass(frozen=True)
class PhysicalDetector:
    """A physical sensor (:func:`marsopnav.renderer.sensor.expose`, uint16 DN), with motion smear over the
    exposure and the RGGB mosaic of a colour render (whose sites get the sensor's ``white_balance_rgb`` gains
    before the ADC). Auto-exposure is chosen here (the smear needs its length) and
    recorded as ``sensor_auto_exposure`` and ``sensor_auto_exposure_capped`` (at ``auto_exposure_max_s``)."""

    params: SensorParams

    def record(self, img, intr, attitude_rate_deg_per_s, rng):
        p, rate = self.params, attitude_rate_deg_per_s
        auto = p.exposure_s is None
        exposure = auto_exposure(img, p) if auto else p.exposure_s
        cols: dict = {}
        if np.any(rate[:2] != 0):
            kernel = motion_smear_kernel(image_rate_px_per_s(rate[:2], intr.fx_px), exposure)
            img = _per_channel(lambda x: apply_psf(x, kernel), img)
        cfa = None
        if img.ndim == 3:
            img = bayer_mosaic(np.moveaxis(img, 2, 0)).astype(np.float32)
            cfa = cols["cfa"] = "rggb"
        dn, info = expose(img, p, rng, exposure_s=exposure, cfa=cfa)
        info.update(auto_exposure=auto, auto_exposure_capped=bool(auto and exposure >= p.auto_exposure_max_s))
        cols.update(
            sensor_mode="physical",
            exposure_s=float(exposure),
            sensor=json.dumps(dataclasses.asdict(p)),
            roll_smear_px=roll_smear_px(rate[2], exposure, intr),
        )
        cols.update(_scalars(info, "sensor_"))
        return dn, cols


_DETECTORS = {SensorParams: PhysicalDetector, BasiliskParams: BasiliskDetector}


def detector(sensor) -> Detector:
    """The detector for a sensor's parameters: ``SensorParams``, ``BasiliskParams`` or ``None`` (no sensor)."""
    if sensor is None:
        return NoDetector()
    kind = _DETECTORS.get(type(sensor))
    if kind is None:
        raise TypeError(f"unknown sensor {type(sensor).__name__}")
    return kind(sensor)
