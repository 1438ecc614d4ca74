"""Rotations: DCM, quaternion, Euler angles, rotation vector, skew matrix.

Conventions (see the package docstring): ``C_bn`` maps body (forward-right-down) vectors to
NED; Euler angles are (roll, pitch, heading) in rad with the aerospace z-y-x sequence, so
``C_bn = R3(heading)^T R2(pitch)^T R1(roll)^T``; quaternions are scalar-first
``q = (w, x, y, z)`` with ``C(q)`` equal to ``C_bn`` for ``q_bn``. All functions are
vectorised over leading (time) dimensions.

References
----------
.. [1] P. D. Groves, *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
       Systems*, 2nd ed. (2013), sec. 2.2 (eqs. 2.22, 2.24, 2.34-2.37).
"""

import math

import numpy as np
from numba import vectorize


@vectorize(["f8(f8)"], cache=True)
def wrap_angle(a):
    """Angle wrapped to [-pi, pi) in rad. A numba ufunc: vectorised from numpy, and callable
    on scalars inside compiled kernels."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def skew(v):
    """Skew-symmetric matrix [v x] (..., 3, 3) of vectors v (..., 3)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros_like(v[..., 0])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], axis=-1),
            np.stack([v[..., 2], z, -v[..., 0]], axis=-1),
            np.stack([-v[..., 1], v[..., 0], z], axis=-1),
        ],
        axis=-2,
    )


def euler_to_dcm(rph):
    """``C_bn`` (..., 3, 3) from (roll, pitch, heading) (..., 3) in rad [1]_ (eq. 2.22)."""
    rph = np.asarray(rph, dtype=float)
    sr, cr = np.sin(rph[..., 0]), np.cos(rph[..., 0])
    sp, cp = np.sin(rph[..., 1]), np.cos(rph[..., 1])
    sh, ch = np.sin(rph[..., 2]), np.cos(rph[..., 2])
    return np.stack(
        [
            np.stack([cp * ch, -cr * sh + sr * sp * ch, sr * sh + cr * sp * ch], axis=-1),
            np.stack([cp * sh, cr * ch + sr * sp * sh, -sr * ch + cr * sp * sh], axis=-1),
            np.stack([-sp, sr * cp, cr * cp], axis=-1),
        ],
        axis=-2,
    )


def dcm_to_euler(C_bn):
    """(roll, pitch, heading) (..., 3) in rad from ``C_bn`` (..., 3, 3); heading in (-pi, pi]."""
    C = np.asarray(C_bn, dtype=float)
    roll = np.arctan2(C[..., 2, 1], C[..., 2, 2])
    pitch = -np.arcsin(np.clip(C[..., 2, 0], -1.0, 1.0))
    heading = np.arctan2(C[..., 1, 0], C[..., 0, 0])
    return np.stack([roll, pitch, heading], axis=-1)


def quat_to_dcm(q):
    """DCM (..., 3, 3) of unit quaternions (..., 4), scalar first [1]_ (eq. 2.34)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([w*w + x*x - y*y - z*z, 2 * (x*y - w*z), 2 * (x*z + w*y)], axis=-1),
            np.stack([2 * (x*y + w*z), w*w - x*x + y*y - z*z, 2 * (y*z - w*x)], axis=-1),
            np.stack([2 * (x*z - w*y), 2 * (y*z + w*x), w*w - x*x - y*y + z*z], axis=-1),
        ],
        axis=-2,
    )


def dcm_to_quat(C):
    """Unit quaternions (..., 4), scalar first and non-negative, from DCMs (..., 3, 3).

    Uses the numerically stable branch on the largest of the four squared components.
    """
    C = np.asarray(C, dtype=float)
    tr = np.trace(C, axis1=-2, axis2=-1)
    sq = np.stack(
        [1 + tr, 1 + 2 * C[..., 0, 0] - tr, 1 + 2 * C[..., 1, 1] - tr, 1 + 2 * C[..., 2, 2] - tr],
        axis=-1,
    )
    k = np.argmax(sq, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(sq, k[..., None], -1)[..., 0], 0.0)) * 2.0
    q = np.empty(C.shape[:-2] + (4,))
    c21_12, c02_20, c10_01 = C[..., 2, 1] - C[..., 1, 2], C[..., 0, 2] - C[..., 2, 0], C[..., 1, 0] - C[..., 0, 1]
    c01p, c02p, c12p = C[..., 0, 1] + C[..., 1, 0], C[..., 0, 2] + C[..., 2, 0], C[..., 1, 2] + C[..., 2, 1]
    cand = [
        (s / 4, c21_12 / s, c02_20 / s, c10_01 / s),
        (c21_12 / s, s / 4, c01p / s, c02p / s),
        (c02_20 / s, c01p / s, s / 4, c12p / s),
        (c10_01 / s, c02p / s, c12p / s, s / 4),
    ]
    for i in range(4):
        m = k == i
        for j in range(4):
            q[..., j] = np.where(m, cand[i][j], q[..., j]) if i else cand[0][j]
    q *= np.where(q[..., :1] < 0, -1.0, 1.0)
    return q


def rotvec_to_dcm(rv):
    """DCM (..., 3, 3) of rotation vectors (..., 3) in rad (Rodrigues) [1]_ (eq. 2.39)."""
    rv = np.asarray(rv, dtype=float)
    th2 = np.sum(rv**2, axis=-1)[..., None, None]
    th = np.sqrt(th2)
    small = th2 < 1e-12
    a = np.where(small, 1 - th2 / 6, np.sin(th) / np.where(small, 1, th))
    b = np.where(small, 0.5 - th2 / 24, (1 - np.cos(th)) / np.where(small, 1, th2))
    K = skew(rv)
    return np.eye(3) + a * K + b * (K @ K)


def dcm_to_rotvec(C):
    """Rotation vectors (..., 3) in rad of DCMs (..., 3, 3), angle in [0, pi)."""
    q = dcm_to_quat(C)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    ang = 2 * np.arctan2(s, q[..., 0])
    scale = np.where(s < 1e-12, 2.0, ang / np.where(s < 1e-12, 1.0, s))
    return v * scale[..., None]


def small_angle_error(C_est, C_true):
    """Attitude error phi (..., 3) with ``C_est = (I - [phi x]) C_true`` to first order.

    Returned exactly as the rotation vector of ``C_true C_est^T`` (so it is also right for
    large errors), which is what NEES and the attitude RMS use.
    """
    return dcm_to_rotvec(np.asarray(C_true) @ np.swapaxes(np.asarray(C_est), -1, -2))
