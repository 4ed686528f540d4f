"""Frames, attitude parameterizations and pixel conventions: the one place they are defined.

Every module of marsopnav follows the conventions written here.

Frames
------
``N`` (inertial)
    ICRF / J2000 equatorial axes, origin at Mars' centre. Positions in km.
``B`` (Mars body-fixed)
    IAU 2015 Mars frame: +z along the north pole, +x through the prime meridian (0 deg E), right-handed;
    longitudes are planetocentric, positive east, 0-360 deg. See :mod:`marsopnav.scenes.orientation`.
``C`` (camera)
    Origin at the camera's pinhole. +z along the boresight (out of the camera, towards the scene),
    +x towards the right of the image, +y towards the bottom of the image (the OpenCV / Basilisk convention).

Direction cosine matrices are written ``dcm_XY`` and map components in frame Y to components in frame X:
``v_X = dcm_XY @ v_Y`` (Schaub and Junkins' ``[XY]``). ``dcm_CN`` is therefore the attitude of the camera
relative to the inertial frame.

Attitude parameterizations (Schaub and Junkins, *Analytical Mechanics of Space Systems*, 4th ed., ch. 3)
-----------------------------------------------------------------------------------------------------------
* Modified Rodrigues parameters (MRP) ``sigma``, as Basilisk uses them: ``sigma_CN`` gives ``dcm_CN`` by
  eq. (3.152), ``[C] = I + (8 [s~]^2 - 4 (1 - s^2) [s~]) / (1 + s^2)^2``.
* Euler parameters (quaternions), scalar first ``(b0, b1, b2, b3)``, same sense (inertial -> camera), eq. (3.97).

Pixels
------
Pixel ``(i, j)`` is column ``i`` (along +x) and row ``j`` (along +y). Its centre has continuous image
coordinates ``(x, y) = (i, j)`` and it covers ``[i - 0.5, i + 0.5] x [j - 0.5, j + 0.5]``. An image of
``W x H`` pixels spans ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``; the principal point defaults to
``((W - 1) / 2, (H - 1) / 2)``, the image centre. A camera-frame point ``(X, Y, Z)`` with ``Z > 0`` projects
to ``x = fx X / Z + cx``, ``y = fy Y / Z + cy`` (pinhole; distortion, when present, is applied after this).
Arrays are indexed ``image[j, i]`` (row, column).
"""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v~]`` such that ``[v~] @ w = v x w``."""
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def dcm_from_mrp(sigma: np.ndarray) -> np.ndarray:
    """DCM ``[XY]`` from the MRP ``sigma_XY`` (Schaub and Junkins eq. 3.152)."""
    s = np.asarray(sigma, dtype=float)
    s2 = float(s @ s)
    st = skew(s)
    return np.eye(3) + (8.0 * st @ st - 4.0 * (1.0 - s2) * st) / (1.0 + s2) ** 2


def mrp_from_dcm(dcm: np.ndarray) -> np.ndarray:
    """MRP ``sigma_XY`` (short rotation, ``|sigma| <= 1``) from the DCM ``[XY]``."""
    return mrp_from_quaternion(quaternion_from_dcm(dcm))


def dcm_from_quaternion(q: np.ndarray) -> np.ndarray:
    """DCM ``[XY]`` from scalar-first Euler parameters ``(b0, b1, b2, b3)`` (Schaub and Junkins eq. 3.97)."""
    b0, b1, b2, b3 = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [b0 * b0 + b1 * b1 - b2 * b2 - b3 * b3, 2 * (b1 * b2 + b0 * b3), 2 * (b1 * b3 - b0 * b2)],
            [2 * (b1 * b2 - b0 * b3), b0 * b0 - b1 * b1 + b2 * b2 - b3 * b3, 2 * (b2 * b3 + b0 * b1)],
            [2 * (b1 * b3 + b0 * b2), 2 * (b2 * b3 - b0 * b1), b0 * b0 - b1 * b1 - b2 * b2 + b3 * b3],
        ]
    )


def quaternion_from_dcm(dcm: np.ndarray) -> np.ndarray:
    """Scalar-first Euler parameters with ``b0 >= 0`` from a DCM (Sheppard's method, Schaub and Junkins 3.94)."""
    c = np.asarray(dcm, dtype=float)
    tr = np.trace(c)
    b_sq = np.array([1 + tr, 1 + 2 * c[0, 0] - tr, 1 + 2 * c[1, 1] - tr, 1 + 2 * c[2, 2] - tr]) / 4.0
    k = int(np.argmax(b_sq))
    b = np.empty(4)
    b[k] = np.sqrt(b_sq[k])
    if k == 0:
        b[1] = (c[1, 2] - c[2, 1]) / (4 * b[0])
        b[2] = (c[2, 0] - c[0, 2]) / (4 * b[0])
        b[3] = (c[0, 1] - c[1, 0]) / (4 * b[0])
    elif k == 1:
        b[0] = (c[1, 2] - c[2, 1]) / (4 * b[1])
        b[2] = (c[0, 1] + c[1, 0]) / (4 * b[1])
        b[3] = (c[2, 0] + c[0, 2]) / (4 * b[1])
    elif k == 2:
        b[0] = (c[2, 0] - c[0, 2]) / (4 * b[2])
        b[1] = (c[0, 1] + c[1, 0]) / (4 * b[2])
        b[3] = (c[1, 2] + c[2, 1]) / (4 * b[2])
    else:
        b[0] = (c[0, 1] - c[1, 0]) / (4 * b[3])
        b[1] = (c[2, 0] + c[0, 2]) / (4 * b[3])
        b[2] = (c[1, 2] + c[2, 1]) / (4 * b[3])
    return b if b[0] >= 0 else -b


def mrp_from_quaternion(q: np.ndarray) -> np.ndarray:
    """MRP from Euler parameters, choosing the short rotation (Schaub and Junkins eq. 3.150); ``(4,)`` -> ``(3,)``
    or ``(N, 4)`` -> ``(N, 3)``."""
    b = np.asarray(q, dtype=float)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    b = np.where(b[..., :1] < 0, -b, b)
    return b[..., 1:] / (1.0 + b[..., :1])


def dcm_look_at(position: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Camera attitude ``dcm_CN`` for a boresight from ``position`` to ``target`` (both frame N).

    ``up`` is the frame-N direction that appears towards the top of the image (the camera's -y side).
    Raises ``ValueError`` when ``up`` is parallel to the boresight.
    """
    z = np.asarray(target, dtype=float) - np.asarray(position, dtype=float)
    norm = np.linalg.norm(z)
    if norm == 0:
        raise ValueError("look-at target coincides with the camera position")
    z = z / norm
    up = np.asarray(up, dtype=float)
    up_perp = up - (up @ z) * z
    if np.linalg.norm(up_perp) < 1e-9 * max(np.linalg.norm(up), 1e-300):
        raise ValueError("the up direction is parallel to the boresight")
    y = -up_perp / np.linalg.norm(up_perp)
    x = np.cross(y, z)
    return np.vstack([x, y, z])


def rot_x(angle_rad: float) -> np.ndarray:
    """Frame rotation about x by ``angle_rad`` (Schaub and Junkins M1): components in the rotated frame."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def rot_z(angle_rad: float) -> np.ndarray:
    """Frame rotation about z by ``angle_rad`` (Schaub and Junkins M3): components in the rotated frame."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
