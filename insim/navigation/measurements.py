"""Measurement models of the error-state EKF, all under one contract.

Contract
--------
A measurement model is a numba function that writes the linearised measurement of one
epoch into preallocated arrays (so the compiled filter loop allocates nothing for it)::

    model(nav, est, y, sd, <model inputs>, z, H, R) -> None

``nav`` : (10,)
    the navigation estimate at the measurement time, laid out as in
    :mod:`insim.base.records` (lat, lon rad, h m, NED velocity m/s, ``q_bn``).
``est`` : (n,)
    the filter's current sensor and lever-arm estimates at their error-state offsets (the
    nine navigation slots are unused).
``y``, ``sd`` : (m,)
    the measurement and its standard deviations.
``<model inputs>``
    whatever else the model reads, e.g. the state offset of the lever-arm block.
``z`` : (m,), written
    the innovation, predicted minus measured, ``z = h(nav, est) - y`` (mapped to a local
    linear unit where ``y`` is not one, e.g. NED metres for a geodetic position).
``H`` : (m, n), written in full (zeros where z does not depend on a state)
    the Jacobian of ``z`` with respect to the error state in the filter's conventions
    (:mod:`insim.navigation.error_state`: navigation errors estimate minus truth with
    ``C_est = (I - [phi x]) C``, sensor and lever-arm errors truth minus estimate), so that
    ``z = H dx + v`` to first order.
``R`` : (m, m), written in full
    the covariance of ``v``.

The filter then calls :func:`insim.navigation.kalman.joseph_update` with ``(P, H, R, z)`` and
feeds ``dx`` back (:func:`insim.navigation.ekf.feedback`). Every model is tested the same way
(``tests/test_measurements.py``): ``H`` against central finite differences of the model's own
``z`` over perturbations of the state on the manifold the filter uses. A new measurement type
(GNSS velocity, heading, zero velocity, ...) follows the contract and gets that test.

Models
------
:func:`gnss_position`
    antenna position with the lever arm, ``z = D (p_ant_pred - p_ant_meas)``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..base import earth
from ..base.rotations import quat_to_dcm_into


@njit(cache=True)
def gnss_position(nav, est, o_lever, y, sd, z, H, R):
    """GNSS antenna position ``y = (lat, lon, h)`` (rad, rad, m) with sds ``sd`` (3,) in NED m.

    The antenna is predicted at the estimated lever arm ``l = est[o_lever:o_lever + 3]``
    (body FRD, m); with ``D = diag(R_M + h, (R_N + h) cos L, -1)`` at the estimate::

        z = D (p_est - y) + C_bn l  =  dr + [(C_bn l) x] phi - C_bn d_l + v
        H = [I_3, 0, [(C_bn l) x], 0 ..., -C_bn (columns o_lever..o_lever+2), 0 ...]
        R = diag(sd^2)

    (the lever-arm error ``d_l`` is truth minus estimate, hence ``-C_bn``).

    Parameters
    ----------
    nav : (10,) navigation estimate. est : (n,) sensor/lever-arm estimates.
    o_lever : int, error-state offset of the lever-arm block.
    y : (3,) measured antenna position. sd : (3,) its NED sds in m.
    z : (3,), H : (3, n), R : (3, 3) outputs, written in full.
    """
    C = np.empty((3, 3))
    quat_to_dcm_into(nav[6:10], C)
    lat, h = nav[0], nav[2]
    Rm = earth.meridian_radius(lat) + h
    Rn = (earth.prime_vertical_radius(lat) + h) * math.cos(lat)
    l0, l1, l2 = est[o_lever], est[o_lever + 1], est[o_lever + 2]
    cl0 = C[0, 0] * l0 + C[0, 1] * l1 + C[0, 2] * l2
    cl1 = C[1, 0] * l0 + C[1, 1] * l1 + C[1, 2] * l2
    cl2 = C[2, 0] * l0 + C[2, 1] * l1 + C[2, 2] * l2
    z[0] = (lat - y[0]) * Rm + cl0
    z[1] = (nav[1] - y[1]) * Rn + cl1
    z[2] = -(h - y[2]) + cl2
    H[:, :] = 0.0
    R[:, :] = 0.0
    for i in range(3):
        H[i, i] = 1.0                      # dr (states 0..2)
        for j in range(3):
            H[i, o_lever + j] = -C[i, j]   # d_l
        R[i, i] = sd[i] ** 2
    # [(C l) x] on phi (states 6..8)
    H[0, 7] = -cl2
    H[0, 8] = cl1
    H[1, 6] = cl2
    H[1, 8] = -cl0
    H[2, 6] = -cl1
    H[2, 7] = cl0
