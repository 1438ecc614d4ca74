"""One Monte Carlo scenario: truth, measured IMU increments, GNSS and initial errors.

A scenario is fully determined by its :class:`ScenarioSpec`, the base ``seed`` and the run
index: the run's generator is ``SeedSequence(seed, spawn_key=(run,))`` split into
independent streams for the IMU errors, the GNSS errors and the initial errors, so results
never depend on worker count, backend or the order runs are computed in. Every filter model
run on a scenario sees the same measurements (common random numbers).

The truth trajectory and its exact increments do not depend on the seed and are cached per
process (:func:`truth_for`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from ..base import earth
from ..base.records import Measurements, pack
from ..base.rotations import euler_to_dcm, rotvec_to_dcm
from ..base.sensors import ImuSpec
from . import gnss, imu
from .survey import SurveyParams, SurveyStrips
from .trajectory import FileTrajectory, Truth, exact_imu


@dataclass(frozen=True)
class TrajectorySpec:
    """Hashable trajectory description: ``kind`` ``survey_strips`` or ``file``, and its
    parameters as a sorted tuple of pairs: fields of
    :class:`~insim.simulation.survey.SurveyParams` (missing ones take their defaults) or
    ``(("path", ...),)``. :meth:`build` raises :class:`ValueError` naming a bad parameter."""

    kind: str = "survey_strips"
    params: tuple = ()

    def build(self):
        kw = dict(self.params)
        if self.kind == "survey_strips":
            return SurveyStrips(SurveyParams(**kw))
        if self.kind == "file":
            return FileTrajectory(kw["path"])
        raise ValueError(f"`kind` must be survey_strips or file, got {self.kind!r}")


@dataclass
class ScenarioSpec:
    """Everything that defines a scenario except the seed (SI units).

    ``nav_sd``: (9,) sd of the initial position (m, NED), velocity (m/s) and attitude
    (rad, phi) errors; ``lever_arm_sd`` m: sd of the true lever arm about the nominal one.
    """

    trajectory: TrajectorySpec = field(default_factory=TrajectorySpec)
    imu_rate_hz: float = 250.0
    imu: ImuSpec = field(default_factory=ImuSpec)
    gnss: gnss.GnssSpec = field(default_factory=gnss.GnssSpec)
    nav_sd: tuple = (0.1, 0.1, 0.1, 0.05, 0.05, 0.05, 1.7e-4, 1.7e-4, 8.7e-4)
    lever_arm_sd: float = 0.02


@dataclass
class Reference:
    """The truth of a run, which only the analysis layer reads.

    ``truth`` (:class:`insim.simulation.trajectory.Truth` at the IMU sample times, or None for a
    log without reference); ``imu_errors`` the true sensor errors (None for a log);
    ``lever_arm_b`` (3,) the true lever arm (None for a log); ``init_error`` (9,) the true
    initial navigation errors (None for a log).
    """

    truth: Truth | None = None
    imu_errors: imu.ImuErrors | None = None
    lever_arm_b: np.ndarray | None = None
    init_error: np.ndarray | None = None


@dataclass
class Scenario:
    """A realised scenario (simulated, or replayed from a log): what the filter may see
    (``measurements``) and the truth (``reference``), kept apart by type."""

    spec: ScenarioSpec | None
    seed: int
    run: int
    measurements: Measurements
    reference: Reference

    @property
    def time(self) -> np.ndarray:
        """IMU sample times (n + 1,) in s."""
        return self.measurements.time


@functools.lru_cache(maxsize=4)
def _cached(traj: TrajectorySpec, rate_hz: float):
    tr = traj.build()
    return tr, exact_imu(tr, rate_hz)


def truth_for(spec: ScenarioSpec):
    """(trajectory, Truth) for a spec, computed once per process."""
    return _cached(spec.trajectory, float(spec.imu_rate_hz))


def streams(seed: int, run: int):
    """Independent generators (imu, gnss, init) of run ``run`` under base ``seed``."""
    ss = np.random.SeedSequence(seed, spawn_key=(run,))
    return [np.random.default_rng(s) for s in ss.spawn(3)]


def perturb_nav(lla, vel_n, C_bn, err):
    """Navigation estimate with errors ``err`` (9,) = (dr_n m, dv_n m/s, phi rad)."""
    lla_est = lla + err[:3] * earth.ned_to_lla_matrix(lla)
    C_est = rotvec_to_dcm(-np.asarray(err[6:9])) @ C_bn
    return pack(lla_est, vel_n + err[3:6], C_est)


def build(spec: ScenarioSpec, seed: int, run: int) -> Scenario:
    """Realise run ``run`` of a scenario spec under base seed ``seed``."""
    trajectory, truth = truth_for(spec)
    r_imu, r_gnss, r_init = streams(seed, run)
    dtheta, dv, errors = imu.simulate(truth.dtheta, truth.dv, spec.imu, truth.dt, r_imu)
    nominal = np.asarray(spec.gnss.lever_arm_b, float)
    lever = nominal + r_init.standard_normal(3) * spec.lever_arm_sd
    meas = gnss.simulate(trajectory, spec.gnss, r_gnss, lever_arm_b=lever,
                         t0=truth.time[0], t1=truth.time[-1])
    init_error = r_init.standard_normal(9) * np.asarray(spec.nav_sd, float)
    nav0 = perturb_nav(truth.lla[0], truth.vel_n[0], euler_to_dcm(truth.rph[0]), init_error)
    return Scenario(spec, seed, run, Measurements(truth.time, dtheta, dv, meas, nominal, nav0),
                    Reference(truth, errors, lever, init_error))
