"""The loosely-coupled closed-loop error-state EKF run loop.

Every IMU sample is compensated with the current sensor-error estimates and mechanized
(:mod:`insim.strapdown`); the sensor-coupling integrals of F are accumulated sample by
sample and the covariance is propagated every ``cov_every`` samples and before each update
(:mod:`insim.error_state`, :mod:`insim.kalman`). A GNSS epoch inside an IMU interval splits
it (the increments are shared in proportion). At each epoch the antenna position is
predicted with the estimated lever arm and the update is done in Joseph form::

    z = D (p_ant_pred - p_ant_meas) = dr + [(C_bn l) x] phi - C_bn d_l + v,  R = diag(sd^2)
    H = [I, 0, [(C_bn l) x], 0 ..., -C_bn]

(the lever-arm error is truth minus estimate, hence ``-C_bn``). The estimate is fed back
(closed loop) and the error state reset to zero. Between updates the estimate of a
Gauss-Markov state decays with its mean, ``x_est(t) = exp(-(t - t_k)/tau) x_est(t_k)``.
Outages simply skip updates. A run whose
covariance or state stops being finite, whose covariance gets a negative diagonal, or whose
innovation exceeds 10 km, is stopped and flagged as diverged; what was recorded before stays
valid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..base.records import NAV_LLA, NAV_QUAT, NAV_SIZE, NAV_VEL, Measurements
from ..base.rotations import quat_to_dcm
from . import kalman
from .error_state import (
    P_GAUSS_MARKOV,
    Q_ACCEL_BIAS,
    Q_ACCEL_SCALE,
    Q_GYRO_BIAS,
    Q_GYRO_SCALE,
    Q_LEVER,
    FilterModel,
    build_FT,
)
from .strapdown import quat_dcm, quat_mult, radii, rotvec_quat, step

STATUS_OK, STATUS_DIVERGED = 0, 1


@njit(cache=True)
def _compensation(est, blk_off, blk_q):
    """Current gyro bias, accel bias, gyro scale, accel scale, lever arm estimates."""
    out = np.zeros((5, 3))
    for b in range(len(blk_off)):
        o = blk_off[b]
        for i in range(3):
            out[blk_q[b], i] += est[o + i]
    return out


@njit(cache=True)
def _kernel(nav0, dth_m, dv_m, imu_t, g_t, g_lla, g_sd, rec_idx, blk_off, blk_q, blk_p,
            blk_tau, qc, P0, lever0, cov_every, out_nav, out_P, out_est, out_z, out_S, out_res):
    n = P0.shape[0]
    nav = nav0.copy()
    prev = nav0.copy()
    P = P0.copy()
    est = np.zeros(n)
    for i in range(3):
        est[n - 3 + i] = lever0[i]
    FT = np.zeros((n, n))
    Phi = np.zeros((n, n))
    w1 = np.zeros((n, n))
    w2 = np.zeros((n, n))
    C = np.zeros((3, 3))
    sumC = np.zeros((3, 3))
    sumCf = np.zeros((3, 3))
    sumCw = np.zeros((3, 3))
    sumCdv = np.zeros(3)
    sumT = 0.0
    count = 0
    dth_prev = np.zeros(3)
    dv_prev = np.zeros(3)
    dth = np.zeros(3)
    dvc = np.zeros(3)
    comp = _compensation(est, blk_off, blk_q)
    jg = 0
    jr = 0
    n_g = len(g_t)
    n_rec = len(rec_idx)
    if n_rec > 0 and rec_idx[0] == 0:
        out_nav[0] = nav
        out_P[0] = P
        out_est[0] = est
        jr = 1
    n_samples = dth_m.shape[0]
    first = True
    for k in range(n_samples):
        t_start = imu_t[k]
        t_end = imu_t[k + 1]
        dt = t_end - t_start
        frac_done = 0.0
        while True:
            # next stop: a GNSS epoch inside this interval, or its end
            upd = False
            frac = 1.0
            if jg < n_g and g_t[jg] <= t_end + 1e-9 * dt:
                frac = min(max((g_t[jg] - t_start) / dt, frac_done), 1.0)
                upd = True
            h = frac - frac_done
            if h > 1e-12:
                for i in range(3):
                    dth[i] = ((dth_m[k, i] - comp[Q_GYRO_BIAS, i] * dt) * h
                              / (1.0 + comp[Q_GYRO_SCALE, i]))
                    dvc[i] = ((dv_m[k, i] - comp[Q_ACCEL_BIAS, i] * dt) * h
                              / (1.0 + comp[Q_ACCEL_SCALE, i]))
                if first:
                    dth_prev[:] = dth
                    dv_prev[:] = dvc
                step(nav, prev, dth, dvc, dth_prev, dv_prev, dt * h, C)
                if first:
                    prev[:] = nav0
                    first = False
                dth_prev[:] = dth
                dv_prev[:] = dvc
                hs = dt * h
                for i in range(3):
                    for j in range(3):
                        sumC[i, j] += C[i, j] * hs
                        sumCf[i, j] += C[i, j] * dvc[j]
                        sumCw[i, j] += C[i, j] * dth[j]
                    sumCdv[i] += C[i, 0] * dvc[0] + C[i, 1] * dvc[1] + C[i, 2] * dvc[2]
                sumT += hs
                frac_done = frac
            if frac >= 1.0 - 1e-12 and not upd:
                count += 1
            if (upd or count >= cov_every or k == n_samples - 1) and sumT > 0.0:
                build_FT(FT, nav, sumT, sumC, sumCf, sumCw, sumCdv / sumT, blk_off, blk_q,
                         blk_p, blk_tau)
                kalman.transition(FT, Phi, w1)
                kalman.propagate(P, Phi, FT, qc, sumT, w1, w2)
                # the estimate of a Gauss-Markov state decays as its mean does; holding it
                # would leave an unmodelled forcing -x_est/tau in the error dynamics
                decayed = False
                for b in range(len(blk_off)):
                    if blk_p[b] == P_GAUSS_MARKOV:
                        a = math.exp(-sumT / blk_tau[b])
                        for i in range(3):
                            est[blk_off[b] + i] *= a
                        decayed = True
                if decayed:
                    comp = _compensation(est, blk_off, blk_q)
                sumC[:, :] = 0.0
                sumCf[:, :] = 0.0
                sumCw[:, :] = 0.0
                sumCdv[:] = 0.0
                sumT = 0.0
                count = 0
            if upd:
                # GNSS position update with the lever arm
                quat_dcm(nav[6:10], C)
                lev = comp[Q_LEVER]
                cl = C @ lev
                R_M, R_N = radii(nav[0])
                Rm = R_M + nav[2]
                Rn = (R_N + nav[2]) * math.cos(nav[0])
                z = np.empty(3)
                z[0] = (nav[0] - g_lla[jg, 0]) * Rm + cl[0]
                z[1] = (nav[1] - g_lla[jg, 1]) * Rn + cl[1]
                z[2] = -(nav[2] - g_lla[jg, 2]) + cl[2]
                H = np.zeros((3, n))
                for i in range(3):
                    H[i, i] = 1.0
                H[0, 7] = -cl[2]
                H[0, 8] = cl[1]
                H[1, 6] = cl[2]
                H[1, 8] = -cl[0]
                H[2, 6] = -cl[1]
                H[2, 7] = cl[0]
                for i in range(3):
                    for j in range(3):
                        H[i, n - 3 + j] = -C[i, j]
                Rmat = np.zeros((3, 3))
                for i in range(3):
                    Rmat[i, i] = g_sd[jg, i] ** 2
                dx, S = kalman.joseph_update(P, H, Rmat, z)
                out_z[jg] = z
                out_S[jg] = S
                out_res[jg] = z - H @ dx
                # feedback: navigation (estimate minus truth) ...
                nav[0] -= dx[0] / Rm
                nav[1] -= dx[1] / Rn
                nav[2] += dx[2]
                nav[3] -= dx[3]
                nav[4] -= dx[4]
                nav[5] -= dx[5]
                qphi = rotvec_quat(dx[6], dx[7], dx[8])
                q = quat_mult(qphi, nav[6:10])
                nq = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
                for i in range(4):
                    nav[6 + i] = q[i] / nq
                prev[:] = nav  # no extrapolation across the reset
                # ... and sensors / lever arm (truth minus estimate)
                for i in range(9, n):
                    est[i] += dx[i]
                comp = _compensation(est, blk_off, blk_q)
                ok = np.all(np.isfinite(P)) and np.all(np.isfinite(nav))
                for i in range(n):  # zero variance is legitimate (a state known exactly)
                    ok = ok and P[i, i] >= 0.0
                if not ok or np.max(np.abs(z)) > 1e4:
                    return STATUS_DIVERGED, k, jg
                jg += 1
                if frac >= 1.0 - 1e-12:
                    # the epoch closed the interval
                    if not (jg < n_g and g_t[jg] <= t_end + 1e-9 * dt):
                        break
                continue
            break
        while jr < n_rec and rec_idx[jr] == k + 1:
            out_nav[jr] = nav
            out_P[jr] = P
            out_est[jr] = est
            jr += 1
    return STATUS_OK, n_samples, jg


@dataclass
class Solution:
    """What one filter run returns.

    At record times (``time`` (m,), by default the GNSS epochs or 1 Hz; ``record_index`` (m,)
    the IMU sample index of each record): ``lla``, ``vel_n``
    (m, 3), ``q_bn`` (m, 4), ``P`` (m, n, n) after any update at that time, ``sensor``
    (m, n) the accumulated sensor/lever-arm estimates (zeros in the navigation slots).
    At GNSS epochs (``gnss_time`` (g,)): ``innovation`` (g, 3) in m (NED), its covariance
    ``S`` (g, 3, 3) and the post-update ``residual`` (g, 3). ``diverged`` is True when the
    run was stopped; ``n_records`` tells how many records are valid then.
    """

    model: FilterModel
    time: np.ndarray
    record_index: np.ndarray
    lla: np.ndarray
    vel_n: np.ndarray
    q_bn: np.ndarray
    P: np.ndarray
    sensor: np.ndarray
    gnss_time: np.ndarray
    innovation: np.ndarray
    S: np.ndarray
    residual: np.ndarray
    diverged: bool
    n_records: int

    @property
    def C_bn(self):
        return quat_to_dcm(self.q_bn)

    @property
    def sigma(self):
        return np.sqrt(np.einsum("kii->ki", self.P))

    def estimate(self, quantity: str, process: str | None = None) -> np.ndarray:
        """Estimates (m, 3) of a sensor quantity: summed over all its blocks if no process."""
        out = np.zeros((len(self.time), 3))
        found = False
        for b, o in zip(self.model.blocks, self.model.offsets, strict=True):
            if b.quantity == quantity and (process is None or b.process == process):
                out += self.sensor[:, o:o + 3]
                found = True
        if not found:
            raise KeyError(f"model {self.model.name!r} has no {quantity} block")
        return out


def run(model: FilterModel, measurements: Measurements, record_index=None,
        cov_every: int = 25) -> Solution:
    """Run the filter over one run's measurements.

    Parameters
    ----------
    model : FilterModel
    measurements : Measurements
        IMU sample times and increments, GNSS antenna positions with their sds, the nominal
        lever arm and the initial navigation estimate (what a filter may see, nothing else).
    record_index : IMU sample indices (0..n) at which to record; default: the sample nearest
        each GNSS epoch, or every second without GNSS.
    cov_every : covariance propagation every this many IMU samples (and at each update).
    """
    if cov_every < 1:
        raise ValueError("`cov_every` must be a positive integer")
    m_ = measurements
    dtheta = np.ascontiguousarray(m_.dtheta, float)
    dv = np.ascontiguousarray(m_.dv, float)
    n = len(dtheta)
    time = np.ascontiguousarray(m_.time, float)
    if np.any(np.diff(time) <= 0):
        raise ValueError("`time` must increase")
    gnss_time = np.ascontiguousarray(m_.gnss.time, float)
    if record_index is None:
        if len(gnss_time):
            record_index = nearest_index(time, gnss_time)
        else:
            step = max(int(round(1.0 / np.median(np.diff(time)))), 1)
            record_index = np.arange(0, n + 1, step)
    record_index = np.unique(np.clip(np.asarray(record_index, np.int64), 0, n))
    off, qid, pid, tau, qc, P0 = model.arrays()
    ns, m, g = model.n_states, len(record_index), len(gnss_time)
    out_nav = np.full((m, NAV_SIZE), np.nan)
    out_P = np.full((m, ns, ns), np.nan)
    out_est = np.full((m, ns), np.nan)
    out_z = np.full((g, 3), np.nan)
    out_S = np.full((g, 3, 3), np.nan)
    out_res = np.full((g, 3), np.nan)
    status, k_done, _ = _kernel(
        np.asarray(m_.nav0, float), dtheta, dv, time, gnss_time,
        np.ascontiguousarray(m_.gnss.lla, float), np.ascontiguousarray(m_.gnss.sd_ned, float),
        record_index, off, qid, pid, tau, qc, P0, np.asarray(m_.lever_arm_b, float), int(cov_every),
        out_nav, out_P, out_est, out_z, out_S, out_res)
    n_valid = int(np.sum(record_index <= k_done)) if status == STATUS_DIVERGED else m
    return Solution(model, time[record_index], record_index, out_nav[:, NAV_LLA],
                    out_nav[:, NAV_VEL], out_nav[:, NAV_QUAT], out_P, out_est, gnss_time, out_z,
                    out_S, out_res, bool(status == STATUS_DIVERGED), n_valid)


def nearest_index(time: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the sample of ``time`` (sorted) nearest to each of ``t``."""
    i = np.clip(np.searchsorted(time, t), 1, len(time) - 1)
    return np.where(np.abs(time[i - 1] - t) <= np.abs(time[i] - t), i - 1, i)


def transition_matrix(model: FilterModel, nav0, dtheta, dv, dt: float, cov_every: int = 25,
                      sensor_estimate=None) -> np.ndarray:
    """The filter's discrete transition Phi (n, n) over increments (n_samples, 3), built
    exactly as the run loop builds it (for Jacobian tests and observability analysis).
    Loops in Python: for short spans only."""
    off, qid, pid, tau, _, _ = model.arrays()
    n = model.n_states
    nav = np.asarray(nav0, float).copy()
    prev = nav.copy()
    est = np.zeros(n) if sensor_estimate is None else np.asarray(sensor_estimate, float)
    comp = _compensation(est, off, qid)
    Phi_total = np.eye(n)
    FT, Phi, work = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    C = np.zeros((3, 3))
    sums = [np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3)]
    T = 0.0
    dth_p = dv_p = None
    for k in range(len(dtheta)):
        dth = (dtheta[k] - comp[Q_GYRO_BIAS] * dt) / (1 + comp[Q_GYRO_SCALE])
        dvc = (dv[k] - comp[Q_ACCEL_BIAS] * dt) / (1 + comp[Q_ACCEL_SCALE])
        if dth_p is None:
            dth_p, dv_p = dth, dvc
        step(nav, prev, dth, dvc, dth_p, dv_p, dt, C)
        if k == 0:
            prev[:] = nav0
        dth_p, dv_p = dth, dvc
        sums[0] += C * dt
        sums[1] += C * dvc[None, :]
        sums[2] += C * dth[None, :]
        sums[3] += C @ dvc
        T += dt
        if (k + 1) % cov_every == 0 or k == len(dtheta) - 1:
            build_FT(FT, nav, T, sums[0], sums[1], sums[2], sums[3] / T, off, qid, pid, tau)
            kalman.transition(FT, Phi, work)
            Phi_total = Phi @ Phi_total
            sums = [np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3)]
            T = 0.0
    return Phi_total


__all__ = ["Solution", "run", "transition_matrix"]
