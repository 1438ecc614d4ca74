"""GNSS antenna-position measurements: epochs, lever arm, white and correlated noise, outages.

The antenna sits at ``lever_arm_b`` (body FRD, m) from the IMU. A measurement at epoch t is
the true antenna position plus white noise (sd per NED axis) plus an optional first-order
Gauss-Markov error per axis (exact discretisation between epochs). Epochs run from
``start + offset_s`` every ``1/rate_hz`` and need not fall on IMU samples; epochs inside any
outage window are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..base import earth
from ..base.records import GnssMeasurements
from ..base.rotations import euler_to_dcm


@dataclass
class GnssSpec:
    """GNSS spec in SI. ``rate_hz == 0`` means no measurements (preset ``none``)."""

    rate_hz: float = 1.0
    sd_ned: tuple = (0.03, 0.03, 0.05)
    gm_sd_ned: tuple = (0.0, 0.0, 0.0)
    gm_tau_s: float = 300.0
    lever_arm_b: tuple = (0.0, 0.0, -1.0)
    outages: list = field(default_factory=list)  # [(start_s, end_s), ...] relative to start
    offset_s: float = 0.0

    def __post_init__(self):
        if not (self.rate_hz == 0 or 0.1 <= self.rate_hz <= 20):
            raise ValueError("`rate_hz` must be 0 (no GNSS) or within [0.1, 20]")
        if len(self.sd_ned) != 3 or min(self.sd_ned) <= 0:
            raise ValueError("`sd_ned` must be three positive standard deviations")
        if len(self.gm_sd_ned) != 3 or min(self.gm_sd_ned) < 0:
            raise ValueError("`gm_sd_ned` must be three non-negative values")
        if len(self.lever_arm_b) != 3:
            raise ValueError("`lever_arm_b` must have three components")


def epochs(spec: GnssSpec, t0: float, t1: float) -> np.ndarray:
    """Epoch times in [t0, t1] at ``spec.rate_hz``, outages removed (first epoch after t0)."""
    if spec.rate_hz == 0:
        return np.zeros(0)
    dt = 1.0 / spec.rate_hz
    t = t0 + spec.offset_s + dt * np.arange(1, int(np.floor((t1 - t0 - spec.offset_s) / dt + 1e-9)) + 1)
    keep = np.ones(t.shape, bool)
    for a, b in spec.outages:
        keep &= ~((t >= t0 + a) & (t < t0 + b))
    return t[keep]


def antenna_lla(lla, rph, lever_arm_b) -> np.ndarray:
    """Antenna position (m, 3) for IMU positions and attitudes (m, 3) and a lever arm (3,)."""
    d_n = euler_to_dcm(rph) @ np.asarray(lever_arm_b, float)
    return lla + d_n * earth.ned_to_lla_matrix(lla)


def simulate(trajectory, spec: GnssSpec, rng: np.random.Generator, lever_arm_b=None,
             t0=None, t1=None) -> GnssMeasurements:
    """Noisy antenna positions along a trajectory (``motion(t)`` gives the truth)."""
    t0 = trajectory.start_time if t0 is None else t0
    t1 = trajectory.end_time if t1 is None else t1
    t = epochs(spec, t0, t1)
    sd = np.broadcast_to(np.asarray(spec.sd_ned, float), (len(t), 3)).copy()
    if len(t) == 0:
        return GnssMeasurements(t, np.zeros((0, 3)), sd)
    m = trajectory.motion(t)
    lever = spec.lever_arm_b if lever_arm_b is None else lever_arm_b
    lla = antenna_lla(m.lla, m.rph, lever)
    err = rng.standard_normal((len(t), 3)) * sd
    gm_sd = np.asarray(spec.gm_sd_ned, float)
    if np.any(gm_sd > 0):
        a = np.exp(-np.diff(t, prepend=t[0]) / spec.gm_tau_s)[:, None]
        w = rng.standard_normal((len(t), 3)) * gm_sd
        x = np.empty_like(w)
        x[0] = w[0]
        for k in range(1, len(t)):
            x[k] = a[k] * x[k - 1] + np.sqrt(1 - a[k] ** 2) * w[k]
        err += x
    return GnssMeasurements(t, lla + err * earth.ned_to_lla_matrix(m.lla), sd)
