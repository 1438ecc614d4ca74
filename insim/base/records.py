"""Records that cross the layers: the navigation-state array and what a filter may see.

The simulator (:mod:`insim.simulation`) and the log readers produce :class:`Measurements`;
the filter (:mod:`insim.navigation`) consumes them and never sees how the truth was made.
The truth itself (reference trajectory, true sensor errors, true lever arm) is a separate
type, :class:`insim.simulation.scenario.Reference`, that only the analysis layer reads.

Navigation state
----------------
One float array of length :data:`NAV_SIZE`: ``[lat, lon, h, v_N, v_E, v_D, q_w, q_x, q_y,
q_z]`` (rad, rad, m, m/s; ``q`` is ``q_bn``, scalar first), sliced by :data:`NAV_LLA`,
:data:`NAV_VEL` and :data:`NAV_QUAT`. The compiled kernels index it directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotations import dcm_to_quat

NAV_LLA, NAV_VEL, NAV_QUAT = slice(0, 3), slice(3, 6), slice(6, 10)
NAV_SIZE = 10


def pack(lla, vel_n, C_bn) -> np.ndarray:
    """Navigation state array (10,) from position (3,), NED velocity (3,) and ``C_bn`` (3, 3)."""
    return np.concatenate([np.asarray(lla, float), np.asarray(vel_n, float), dcm_to_quat(C_bn)])


@dataclass
class GnssMeasurements:
    """Antenna positions: ``time`` (g,) s, ``lla`` (g, 3) rad/rad/m, ``sd_ned`` (g, 3) m
    (per-epoch standard deviations; the update uses ``R = diag(sd^2)``)."""

    time: np.ndarray
    lla: np.ndarray
    sd_ned: np.ndarray


@dataclass
class Measurements:
    """Everything a filter may see of one run.

    ``time`` (n + 1,) IMU sample times (s); ``dtheta``, ``dv`` (n, 3) measured increments
    (rad, m/s, body FRD) over the interval ending at ``time[k + 1]``; ``gnss`` the antenna
    positions; ``lever_arm_b`` (3,) the nominal lever arm (m, body FRD) the filter starts
    from; ``nav0`` (10,) the initial navigation estimate at ``time[0]``.
    """

    time: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray
    gnss: GnssMeasurements
    lever_arm_b: np.ndarray
    nav0: np.ndarray

    def __post_init__(self):
        n = len(self.dtheta)
        if np.shape(self.dtheta) != (n, 3) or np.shape(self.dv) != (n, 3):
            raise ValueError("`dtheta` and `dv` must both have shape (n, 3)")
        if np.shape(self.time) != (n + 1,):
            raise ValueError("`time` must hold n + 1 sample times for n increments")
        if np.shape(self.nav0) != (NAV_SIZE,):
            raise ValueError(f"`nav0` must have shape ({NAV_SIZE},)")
        if np.shape(self.lever_arm_b) != (3,):
            raise ValueError("`lever_arm_b` must have shape (3,)")

    @property
    def dt(self) -> float:
        """Median IMU interval in s."""
        return float(np.median(np.diff(self.time)))
