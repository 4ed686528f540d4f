"""Trajectories from SPICE kernels (``[job.trajectory.spice]``; the optional extra ``spice``, with spiceypy).

Given a mission's kernels, the camera's position at each epoch is minus the state of ``target`` (Mars) seen from
``observer`` (``spkezr``, with the light-time and stellar-aberration correction ``aberration``), in ``frame`` and
rotated into J2000 (marsopnav's frame N; SPICE's J2000 and ICRF differ by tens of milliarcseconds). With
``camera_frame`` the attitude is ``pxform("J2000", camera_frame)`` (a CK and an FK), which is ``dcm_CN``: the camera
frame must follow marsopnav's convention, +z along the boresight, +x along the image's samples (right), +y along
its lines (down). Without it the job's pointing applies. With ``instrument`` the intrinsics come from its IK: the
pixel counts ``INS<id>_PIXEL_SAMPLES`` and ``INS<id>_PIXEL_LINES`` and the edge-to-edge field of view along the
samples of the rectangular ``INS<id>_FOV_*`` definition (``getfov``), so a user renders the view of a real frame.

Epochs are UTC, converted to TDB (SPICE's ET) by ERFA as everywhere in marsopnav, so no leapseconds kernel is
needed. With ``LT+S`` SPICE differences the observer's state over +-1 s (the aberration of the velocity), so the
kernels must cover a second beyond the first and last epochs. Mars' orientation and the Sun are evaluated at the
observation epoch: the light time from 20,000 km
(0.07 s) turns Mars by 3e-4 deg, far below a pixel.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from marsopnav.scenes.constants import SECONDS_PER_DAY
from marsopnav.scenes.ephemeris import EphemerisError, parse_utc, utc_datetime, utc_plus_seconds
from marsopnav.scenes.errors import UserInputError
from marsopnav.scenes.frames import mrp_from_dcm

INSTALL_HINT = "[job.trajectory.spice] needs spiceypy: pip install 'marsopnav[spice]'"
#: IK fields of view are quoted to about 0.1 deg; 2 % between the field's aspect ratio and the pixel counts' absorbs
#: that, not a wrong pixel count or a non-square pixel.
ASPECT_TOLERANCE = 0.02
#: An IK boresight within 1e-6 rad of the camera frame's +z is taken as +z.
BORESIGHT_TOLERANCE_RAD = 1e-6
MAX_EPOCHS = 10_000_000
SOURCE = "job.trajectory.spice"


class SpiceError(UserInputError):
    """Kernels that cannot give the trajectory asked for; the message names the kernel, epoch or keyword."""


def spiceypy_module():
    """The ``spiceypy`` module, or :class:`SpiceError` saying how to install it."""
    try:
        import spiceypy
    except ImportError:
        raise SpiceError(INSTALL_HINT) from None
    return spiceypy


class SpiceSpec(BaseModel):
    """``[job.trajectory.spice]``: kernels (a metakernel or a list, relative to the job file), the observer, target,
    frame and aberration correction, the epochs (``start_utc``, ``stop_utc``, ``step_s``, or ``epochs_utc``) and
    optionally the camera's frame (attitude from a CK and an FK) and instrument (intrinsics from an IK)."""

    model_config = ConfigDict(extra="forbid")
    kernels: list[str]
    observer: str
    target: str = "MARS"
    frame: str = "J2000"
    aberration: Literal["LT+S", "NONE"] = "LT+S"
    start_utc: str | None = None
    stop_utc: str | None = None
    step_s: float | None = Field(default=None, gt=0.0, allow_inf_nan=False)
    epochs_utc: list[str] | None = None
    camera_frame: str | None = None
    instrument: str | None = None

    @field_validator("kernels", mode="before")
    @classmethod
    def _one_or_many(cls, v):
        return [v] if isinstance(v, str) else v

    @field_validator("target")
    @classmethod
    def _mars(cls, v: str) -> str:
        if v.strip().upper() not in ("MARS", "499"):
            raise ValueError(f"marsopnav renders Mars: target must be MARS (NAIF 499), not {v!r}")
        return v

    @model_validator(mode="after")
    def _check(self):
        spiceypy_module()
        if not self.kernels:
            raise ValueError("kernels: give a metakernel or a list of kernel files")
        ranged = (self.start_utc, self.stop_utc, self.step_s)
        if (self.epochs_utc is None) == all(x is None for x in ranged):
            raise ValueError("give the epochs as start_utc, stop_utc and step_s, or as epochs_utc (one of the two)")
        if self.epochs_utc is None and any(x is None for x in ranged):
            raise ValueError("start_utc, stop_utc and step_s go together")
        try:
            for text in self.epochs_utc or [self.start_utc, self.stop_utc]:
                utc_datetime(text)
        except EphemerisError as exc:
            raise ValueError(str(exc)) from None
        if self.epochs_utc is None:
            span = (utc_datetime(self.stop_utc) - utc_datetime(self.start_utc)).total_seconds()
            if span < 0:
                raise ValueError(f"stop_utc {self.stop_utc} is before start_utc {self.start_utc}")
            if span / self.step_s >= MAX_EPOCHS:
                raise ValueError(f"{span:.0f} s every {self.step_s} s is more than {MAX_EPOCHS} epochs")
        elif not self.epochs_utc:
            raise ValueError("epochs_utc is empty")
        return self

    def epochs(self) -> list[str]:
        """The image epochs, ISO UTC (``start_utc + k step_s`` up to ``stop_utc``, or ``epochs_utc``)."""
        if self.epochs_utc is not None:
            return list(self.epochs_utc)
        span = (utc_datetime(self.stop_utc) - utc_datetime(self.start_utc)).total_seconds()
        count = int(np.floor(span / self.step_s + 1e-9)) + 1
        return [utc_plus_seconds(self.start_utc, k * self.step_s) for k in range(count)]


def _message(exc) -> str:
    short = getattr(exc, "short", "") or ""
    long = getattr(exc, "long", "") or str(exc)
    return " ".join(f"{short} {long}".split())


@contextlib.contextmanager
def _furnished(sp, paths: list[Path]):
    """Kernels loaded for the duration of the block, unloaded after (the kernel pool is process-global)."""
    loaded = []
    try:
        for p in paths:
            try:
                sp.furnsh(str(p))
            except sp.utils.exceptions.SpiceyError as exc:
                raise SpiceError(f"{SOURCE}.kernels: {p}: {_message(exc)}") from None
            loaded.append(p)
        yield
    finally:
        for p in reversed(loaded):
            sp.unload(str(p))


def read_spice(spec: SpiceSpec, base_dir: Path) -> tuple[dict, dict, str]:
    """Trajectory columns (``epoch_utc``, ``position_km``, ``velocity_km_per_s`` and ``mrp_cn`` with a
    camera frame), the camera keys the IK sets (``resolution_px``, ``fov_deg``; empty without an instrument) and
    the source's name for messages."""
    sp = spiceypy_module()
    paths = [Path(k) if Path(k).is_absolute() else Path(base_dir) / k for k in spec.kernels]
    for p in paths:
        if not p.is_file():
            raise SpiceError(f"{SOURCE}.kernels: {p} does not exist")
    epochs = spec.epochs()
    column = "epochs_utc" if spec.epochs_utc is not None else "start_utc/step_s"
    positions, velocities, mrps = [], [], []
    with _furnished(sp, paths):
        for row, utc in enumerate(epochs):
            et = parse_utc(utc).days_tdb_since_j2000 * SECONDS_PER_DAY
            where = f"{SOURCE}: row {row}, column {column} ({utc})"
            try:
                state, _ = sp.spkezr(spec.target, et, spec.frame, spec.aberration, spec.observer)
                state = np.asarray(state, dtype=float)
                if spec.frame.upper() != "J2000":
                    state = np.asarray(sp.sxform(spec.frame, "J2000", et)) @ state
            except sp.utils.exceptions.SpiceyError as exc:
                raise SpiceError(f"{where}: the state of {spec.target} from {spec.observer}: {_message(exc)}") from None
            positions.append(-state[:3])
            velocities.append(-state[3:])
            if spec.camera_frame is not None:
                try:
                    dcm_cn = np.asarray(sp.pxform("J2000", spec.camera_frame, et), dtype=float)
                except sp.utils.exceptions.SpiceyError as exc:
                    raise SpiceError(f"{where}: the attitude of {spec.camera_frame}: {_message(exc)}") from None
                mrps.append(mrp_from_dcm(dcm_cn))
        camera = _camera_from_ik(sp, spec) if spec.instrument is not None else {}
    columns = {"epoch_utc": epochs, "position_km": np.array(positions), "velocity_km_per_s": np.array(velocities)}
    if mrps:
        columns["mrp_cn"] = np.array(mrps)
    return columns, camera, f"{SOURCE} ({spec.observer} from {len(paths)} kernel(s))"


def _camera_from_ik(sp, spec: SpiceSpec) -> dict:
    """``resolution_px`` and ``fov_deg`` (edge to edge along the samples) from the instrument's IK."""
    where = f"{SOURCE}.instrument = {spec.instrument!r}"
    errors = sp.utils.exceptions.SpiceyError
    try:
        code = int(sp.bods2c(spec.instrument))
        shape, frame, boresight, _, bounds = sp.getfov(code, 16)
    except errors as exc:
        raise SpiceError(f"{where}: {_message(exc)}") from None
    counts = []
    for key in ("PIXEL_SAMPLES", "PIXEL_LINES"):
        name = f"INS{code}_{key}"
        try:
            value = sp.gdpool(name, 0, 1)
        except errors:
            value = []
        if len(value) != 1 or value[0] < 1 or value[0] != int(value[0]):
            raise SpiceError(f"{where}: the IK gives no pixel count {name} (a positive integer)")
        counts.append(int(value[0]))
    if shape.strip().upper() != "RECTANGLE":
        raise SpiceError(f"{where}: its field of view is a {shape.strip()}, marsopnav needs a RECTANGLE")
    if spec.camera_frame is not None and frame.strip().upper() != spec.camera_frame.upper():
        raise SpiceError(
            f"{where}: its field of view is defined in {frame.strip()}, not camera_frame {spec.camera_frame}"
        )
    b = np.asarray(boresight, dtype=float) / np.linalg.norm(boresight)
    if np.linalg.norm(b - [0.0, 0.0, 1.0]) > BORESIGHT_TOLERANCE_RAD:
        raise SpiceError(
            f"{where}: boresight {np.round(b, 6).tolist()} is not +z of {frame.strip()}; marsopnav's "
            "camera frame has +z along the boresight, +x along samples, +y along lines"
        )
    corners = np.asarray(bounds, dtype=float)
    tan_x = float(np.max(np.abs(corners[:, 0] / corners[:, 2])))
    tan_y = float(np.max(np.abs(corners[:, 1] / corners[:, 2])))
    width, height = counts
    if abs((tan_y / tan_x) / (height / width) - 1.0) > ASPECT_TOLERANCE:
        raise SpiceError(
            f"{where}: the field of view's aspect {tan_y / tan_x:.4f} and the pixel counts' "
            f"{height / width:.4f} ({width} x {height}) disagree by more than {ASPECT_TOLERANCE:.0%}: "
            "marsopnav's pixels are square"
        )
    return {"resolution_px": [width, height], "fov_deg": float(np.degrees(2.0 * np.arctan(tan_x)))}
