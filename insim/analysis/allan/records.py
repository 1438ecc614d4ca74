"""Static IMU records: the checks a record must pass, reading one, simulating one.

A static log identifies the noise only. Not identifiable from it: the turn-on bias (a random
constant, one value per switch-on, removed with the mean and invisible to the Allan variance
anyway: a constant's second difference is zero), scale factors and misalignments (they
multiply constant true inputs, so they only add constants too), and anything that needs
motion (:data:`~insim.analysis.allan.presets.UNIDENTIFIABLE`). The rest check
(:func:`check_static`) refuses turns, shakes and records without gravity; a motion at
constant velocity in a straight line looks like rest to an IMU and cannot be refused from
the increments alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...base import units
from ...base.sensors import ImuSpec
from ...formats import logs
from ...simulation import imu as imu_sim
from ...simulation.trajectory import Motion, exact_imu

MIN_SAMPLES = 2000
"""Shortest record (samples) the fit accepts: three decades of cluster times."""
STATIC_WINDOW_S = 1.0
"""Averaging window of the rest check (:func:`check_static`)."""
STATIC_MAX_RATE = 1.0 * units.DEG
"""Largest departure (rad/s) of a 1-s average gyro rate from the record's mean at rest."""
STATIC_MAX_ACCEL = 0.5
"""Largest departure (m/s^2) of a 1-s average specific force from the record's mean at rest."""
STATIC_GRAVITY = (9.0, 10.6)
"""Range (m/s^2) of the mean specific force's magnitude at rest: gravity (9.78-9.83 m/s^2)
plus an accelerometer bias of up to about 0.08 g."""


def check_record(dtheta, dv, fs: float) -> None:
    """Refuse, with one line naming the problem, what the fit cannot use: arrays that are not
    (n, 3) of finite numbers, a non-positive rate, fewer than :data:`MIN_SAMPLES` samples,
    or a record that is not static (:func:`check_static`)."""
    dtheta, dv = np.asarray(dtheta, float), np.asarray(dv, float)
    if dtheta.ndim != 2 or dtheta.shape[1] != 3 or dv.shape != dtheta.shape:
        raise ValueError(f"`dtheta` and `dv` must both be (n, 3), got {dtheta.shape} and {dv.shape}")
    if not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"the IMU rate must be positive, got {fs}")
    n = len(dtheta)
    if n < MIN_SAMPLES:
        raise ValueError(f"record too short for an Allan fit: {n} samples ({n / fs:.6g} s at {fs:g} Hz); "
                         f"it needs at least {MIN_SAMPLES} samples, and many times the longest "
                         "correlation time to be fitted")
    if not (np.all(np.isfinite(dtheta)) and np.all(np.isfinite(dv))):
        raise ValueError("the record has non-finite increments")
    check_static(dtheta, dv, fs)


def _window_means(x, k: int) -> np.ndarray:
    n = (len(x) // k) * k
    return x[:n].reshape(-1, k, 3).mean(axis=1)


def check_static(dtheta, dv, fs: float) -> None:
    """Refuse a record that was not taken at rest, with one line saying which test failed.

    At rest, the gyros measure the earth rate plus their errors and the accelerometers
    gravity plus theirs, so: the mean specific force's magnitude lies in
    :data:`STATIC_GRAVITY`, and the averages over :data:`STATIC_WINDOW_S` (or one sample)
    of the rates and of the specific force stay within :data:`STATIC_MAX_RATE` and
    :data:`STATIC_MAX_ACCEL` of the record's means (many times the noise and bias wander of
    even a consumer MEMS IMU, far below any vehicle's or hand's motion).
    """
    k = max(int(round(STATIC_WINDOW_S * fs)), 1)
    w = _window_means(np.asarray(dtheta, float), k) * fs
    f = _window_means(np.asarray(dv, float), k) * fs
    g = float(np.linalg.norm(np.asarray(dv, float).mean(axis=0) * fs))
    lo, hi = STATIC_GRAVITY
    if not lo <= g <= hi:
        raise ValueError(f"not a static record: the mean specific force is {g:.4g} m/s^2, an IMU at rest "
                         f"measures gravity ({lo:g}-{hi:g} m/s^2 allowing for bias)")
    dw = float(np.max(np.abs(w - w.mean(axis=0))))
    if dw > STATIC_MAX_RATE:
        raise ValueError(f"not a static record: the {STATIC_WINDOW_S:g}-s mean gyro rate departs from the "
                         f"record's mean by {dw / units.DEG:.4g} deg/s (at rest: within "
                         f"{STATIC_MAX_RATE / units.DEG:g} deg/s); the Allan fit needs the IMU at rest")
    df = float(np.max(np.abs(f - f.mean(axis=0))))
    if df > STATIC_MAX_ACCEL:
        raise ValueError(f"not a static record: the {STATIC_WINDOW_S:g}-s mean specific force departs from "
                         f"the record's mean by {df:.4g} m/s^2 (at rest: within {STATIC_MAX_ACCEL:g} "
                         "m/s^2); the Allan fit needs the IMU at rest")


@dataclass
class StaticRecord:
    """A static IMU record: ``time`` (n,) s at the end of each interval, increments
    ``dtheta`` (n, 3) rad and ``dv`` (n, 3) m/s, rate ``fs`` Hz."""

    time: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray
    fs: float


def read_static_log(path) -> StaticRecord:
    """An IMU table (:func:`insim.formats.logs.read_table`; its checks and its
    :class:`~insim.formats.logs.DataError` apply); the rate is 1 / the median interval, to 9
    significant digits (the table's times have microseconds)."""
    data = logs.read_table(path, "imu")
    t = data[:, 0]
    fs = float(f"{1.0 / float(np.median(np.diff(t))):.9g}")
    return StaticRecord(t, data[:, logs.IMU_DTHETA], data[:, logs.IMU_DV], fs)


class Stationary:
    """A trajectory at rest at a fixed position and attitude (the trajectory contract of
    :mod:`insim.simulation.trajectory`)."""

    def __init__(self, duration_s: float, lat_deg: float = 45.0, lon_deg: float = 0.0,
                 height_m: float = 100.0, rph_deg=(0.0, 0.0, 0.0)):
        self.start_time, self.end_time = 0.0, float(duration_s)
        self.lla = np.array([math.radians(lat_deg), math.radians(lon_deg), float(height_m)])
        self.rph = np.radians(np.asarray(rph_deg, float))

    def motion(self, t) -> Motion:
        n = len(np.atleast_1d(t))
        z = np.zeros((n, 3))
        return Motion(np.tile(self.lla, (n, 1)), z, z.copy(), np.tile(self.rph, (n, 1)), z.copy())


def simulate_static(spec: ImuSpec, rate_hz: float, duration_s: float, rng: np.random.Generator,
                    lat_deg: float = 45.0, height_m: float = 100.0, rph_deg=(0.0, 0.0, 0.0),
                    chunk: int = imu_sim.CHUNK) -> StaticRecord:
    """A simulated static record: the exact increments of an IMU at rest (earth rate and
    gravity, :func:`~insim.simulation.trajectory.exact_imu`) with the errors of ``spec``
    (:func:`insim.simulation.imu.simulate`).

    At rest the exact increments are the same every interval, so they are computed over two
    intervals and repeated (a read-only broadcast, no memory); the simulator adds the bias
    processes, white noise, scale factor and misalignment (the last two, of a constant
    input, are constants again). The fit takes off the per-axis mean, which is the exact
    increment plus those constants; the Allan variance would not see them anyway.
    """
    dt = 1.0 / rate_hz
    n = int(round(duration_s * rate_hz))
    truth = exact_imu(Stationary(2 * dt, lat_deg=lat_deg, height_m=height_m, rph_deg=rph_deg), rate_hz)
    assert truth.dtheta is not None and truth.dv is not None
    dtheta0, dv0 = truth.dtheta[0], truth.dv[0]
    dtheta, dv, _ = imu_sim.simulate(np.broadcast_to(dtheta0, (n, 3)), np.broadcast_to(dv0, (n, 3)),
                                     spec, dt, rng, keep=np.zeros(0, np.int64), chunk=chunk)
    return StaticRecord(dt * np.arange(1, n + 1), dtheta, dv, float(rate_hz))
