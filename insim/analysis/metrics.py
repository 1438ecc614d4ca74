"""Errors against truth, RMS, NEES/NIS and chi-square consistency bands.

Reads stored results (a :class:`insim.filter.Solution` and its
:class:`insim.scenario.Scenario`); never re-runs a filter. Conventions as in
:mod:`insim.error_state`: navigation errors estimate minus truth, sensor errors truth minus
estimate.

References
----------
.. [1] Y. Bar-Shalom, X. R. Li, T. Kirubarajan, *Estimation with Applications to Tracking
       and Navigation* (2001), sec. 5.4 (NEES, NIS, chi-square tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from ..base import earth
from ..base.rotations import dcm_to_euler, euler_to_dcm, small_angle_error, wrap_angle
from ..navigation.error_state import ATT, NAV, POS, VEL, truth_parts

RAD2DEG = 180.0 / np.pi


@dataclass
class Errors:
    """Per-record errors of a run. ``time`` (m,); ``nav`` (m, 9) = [dr_n m, dv_n m/s, phi rad];
    ``rph`` (m, 3) roll, pitch, heading errors (rad, wrapped); ``state`` (m, n) the full
    error state (sensor parts truth minus estimate); ``valid`` (m,) bool."""

    time: np.ndarray
    nav: np.ndarray
    rph: np.ndarray
    state: np.ndarray
    valid: np.ndarray


def true_sensor_state(solution, scenario, index) -> np.ndarray:
    """True values (m, n) of each sensor block at IMU sample indices (nav slots zero).

    The truth's parts go to the model's blocks by
    :func:`insim.navigation.error_state.truth_parts`, the rule the tuning follows too.
    """
    model = solution.model
    k = np.maximum(np.asarray(index) - 1, 0)
    out = np.zeros((len(k), model.n_states))
    if scenario.reference.imu_errors is None:  # a recorded log: the sensor errors are unknown
        out[:, 9:] = np.nan
        return out
    errs = scenario.reference.imu_errors
    for i, (b, o) in enumerate(zip(model.blocks, model.offsets, strict=True)):
        parts = truth_parts(model.blocks, i)
        if parts == ("lever_arm",):
            out[:, o:o + 3] = scenario.reference.lever_arm_b
            continue
        e = errs.gyro if b.quantity.startswith("gyro") else errs.accel
        if parts == ("scale",):
            out[:, o:o + 3] = e.scale
            continue
        value = {"constant": e.bias_const, "random_walk": e.bias_rw[k], "gauss_markov": e.bias_gm[k]}
        out[:, o:o + 3] = sum(value[p] for p in parts)
    return out


def errors(solution, scenario) -> Errors:
    """Errors of a run against its scenario's truth at the record times (all NaN when the
    scenario has no truth, e.g. a log replayed without a reference)."""
    truth = scenario.reference.truth
    if truth is None:
        m = len(solution.time)
        nan = np.full((m, 9), np.nan)
        return Errors(solution.time, nan, nan[:, :3], np.full((m, solution.model.n_states), np.nan),
                      np.arange(m) < solution.n_records)
    idx = solution.record_index
    m = len(idx)
    valid = np.arange(m) < solution.n_records
    lla_t, vel_t = truth.lla[idx], truth.vel_n[idx]
    C_t = euler_to_dcm(truth.rph[idx])
    dr = earth.lla_difference_ned(solution.lla, lla_t)
    dv = solution.vel_n - vel_t
    C_e = solution.C_bn
    phi = np.where(valid[:, None], small_angle_error(np.nan_to_num(C_e), C_t), np.nan)
    drph = dcm_to_euler(np.nan_to_num(C_e)) - truth.rph[idx]
    drph = wrap_angle(drph)
    nav = np.column_stack([dr, dv, phi])
    state = true_sensor_state(solution, scenario, idx) - solution.sensor
    state[:, NAV] = nav
    return Errors(solution.time, nav, np.where(valid[:, None], drph, np.nan), state, valid)


def nees(err: np.ndarray, P: np.ndarray) -> np.ndarray:
    """NEES ``e^T P^-1 e`` (m,) for errors (m, k) and covariances (m, k, k) by Cholesky.

    NaN where P is not positive definite (e.g. a zero initial covariance at t = 0)."""
    try:
        L = np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        out = np.full(len(err), np.nan)
        for i in range(len(err)):
            try:
                Li = np.linalg.cholesky(P[i])
            except np.linalg.LinAlgError:
                continue
            out[i] = np.sum(np.linalg.solve(Li, err[i]) ** 2)
        return out
    y = np.linalg.solve(L, err[..., None])[..., 0]
    return np.sum(y**2, axis=-1)


def nav_nees(solution, err: Errors) -> np.ndarray:
    """9-dof navigation NEES per record (NaN where invalid)."""
    out = np.full(len(err.time), np.nan)
    v = err.valid
    out[v] = nees(err.nav[v], solution.P[v][:, NAV, NAV])
    return out


def full_nees(solution, err: Errors) -> np.ndarray:
    """Full-state NEES per record (meaningful for a matched model)."""
    out = np.full(len(err.time), np.nan)
    v = err.valid
    out[v] = nees(err.state[v], solution.P[v])
    return out


def nis(solution) -> np.ndarray:
    """NIS ``z^T S^-1 z`` (g,) of the GNSS innovations (3 dof)."""
    ok = np.all(np.isfinite(solution.innovation), axis=1)
    out = np.full(len(solution.gnss_time), np.nan)
    if ok.any():
        out[ok] = nees(solution.innovation[ok], solution.S[ok])
    return out


def chi2_band(n_runs: int, dof: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided band of ANEES = mean over n_runs of NEES / dof [1]_."""
    a = (1 - level) / 2
    nd = n_runs * dof
    return stats.chi2.ppf(a, nd) / nd, stats.chi2.ppf(1 - a, nd) / nd


def euler_sigma(solution) -> np.ndarray:
    """Filter sigmas (m, 3) of roll, pitch, heading in rad, from the phi covariance.

    ``C_est = (I - [phi x]) C`` rotates the estimate by -phi in n, so the Euler errors are
    ``-E^-1 phi`` with ``E`` the Euler-rate-to-n-frame-rate matrix of z-y-x angles.
    """
    rph = dcm_to_euler(np.nan_to_num(solution.C_bn))
    th, ps = rph[:, 1], rph[:, 2]
    z = np.zeros_like(th)
    E = np.stack([np.stack([np.cos(th) * np.cos(ps), -np.sin(ps), z], -1),
                  np.stack([np.cos(th) * np.sin(ps), np.cos(ps), z], -1),
                  np.stack([-np.sin(th), z, z + 1], -1)], -2)
    Ei = np.linalg.inv(E)
    cov = Ei @ solution.P[:, ATT, ATT] @ np.swapaxes(Ei, -1, -2)
    return np.sqrt(np.einsum("kii->ki", cov))


def _finite(x) -> np.ndarray:
    x = np.asarray(x, float).ravel()
    return x[np.isfinite(x)]


def _mean(x) -> float:
    """Mean of the finite values; NaN (silently) when there are none."""
    f = _finite(x)
    return float(np.mean(f)) if f.size else np.nan


def _rms(x) -> float:
    f = _finite(x)
    return float(np.sqrt(np.mean(f**2))) if f.size else np.nan


def _max(x) -> float:
    f = _finite(x)
    return float(np.max(f)) if f.size else np.nan


def run_metrics(solution, scenario, skip_s: float = 0.0) -> tuple[dict, dict]:
    """Scalar metrics of one run (the ``runs.csv`` row) and its per-epoch series.

    RMS are over the records after ``skip_s`` from the start, 3-D for position and
    velocity; ``nees_nav`` is the time mean of NEES_nav / 9 (a summary, not a test: errors
    are correlated in time); ``nis`` the time mean of NIS / 3 (a valid test: innovations are
    white).
    """
    err = errors(solution, scenario)
    t_rel = err.time - scenario.time[0]
    w = (t_rel >= skip_s) & err.valid
    e_nav = nav_nees(solution, err)
    sig = solution.sigma
    esig = euler_sigma(solution)
    nis_v = nis(solution)
    nis_ok = np.isfinite(nis_v)
    nav, rph = err.nav[w], err.rph[w]
    pos3 = np.linalg.norm(nav[:, POS], axis=1)
    row = {
        "pos_rms_m": _rms(pos3),
        "pos_max_m": _max(pos3),
        "vel_rms_mps": _rms(np.linalg.norm(nav[:, VEL], axis=1)),
        "roll_rms_deg": _rms(rph[:, 0]) * RAD2DEG,
        "pitch_rms_deg": _rms(rph[:, 1]) * RAD2DEG,
        "heading_rms_deg": _rms(rph[:, 2]) * RAD2DEG,
        "nees_nav": _mean(e_nav[w]) / 9,
        "diverged": bool(solution.diverged),
        "nis": _mean(nis_v) / 3,
        "nees_full": _mean(full_nees(solution, err)[w]) / solution.model.n_states,
        "pos_sd_m": _mean(np.linalg.norm(sig[w][:, POS], axis=1)),
        "vel_sd_mps": _mean(np.linalg.norm(sig[w][:, VEL], axis=1)),
        "roll_sd_deg": _mean(esig[w, 0]) * RAD2DEG,
        "pitch_sd_deg": _mean(esig[w, 1]) * RAD2DEG,
        "heading_sd_deg": _mean(esig[w, 2]) * RAD2DEG,
        "innov_rms_m": _rms(np.linalg.norm(solution.innovation[nis_ok], axis=1)),
        "resid_rms_m": _rms(np.linalg.norm(solution.residual[nis_ok], axis=1)),
    }
    series = {"t_s": t_rel, "nees_nav": e_nav / 9, "err": err, "nis": nis_v / 3}
    return row, series
