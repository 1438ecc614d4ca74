"""Truth trajectories and their exact IMU increments.

A trajectory is any object with ``start_time``, ``end_time`` and ``motion(t)`` returning a
:class:`Motion` (position, NED velocity and its time derivative, Euler angles and their
rates) at arbitrary times. Two are provided:

* :class:`SurveyStrips`: an aerial photogrammetry flight over WGS84, parallel strips joined
  by coordinated banked turns with smooth roll-in and roll-out, optional climb and lead-in.
  Heading rate and climb rate are joined by C2 ramps, so acceleration and angular
  rate are continuous and every quantity is analytic except latitude and longitude, which are
  integrated by Gauss-Legendre quadrature to round-off level.
* :class:`FileTrajectory`: a reference trajectory read from a reference-table file (KF-GINS
  text or CSV, :mod:`insim.formats.logs`), interpolated by quintic splines (velocity and
  acceleration are the derivatives of the position spline).

:func:`exact_imu` integrates the true angular rate ``omega_ib_b`` and specific force ``f_ib_b``
over each IMU interval by Gauss-Legendre quadrature, giving the increments an ideal IMU would
output. The strapdown then reproduces the truth to its own algorithmic error.

References
----------
.. [1] P. D. Groves (2013), eqs. 2.56 (Euler rates), 5.53-5.54 (NED velocity equation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from ..base import earth
from ..base.rotations import euler_to_dcm_into, wrap_angle
from ..formats.logs import HEIGHT_RANGE_M, DataError, read_reference, record_line

GAUSS_NODES, GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(3)


@dataclass
class Motion:
    """Kinematic truth at a set of times; every array is time-major.

    Attributes
    ----------
    lla : (n, 3) latitude, longitude in rad, height in m.
    vel_n : (n, 3) NED velocity in m/s.
    acc_n : (n, 3) time derivative of ``vel_n`` (NED components) in m/s^2.
    rph : (n, 3) roll, pitch, heading in rad.
    rph_rate : (n, 3) their time derivatives in rad/s.
    """

    lla: np.ndarray
    vel_n: np.ndarray
    acc_n: np.ndarray
    rph: np.ndarray
    rph_rate: np.ndarray


@dataclass
class Truth:
    """Truth at the IMU sample times and the exact increments between them.

    Attributes
    ----------
    time : (n + 1,) s.
    lla, vel_n, rph : (n + 1, 3) as in :class:`Motion`.
    dtheta, dv : (n, 3) exact angular (rad) and velocity (m/s) increments in body axes over
        the interval ending at ``time[k + 1]`` (None for a recorded reference).
    """

    time: np.ndarray
    lla: np.ndarray
    vel_n: np.ndarray
    rph: np.ndarray
    dtheta: np.ndarray | None
    dv: np.ndarray | None

    @property
    def dt(self) -> float:
        return float(self.time[1] - self.time[0])


class FileTrajectory:
    """Reference trajectory from a reference-table file (:func:`insim.formats.logs.read_reference`).

    The file is the ``reference`` table of :mod:`insim.formats.logs` (columns ``week, time_s,
    lat_deg, lon_deg, height_m, vel_n_mps, vel_e_mps, vel_d_mps, roll_deg, pitch_deg,
    heading_deg``), in the KF-GINS text format or, for a name ending in ``.csv``, as CSV with
    those column names in the header: the format replays read and ``insim experiment=export``
    writes. Times are ``time_s`` (continued across a GPS week change).

    Position (lat, lon, h) and unwrapped Euler angles are interpolated by quintic splines;
    velocity and acceleration are the spline's derivatives mapped to NED, so they are
    consistent with position. The file's velocity columns are checked against the spline
    (a mismatch above ``vel_tolerance_mps`` RMS is reported as an error naming the worst
    line: the file is inconsistent or too coarse). Samples must be at 10 Hz or faster (to
    the file's microsecond print precision). The flight must be physical: latitudes within
    +-89 deg, heights within :data:`insim.formats.logs.HEIGHT_RANGE_M`, and the fitted
    splines' attitude rates at most :attr:`MAX_RATE_DEG_S` and accelerations at most
    :attr:`MAX_ACCEL_MPS2`, at the samples and halfway between them (a spike in one sample
    or a wrapped angle shows there). Every error is a one-line
    :class:`insim.formats.logs.DataError` (a ``ValueError``) naming the file and line.

    Parameters
    ----------
    path : the reference file.
    vel_tolerance_mps : largest accepted RMS (m/s) of file velocity minus spline velocity.
    """

    MIN_SAMPLES = 6  # a quintic spline needs six
    MAX_INTERVAL_S = 0.1 + 1e-6  # 10 Hz, to the microsecond precision of the files
    MAX_LAT_DEG = 89.0  # the NED mechanization is singular at the poles
    MAX_RATE_DEG_S = 400.0  # roll rate of an aerobatic aircraft
    MAX_ACCEL_MPS2 = 100.0  # about 10 g

    def __init__(self, path: str | Path, vel_tolerance_mps: float = 0.5):
        from scipy.interpolate import make_interp_spline

        path = Path(path)
        if not path.is_file():
            raise DataError(f"{path}: no such trajectory file")
        ref = read_reference(path)
        t = ref.time
        if len(t) < self.MIN_SAMPLES:
            raise DataError(f"{path}: needs at least {self.MIN_SAMPLES} records, has {len(t)}")
        dt = np.diff(t)
        if dt.max() > self.MAX_INTERVAL_S:
            k = int(np.argmax(dt))
            raise DataError(f"{path}:{record_line(path, k + 1)}: gap of {dt[k]:.3f} s "
                            f"(samples must be 10 Hz or faster)")
        self._check_position(path, ref.lla)
        self.start_time, self.end_time = float(t[0]), float(t[-1])
        lat, lon = ref.lla[:, 0], np.unwrap(ref.lla[:, 1])
        rph = ref.rph.copy()
        rph[:, 2] = np.unwrap(rph[:, 2])
        self._pos = make_interp_spline(t, np.column_stack([lat, lon, ref.lla[:, 2]]), k=5)
        self._att = make_interp_spline(t, rph, k=5)
        at_samples = self.motion(t)
        mismatch = np.linalg.norm(at_samples.vel_n - ref.vel_n, axis=1)
        rms = float(np.sqrt(np.mean(mismatch**2)))
        if not rms <= vel_tolerance_mps:
            k = int(np.argmax(mismatch))
            raise DataError(
                f"{path}:{record_line(path, k)}: velocity columns disagree with the position by "
                f"{rms:.3f} m/s RMS, {mismatch[k]:.3f} m/s here (tolerance {vel_tolerance_mps} m/s)"
            )
        self._check_dynamics(path, at_samples, self.motion((t[:-1] + t[1:]) / 2))

    def _check_position(self, path: Path, lla: np.ndarray) -> None:
        """Latitudes and heights of the file's records within the physical ranges."""
        lo, hi = HEIGHT_RANGE_M
        bad = np.flatnonzero(np.abs(np.degrees(lla[:, 0])) >= self.MAX_LAT_DEG)
        if bad.size:
            k = int(bad[0])
            raise DataError(f"{path}:{record_line(path, k)}: latitude {np.degrees(lla[k, 0]):.6f} deg "
                            f"(must lie in (-{self.MAX_LAT_DEG:g}, {self.MAX_LAT_DEG:g}) deg)")
        bad = np.flatnonzero((lla[:, 2] < lo) | (lla[:, 2] > hi))
        if bad.size:
            k = int(bad[0])
            raise DataError(f"{path}:{record_line(path, k)}: height {lla[k, 2]:g} m (must lie in "
                            f"[{lo:g}, {hi:g}] m, within the atmosphere)")

    def _check_dynamics(self, path: Path, at_samples: Motion, halfway: Motion) -> None:
        """Attitude rates and accelerations of the splines at the samples (record k) and
        halfway after them (between records k and k + 1) within the physical bounds."""
        for what, top, unit, values in (
                ("attitude rate", self.MAX_RATE_DEG_S, "deg/s",
                 lambda m: np.degrees(np.abs(m.rph_rate).max(axis=1))),
                ("acceleration", self.MAX_ACCEL_MPS2, "m/s^2",
                 lambda m: np.linalg.norm(m.acc_n, axis=1))):
            a, b = values(at_samples), values(halfway)
            worst = np.maximum(a[:-1], b)
            worst = np.append(worst, a[-1])
            k = int(np.argmax(worst))
            if not worst[k] <= top:
                raise DataError(f"{path}:{record_line(path, k)}: {what} of the fitted flight reaches "
                                f"{worst[k]:.4g} {unit} here (at most {top:g} {unit}; a spike in one "
                                "record, or an angle that wraps?)")

    def motion(self, t) -> Motion:
        t = np.asarray(t, dtype=float)
        p, dp, ddp = self._pos(t), self._pos(t, 1), self._pos(t, 2)
        lat, h = p[..., 0], p[..., 2]
        dlat, dlon, dh = dp[..., 0], dp[..., 1], dp[..., 2]
        R_M, R_N = earth.radii(lat)
        s, c = np.sin(lat), np.cos(lat)
        w = 1 - earth.E2 * s**2
        dRM = 3 * earth.A * (1 - earth.E2) * earth.E2 * s * c / w**2.5 * dlat
        dRN = earth.A * earth.E2 * s * c / w**1.5 * dlat
        vel = np.stack([(R_M + h) * dlat, (R_N + h) * c * dlon, -dh], axis=-1)
        acc = np.stack(
            [
                (dRM + dh) * dlat + (R_M + h) * ddp[..., 0],
                ((dRN + dh) * c - (R_N + h) * s * dlat) * dlon + (R_N + h) * c * ddp[..., 1],
                -ddp[..., 2],
            ],
            axis=-1,
        )
        rph = self._att(t)
        rph = rph.copy()
        rph[..., 2] = wrap_angle(rph[..., 2])
        return Motion(p, vel, acc, rph, self._att(t, 1))


def body_rates(m: Motion):
    """True ``omega_ib_b`` (n, 3) in rad/s and ``f_ib_b`` (n, 3) in m/s^2 of a Motion [1]_.

    ``omega_ib_b = omega_nb_b(Euler rates) + C_nb (omega_ie_n + omega_en_n)`` and
    ``f_ib_b = C_nb (dv_n/dt + (2 omega_ie_n + omega_en_n) x v_n - g_n)``.
    """
    n = len(m.lla)
    omega, f = np.empty((n, 3)), np.empty((n, 3))
    _body_rates(np.ascontiguousarray(m.lla), np.ascontiguousarray(m.vel_n),
                np.ascontiguousarray(m.acc_n), np.ascontiguousarray(m.rph),
                np.ascontiguousarray(m.rph_rate), omega, f)
    return omega, f


@njit(cache=True)
def _body_rates(lla, vel, acc, rph, rate, omega, f):
    """The kernel of :func:`body_rates`: rows (n, 3) in, ``omega`` and ``f`` (n, 3) written.

    ``omega_nb_b = (dphi - dpsi sin(theta), dtheta cos(phi) + dpsi cos(theta) sin(phi),
    -dtheta sin(phi) + dpsi cos(theta) cos(phi))`` for Euler angles (phi, theta, psi) [1]_.
    """
    C = np.empty((3, 3))
    for k in range(lla.shape[0]):
        lat, h = lla[k, 0], lla[k, 2]
        vn, ve, vd = vel[k, 0], vel[k, 1], vel[k, 2]
        wie = earth.earth_rate(lat)
        wen = earth.transport_rate(lat, h, vn, ve)
        win = (wie[0] + wen[0], wie[1] + wen[1], wie[2] + wen[2])
        a = (2 * wie[0] + wen[0], 2 * wie[1] + wen[1], 2 * wie[2] + wen[2])
        fn0 = acc[k, 0] + a[1] * vd - a[2] * ve
        fn1 = acc[k, 1] + a[2] * vn - a[0] * vd
        fn2 = acc[k, 2] + a[0] * ve - a[1] * vn - earth.gravity(lat, h)
        euler_to_dcm_into(rph[k, 0], rph[k, 1], rph[k, 2], C)
        sr, cr = math.sin(rph[k, 0]), math.cos(rph[k, 0])
        sp, cp = math.sin(rph[k, 1]), math.cos(rph[k, 1])
        dr, dp, dy = rate[k, 0], rate[k, 1], rate[k, 2]
        # C_nb = C_bn^T, so (C_nb x)_i = sum_j C_bn[j, i] x_j
        omega[k, 0] = dr - dy * sp + C[0, 0] * win[0] + C[1, 0] * win[1] + C[2, 0] * win[2]
        omega[k, 1] = dp * cr + dy * cp * sr + C[0, 1] * win[0] + C[1, 1] * win[1] + C[2, 1] * win[2]
        omega[k, 2] = -dp * sr + dy * cp * cr + C[0, 2] * win[0] + C[1, 2] * win[1] + C[2, 2] * win[2]
        f[k, 0] = C[0, 0] * fn0 + C[1, 0] * fn1 + C[2, 0] * fn2
        f[k, 1] = C[0, 1] * fn0 + C[1, 1] * fn1 + C[2, 1] * fn2
        f[k, 2] = C[0, 2] * fn0 + C[1, 2] * fn1 + C[2, 2] * fn2


def exact_imu(trajectory, rate_hz: float, start_time: float | None = None,
              end_time: float | None = None, chunk: int = 1 << 16,
              states: bool = True) -> Truth:
    """Truth at ``rate_hz`` and exact IMU increments by 3-point Gauss-Legendre quadrature.

    The trajectory is evaluated ``chunk`` intervals at a time (at their sample times and
    Gauss nodes), filling the preallocated results, so the memory beyond the result is
    bounded whatever the duration; the values do not depend on ``chunk``.

    Parameters
    ----------
    trajectory : object with ``start_time``, ``end_time`` and ``motion(t)``.
    rate_hz : IMU sample rate in Hz.
    chunk : IMU intervals evaluated at a time.
    states : False leaves out the position, velocity and attitude at the sample times
        (``lla``, ``vel_n``, ``rph`` are then (0, 3)): the increments alone, for a caller
        that wants the truth only at some samples (``trajectory.motion`` gives it there).

    Returns
    -------
    Truth
    """
    if not rate_hz > 0:
        raise ValueError("`rate_hz` must be positive")
    t0 = trajectory.start_time if start_time is None else start_time
    t1 = trajectory.end_time if end_time is None else end_time
    dt = 1.0 / rate_hz
    n = int(math.floor((t1 - t0) / dt + 1e-9))
    if n < 2:
        raise ValueError("trajectory shorter than two IMU intervals")
    chunk = max(int(chunk), 1)
    time = t0 + dt * np.arange(n + 1)
    ns = n + 1 if states else 0
    lla, vel_n, rph = np.empty((ns, 3)), np.empty((ns, 3)), np.empty((ns, 3))
    dtheta, dv = np.empty((n, 3)), np.empty((n, 3))
    offsets = dt / 2 * (1 + GAUSS_NODES)
    w = GAUSS_WEIGHTS * dt / 2
    for s in range(0, n, chunk):
        e = min(s + chunk, n)
        if states:
            se = e + 1 if e == n else e  # the last chunk also takes the final sample time
            m = trajectory.motion(time[s:se])
            lla[s:se], vel_n[s:se], rph[s:se] = m.lla, m.vel_n, m.rph
            del m
        tn = (time[s:e, None] + offsets).ravel()
        omega, f = body_rates(trajectory.motion(tn))
        dtheta[s:e] = np.einsum("nkj,k->nj", omega.reshape(e - s, 3, 3), w)
        dv[s:e] = np.einsum("nkj,k->nj", f.reshape(e - s, 3, 3), w)
    return Truth(time, lla, vel_n, rph, dtheta, dv)
