"""The four navigation quantities of the error budget and their mean squared errors.

=============  ===========================================================  ========
quantity       mean squared error                                           unit
=============  ===========================================================  ========
position       ``|dr_n|^2`` (3-D, NED)                                      m^2
velocity       ``|dv_n|^2`` (3-D, NED)                                      (m/s)^2
roll/pitch     ``(d_roll^2 + d_pitch^2) / 2`` (per level axis)              rad^2
heading        ``d_heading^2``                                              rad^2
=============  ===========================================================  ========

The same definitions on both sides of the budget: :func:`from_covariance` from a navigation
error covariance (the trace of the position and velocity blocks; the Euler-angle variances
from the attitude-error covariance through :func:`insim.analysis.metrics.euler_sigma`), and
:func:`from_errors` from the errors of a filter run against its truth
(:func:`insim.analysis.metrics.errors`). The square roots of these are the RMS the runs
tables report (3-D for position and velocity, per angle for roll, pitch and heading).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from ..metrics import HEADING, PITCH, ROLL, Errors, euler_sigma

QUANTITIES = ("position", "velocity", "roll/pitch", "heading")
"""The budget's quantities, in the order of the last axis of every MSE array."""
UNITS = {"position": "m", "velocity": "m/s", "roll/pitch": "deg", "heading": "deg"}
"""The unit each quantity's RMS is reported in (angles in degrees)."""
SCALE = {"position": 1.0, "velocity": 1.0, "roll/pitch": np.degrees(1.0),
         "heading": np.degrees(1.0)}
"""Factor from the SI RMS (m, m/s, rad) to the unit of :data:`UNITS`."""


def from_covariance(nav_var, att_cov, C_bn) -> np.ndarray:
    """MSE (..., 4) of the quantities from the navigation error variances ``nav_var`` (..., 9)
    and the attitude-error covariance ``att_cov`` (..., 3, 3) at attitudes ``C_bn`` (3, 3) or
    (..., 3, 3) (the Euler errors are ``-E^-1 phi``, :func:`insim.analysis.metrics.euler_sigma`)."""
    nav_var = np.asarray(nav_var, float)
    att_cov = np.asarray(att_cov, float)
    lead = nav_var.shape[:-1]
    C = np.broadcast_to(np.asarray(C_bn, float), lead + (3, 3)).reshape(-1, 3, 3)
    rph_var = euler_sigma(SimpleNamespace(C_bn=C, P_att=att_cov.reshape(-1, 3, 3))) ** 2
    rph_var = rph_var.reshape(lead + (3,))
    return np.stack([nav_var[..., 0:3].sum(-1), nav_var[..., 3:6].sum(-1),
                     0.5 * (rph_var[..., ROLL] + rph_var[..., PITCH]), rph_var[..., HEADING]], -1)


def from_errors(err: Errors) -> np.ndarray:
    """Squared errors (m, 4) of the quantities at every record of a run (NaN where invalid)."""
    nav, rph = err.nav, err.rph
    return np.stack([np.sum(nav[:, 0:3] ** 2, 1), np.sum(nav[:, 3:6] ** 2, 1),
                     0.5 * (rph[:, ROLL] ** 2 + rph[:, PITCH] ** 2), rph[:, HEADING] ** 2], -1)


def rms(mse) -> np.ndarray:
    """RMS in the reporting units (:data:`UNITS`) from MSE (..., 4) in SI."""
    return np.sqrt(np.asarray(mse, float)) * np.array([SCALE[q] for q in QUANTITIES])
