"""A synthetic mission in SPICE kernels, written with spiceypy, and the same trajectory as marsopnav computes it.

Spacecraft ``TESTSAT`` (-999) on the paper's reference orbit about Mars (SPK type 9, Lagrange, degree 7, one state
per minute), its body attitude in a type-3 CK (frame ``TESTSAT_SPACECRAFT``, with a type-1 SCLK ticking 65536 per
TDB second), a camera frame ``TESTSAT_CAM`` fixed on the body (TK frame), and the camera's IK: a 64 x 48 px
rectangle, 40 deg wide along the samples. The camera tracks Mars' centre with +z of frame N up.
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from marsopnav.scenes.constants import SECONDS_PER_DAY
from marsopnav.scenes.ephemeris import parse_utc
from marsopnav.scenes.frames import dcm_from_mrp, dcm_look_at
from marsopnav.scenes.orbits import OrbitalElements, propagate_kepler

EPOCH_UTC = "2019-12-12T18:00:00"
STEP_S = 60.0
N_STATES = 10
ELEMENTS = OrbitalElements(18000.0, 0.6, 10.0, 25.0, 190.0, 80.0)
#: dcm_C_SC: the camera's mounting on the body.
DCM_CAM_SC = dcm_from_mrp([0.1, -0.05, 0.2])
FOV_X_DEG, WIDTH_PX, HEIGHT_PX = 40.0, 64, 48


@dataclass
class Mission:
    directory: Path
    kernels: list[str]
    time_s: np.ndarray
    position_km: np.ndarray
    velocity_km_per_s: np.ndarray
    dcm_cn: np.ndarray


def _numbers(values) -> str:
    # Text-kernel lines are limited in length: one number per line.
    return "\n".join(repr(float(x)) for x in np.ravel(values))


def write_mission(directory: Path) -> Mission:
    import spiceypy as sp

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    t = np.arange(N_STATES) * STEP_S
    r, v = propagate_kepler(ELEMENTS, t)
    dcm_cn = np.array([dcm_look_at(ri, np.zeros(3), [0.0, 0.0, 1.0]) for ri in r])
    et = parse_utc(EPOCH_UTC).days_tdb_since_j2000 * SECONDS_PER_DAY + t
    (d / "testsat.tf").write_text(
        textwrap.dedent("""\
        KPL/FK
        \\begindata
        NAIF_BODY_NAME += ( 'TESTSAT', 'TESTSAT_CAM' )
        NAIF_BODY_CODE += ( -999, -999100 )
        FRAME_TESTSAT_SPACECRAFT = -999000
        FRAME_-999000_NAME = 'TESTSAT_SPACECRAFT'
        FRAME_-999000_CLASS = 3
        FRAME_-999000_CLASS_ID = -999000
        FRAME_-999000_CENTER = -999
        CK_-999000_SCLK = -999
        CK_-999000_SPK = -999
        FRAME_TESTSAT_CAM = -999100
        FRAME_-999100_NAME = 'TESTSAT_CAM'
        FRAME_-999100_CLASS = 4
        FRAME_-999100_CLASS_ID = -999100
        FRAME_-999100_CENTER = -999
        TKFRAME_-999100_RELATIVE = 'TESTSAT_SPACECRAFT'
        TKFRAME_-999100_SPEC = 'MATRIX'
        TKFRAME_-999100_MATRIX = (
        """)
        + _numbers(DCM_CAM_SC)
        + " )\n\\begintext\n"
    )
    (d / "testsat.tsc").write_text(
        textwrap.dedent("""\
        KPL/SCLK
        \\begindata
        SCLK_KERNEL_ID = ( @2019-01-01/00:00 )
        SCLK_DATA_TYPE_999 = ( 1 )
        SCLK01_TIME_SYSTEM_999 = ( 1 )
        SCLK01_N_FIELDS_999 = ( 2 )
        SCLK01_MODULI_999 = ( 4294967296 65536 )
        SCLK01_OFFSETS_999 = ( 0 0 )
        SCLK01_OUTPUT_DELIM_999 = ( 1 )
        SCLK_PARTITION_START_999 = ( 0.0 )
        SCLK_PARTITION_END_999 = ( 2.8147497671065E+14 )
        SCLK01_COEFFICIENTS_999 = ( 0.0 0.0 1.0 )
        \\begintext
        """)
    )
    cross_deg = np.degrees(np.arctan(np.tan(np.radians(FOV_X_DEG / 2)) * HEIGHT_PX / WIDTH_PX))
    (d / "testsat_cam.ti").write_text(
        textwrap.dedent(f"""\
        KPL/IK
        \\begindata
        INS-999100_FOV_FRAME = 'TESTSAT_CAM'
        INS-999100_FOV_SHAPE = 'RECTANGLE'
        INS-999100_BORESIGHT = ( 0.0 0.0 1.0 )
        INS-999100_FOV_CLASS_SPEC = 'ANGLES'
        INS-999100_FOV_REF_VECTOR = ( 1.0 0.0 0.0 )
        INS-999100_FOV_REF_ANGLE = {FOV_X_DEG / 2!r}
        INS-999100_FOV_CROSS_ANGLE = {float(cross_deg)!r}
        INS-999100_FOV_ANGLE_UNITS = 'DEGREES'
        INS-999100_PIXEL_SAMPLES = {WIDTH_PX}
        INS-999100_PIXEL_LINES = {HEIGHT_PX}
        \\begintext
        """)
    )
    for name in ("testsat.bsp", "testsat.bc"):
        (d / name).unlink(missing_ok=True)
    handle = sp.spkopn(str(d / "testsat.bsp"), "marsopnav test", 0)
    sp.spkw09(
        handle, -999, 499, "J2000", et[0], et[-1], "synthetic orbit", 7, len(t), np.hstack([r, v]).tolist(), et.tolist()
    )
    sp.spkcls(handle)
    sp.furnsh(str(d / "testsat.tsc"))
    try:
        sclk = [sp.sce2c(-999, e) for e in et]
        # The CK holds the body's C-matrix dcm_SC_N = dcm_C_SC^T dcm_CN, as SPICE quaternions of that matrix.
        quats = [sp.m2q(DCM_CAM_SC.T @ c) for c in dcm_cn]
        handle = sp.ckopn(str(d / "testsat.bc"), "marsopnav test", 0)
        sp.ckw03(
            handle,
            sclk[0],
            sclk[-1],
            -999000,
            "J2000",
            False,
            "attitude",
            len(t),
            sclk,
            quats,
            np.zeros((len(t), 3)).tolist(),
            1,
            [sclk[0]],
        )
        sp.ckcls(handle)
    finally:
        sp.kclear()
    kernels = ["testsat.bsp", "testsat.bc", "testsat.tsc", "testsat.tf", "testsat_cam.ti"]
    return Mission(d, kernels, t, r, v, dcm_cn)
