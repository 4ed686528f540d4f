"""Real camera frames: reading a raw Bayer mosaic through the renderer's own Bayer path, and its phase.

A raw frame is ``H x W`` samples of ``bit_depth`` bits in row-major order (8-bit: one byte per sample; 9-16 bit:
little-endian uint16), column ``i`` along +x and row ``j`` along +y as in :mod:`marsopnav.scenes.frames`. The
colour filter array is the renderer's RGGB (:data:`marsopnav.renderer.sensor.BAYER_RGGB`: R at even row and even
column); :func:`bayer_phase` finds which of the four 2 x 2 phases a mosaic has, by comparing it with a demosaiced
image of the same frame (a demosaic that keeps the measured samples reproduces the mosaic exactly at the sites of
each sample's own colour).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from marsopnav.renderer.sensor import BAYER_RGGB, bayer_masks, demosaic_bilinear
from marsopnav.scenes.errors import DataError, UserInputError

#: The four Bayer phases, named by the colours of the top-left 2 x 2 block read row by row.
PHASES = ("rggb", "grbg", "gbrg", "bggr")


class FrameError(DataError):
    """A real frame that cannot be read (missing file, wrong size, unreadable image); the message names the file."""


@dataclass(frozen=True)
class Frame:
    """A real frame: the raw mosaic ``(H, W)`` (float32 DN; None for an already demosaiced image) and the R, G, B
    image ``(3, H, W)`` float32 DN (the renderer's bilinear demosaic of the mosaic, or the file's channels)."""

    mosaic_dn: np.ndarray | None
    rgb_dn: np.ndarray
    path: str

    @property
    def grey_dn(self) -> np.ndarray:
        """The mean of R, G, B, ``(H, W)`` float32 DN: the intensity the geometry is fitted on."""
        return self.rgb_dn.mean(axis=0)


def read_raw_mosaic(path, width_px: int, height_px: int, bit_depth: int = 8) -> np.ndarray:
    """The ``(H, W)`` float32 mosaic in a headerless raw file (see the module docstring for the layout)."""
    path = Path(path)
    if not path.is_file():
        raise FrameError(f"{path}: no such raw frame")
    dtype = np.uint8 if bit_depth <= 8 else np.dtype("<u2")
    data = np.fromfile(path, dtype=dtype)
    if data.size != width_px * height_px:
        raise FrameError(
            f"{path}: {data.size} samples of {bit_depth} bits, expected {width_px} x {height_px} = "
            f"{width_px * height_px} (the camera's resolution_px)"
        )
    return data.reshape(height_px, width_px).astype(np.float32)


def phase_shift(phase: str) -> tuple[int, int]:
    """(row, column) offset that turns a mosaic of ``phase`` into RGGB (R at even row and column)."""
    if phase not in PHASES:
        raise UserInputError(f"Bayer phase {phase!r}: expected one of {', '.join(PHASES)}")
    return {"rggb": (0, 0), "grbg": (0, 1), "gbrg": (1, 0), "bggr": (1, 1)}[phase]


def bayer_phase(mosaic: np.ndarray, rgb: np.ndarray) -> tuple[str, dict[str, float]]:
    """The Bayer phase of ``mosaic`` ``(H, W)`` given a demosaiced ``rgb`` ``(3, H, W)`` of the same frame.

    For each phase, the mean absolute difference (DN) between the mosaic and the demosaiced channel the phase puts
    at each site; the phase with the smallest is returned with all four scores. A demosaic that keeps measured
    samples scores 0 at the true phase.
    """
    mosaic = np.asarray(mosaic, dtype=np.float64)
    rgb = np.asarray(rgb, dtype=np.float64)
    h, w = mosaic.shape
    h2, w2 = h - h % 2, w - w % 2
    scores = {}
    for name in PHASES:
        dy, dx = phase_shift(name)
        jj, ii = np.meshgrid((np.arange(h2) + dy) % 2, (np.arange(w2) + dx) % 2, indexing="ij")
        ch = BAYER_RGGB[jj, ii]
        picked = np.take_along_axis(rgb[:, :h2, :w2], ch[None], axis=0)[0]
        scores[name] = float(np.mean(np.abs(picked - mosaic[:h2, :w2])))
    return min(scores, key=scores.get), scores


def demosaic(mosaic: np.ndarray, phase: str = "rggb") -> np.ndarray:
    """``(3, H, W)`` R, G, B of a mosaic of the given phase, through the renderer's bilinear RGGB demosaic (the
    mosaic is shifted to RGGB by reflecting one row/column at the edges and shifted back)."""
    dy, dx = phase_shift(phase)
    m = np.asarray(mosaic, dtype=np.float32)
    if (dy, dx) == (0, 0):
        return demosaic_bilinear(m)
    padded = np.pad(m, ((dy, 0), (dx, 0)), mode="reflect")
    return demosaic_bilinear(padded)[:, dy:, dx:]


def channel_sites(shape: tuple[int, int]) -> np.ndarray:
    """``(3, H, W)`` bool: where an RGGB mosaic measured R, G and B."""
    return bayer_masks(shape)


def load_frame(path, width_px: int, height_px: int, bit_depth: int = 8, phase: str = "rggb") -> Frame:
    """A real frame from a headerless ``.raw`` mosaic (demosaiced by the renderer's path) or from an image file
    (PNG/TIFF, grey or colour, read as is)."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FrameError(f"{path}: no such image")
    if path.suffix.lower() == ".raw":
        mosaic = read_raw_mosaic(path, width_px, height_px, bit_depth)
        return Frame(mosaic, demosaic(mosaic, phase), str(path))
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
    if img is None:
        raise FrameError(f"{path}: not an image OpenCV can read (use .raw, PNG or TIFF)")
    img = img.astype(np.float32)
    if img.ndim == 2:
        rgb = np.stack([img] * 3)
    else:
        rgb = np.moveaxis(img[:, :, 2::-1], 2, 0)  # OpenCV's BGR(A) -> R, G, B
    if rgb.shape[1:] != (height_px, width_px):
        raise FrameError(f"{path}: {rgb.shape[2]} x {rgb.shape[1]} px, the camera has {width_px} x {height_px}")
    return Frame(None, np.ascontiguousarray(rgb), str(path))
