"""Truth trajectories and their exact IMU increments.

A trajectory is any object with ``start_time``, ``end_time`` and ``motion(t)`` returning a
:class:`Motion` (position, NED velocity and its time derivative, Euler angles and their
rates) at arbitrary times. Two are provided:

* :class:`SurveyStrips`: an aerial photogrammetry flight over WGS84, parallel strips joined
  by coordinated banked turns with smooth roll-in and roll-out, optional climb and lead-in.
  Heading rate and climb rate are joined by C2 ramps, so acceleration and angular
  rate are continuous and every quantity is analytic except latitude and longitude, which are
  integrated by Gauss-Legendre quadrature to round-off level.
* :class:`FileTrajectory`: a reference trajectory read from CSV, interpolated by quintic
  splines (velocity and acceleration are the derivatives of the position spline).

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
from ..base.rotations import wrap_angle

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
        the interval ending at ``time[k + 1]``.
    """

    time: np.ndarray
    lla: np.ndarray
    vel_n: np.ndarray
    rph: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray

    @property
    def dt(self) -> float:
        return float(self.time[1] - self.time[0])


TRAJECTORY_COLUMNS = (
    "time_s", "lat_deg", "lon_deg", "height_m", "vel_n_mps", "vel_e_mps", "vel_d_mps",
    "roll_deg", "pitch_deg", "heading_deg",
)


class FileTrajectory:
    """Reference trajectory from a CSV file with the header of ``TRAJECTORY_COLUMNS``.

    Position (lat, lon, h) and unwrapped Euler angles are interpolated by quintic splines;
    velocity and acceleration are the spline's derivatives mapped to NED, so they are
    consistent with position. The file's velocity columns are checked against the spline
    (a mismatch above ``vel_tolerance_mps`` RMS is reported as an error: the file is
    inconsistent or too coarse). Samples must be at 10 Hz or faster.
    """

    def __init__(self, path: str | Path, vel_tolerance_mps: float = 0.5):
        from scipy.interpolate import make_interp_spline

        path = Path(path)
        data = read_trajectory_csv(path)
        t = data[:, 0]
        self.start_time, self.end_time = float(t[0]), float(t[-1])
        lat, lon = np.radians(data[:, 1]), np.unwrap(np.radians(data[:, 2]))
        rph = np.radians(data[:, 7:10])
        rph[:, 2] = np.unwrap(rph[:, 2])
        self._pos = make_interp_spline(t, np.column_stack([lat, lon, data[:, 3]]), k=5)
        self._att = make_interp_spline(t, rph, k=5)
        mid = self.motion(t)
        err = np.sqrt(np.mean(np.sum((mid.vel_n - data[:, 4:7]) ** 2, axis=1)))
        if not err <= vel_tolerance_mps:
            raise ValueError(
                f"{path}: velocity columns disagree with the position by {err:.3f} m/s RMS "
                f"(tolerance {vel_tolerance_mps} m/s)"
            )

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


def read_trajectory_csv(path: Path) -> np.ndarray:
    """Read and check a reference-trajectory CSV; errors name the file and line."""
    if not path.is_file():
        raise ValueError(f"{path}: no such trajectory file")
    with path.open() as f:
        header = [h.strip() for h in f.readline().strip().split(",")]
        if header != list(TRAJECTORY_COLUMNS):
            raise ValueError(
                f"{path}:1: header must be {','.join(TRAJECTORY_COLUMNS)}, got {','.join(header)}"
            )
        rows = []
        for lineno, line in enumerate(f, start=2):
            if not line.strip():
                continue
            parts = line.split(",")
            try:
                values = [float(x) for x in parts]
            except ValueError:
                raise ValueError(f"{path}:{lineno}: not a number in {line.strip()!r}") from None
            if len(values) != len(TRAJECTORY_COLUMNS) or not np.all(np.isfinite(values)):
                raise ValueError(
                    f"{path}:{lineno}: expected {len(TRAJECTORY_COLUMNS)} finite values"
                )
            rows.append(values)
    data = np.array(rows)
    if len(data) < 6:
        raise ValueError(f"{path}: needs at least 6 samples, has {len(data)}")
    dt = np.diff(data[:, 0])
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        raise ValueError(f"{path}:{bad[0] + 3}: time does not increase")
    if dt.max() > 0.1 + 1e-9:
        k = int(np.argmax(dt))
        raise ValueError(f"{path}:{k + 3}: gap of {dt[k]:.3f} s (samples must be 10 Hz or faster)")
    return data


def write_trajectory_csv(path: Path, time, lla, vel_n, rph) -> None:
    """Write a reference trajectory CSV (the format :class:`FileTrajectory` reads)."""
    arr = np.column_stack(
        [time, np.degrees(lla[:, 0]), np.degrees(lla[:, 1]), lla[:, 2], vel_n, np.degrees(rph)]
    )
    np.savetxt(path, arr, delimiter=",", header=",".join(TRAJECTORY_COLUMNS), comments="",
               fmt=["%.6f", "%.12f", "%.12f", "%.6f"] + ["%.8f"] * 3 + ["%.10f"] * 3)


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
    for k in range(lla.shape[0]):
        lat, h = lla[k, 0], lla[k, 2]
        sl, cl = math.sin(lat), math.cos(lat)
        R_M, R_N = earth.meridian_radius(lat), earth.prime_vertical_radius(lat)
        vn, ve, vd = vel[k, 0], vel[k, 1], vel[k, 2]
        wie = (earth.OMEGA_E * cl, 0.0, -earth.OMEGA_E * sl)
        wen = (ve / (R_N + h), -vn / (R_M + h), -ve * sl / cl / (R_N + h))
        win = (wie[0] + wen[0], wie[1] + wen[1], wie[2] + wen[2])
        a = (2 * wie[0] + wen[0], 2 * wie[1] + wen[1], 2 * wie[2] + wen[2])
        fn0 = acc[k, 0] + a[1] * vd - a[2] * ve
        fn1 = acc[k, 1] + a[2] * vn - a[0] * vd
        fn2 = acc[k, 2] + a[0] * ve - a[1] * vn - earth.gravity(lat, h)
        sr, cr = math.sin(rph[k, 0]), math.cos(rph[k, 0])
        sp, cp = math.sin(rph[k, 1]), math.cos(rph[k, 1])
        sh, ch = math.sin(rph[k, 2]), math.cos(rph[k, 2])
        # C_bn columns; C_nb = C_bn^T, so (C_nb x)_i = sum_j C_bn[j, i] x_j
        c00, c01, c02 = cp * ch, -cr * sh + sr * sp * ch, sr * sh + cr * sp * ch
        c10, c11, c12 = cp * sh, cr * ch + sr * sp * sh, -sr * ch + cr * sp * sh
        c20, c21, c22 = -sp, sr * cp, cr * cp
        dr, dp, dy = rate[k, 0], rate[k, 1], rate[k, 2]
        omega[k, 0] = dr - dy * sp + c00 * win[0] + c10 * win[1] + c20 * win[2]
        omega[k, 1] = dp * cr + dy * cp * sr + c01 * win[0] + c11 * win[1] + c21 * win[2]
        omega[k, 2] = -dp * sr + dy * cp * cr + c02 * win[0] + c12 * win[1] + c22 * win[2]
        f[k, 0] = c00 * fn0 + c10 * fn1 + c20 * fn2
        f[k, 1] = c01 * fn0 + c11 * fn1 + c21 * fn2
        f[k, 2] = c02 * fn0 + c12 * fn1 + c22 * fn2


def exact_imu(trajectory, rate_hz: float, start_time: float | None = None,
              end_time: float | None = None) -> Truth:
    """Truth at ``rate_hz`` and exact IMU increments by 3-point Gauss-Legendre quadrature.

    Parameters
    ----------
    trajectory : object with ``start_time``, ``end_time`` and ``motion(t)``.
    rate_hz : IMU sample rate in Hz.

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
    time = t0 + dt * np.arange(n + 1)
    m = trajectory.motion(time)
    tn = (time[:-1, None] + dt / 2 * (1 + GAUSS_NODES)).ravel()
    omega, f = body_rates(trajectory.motion(tn))
    w = GAUSS_WEIGHTS * dt / 2
    dtheta = np.einsum("nkj,k->nj", omega.reshape(n, 3, 3), w)
    dv = np.einsum("nkj,k->nj", f.reshape(n, 3, 3), w)
    return Truth(time, m.lla, m.vel_n, m.rph, dtheta, dv)
