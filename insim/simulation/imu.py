"""Truth IMU error processes, grade presets and Allan deviation.

Per axis, for gyros and accelerometers alike (Sun et al. 2008, eqs. 1-8; Groves 2013, sec. 4.4)::

    omega_meas = (I + diag(s) + M) omega + b + w,    b = b_c + b_rw + b_gm

with ``b_c`` a turn-on random constant, ``b_rw`` a random walk (rate random walk PSD q),
``b_gm`` a first-order Gauss-Markov process (sd sigma, correlation time tau), ``s`` a
random-constant scale factor, ``M`` an optional small non-orthogonality (off-diagonal only),
and ``w`` white noise of root PSD N (angle / velocity random walk). Optional quantisation of
the increments keeps the residual (the output is the difference of the quantised running
sum), as real IMUs do.

Discretisation is exact at any rate [1]_: the random walk gains variance ``q dt`` per
sample, the Gauss-Markov process follows ``x_k = exp(-dt/tau) x_{k-1} + w_k`` with
``Var w = sigma^2 (1 - exp(-2 dt/tau))`` and starts in its stationary distribution, and the
white noise adds ``N sqrt(dt)`` of standard deviation to each increment. The bias used for
the interval ending at sample k is its value at k.

References
----------
.. [1] C. F. Van Loan, "Computing integrals involving the matrix exponential", IEEE TAC
       23(3), 1978; J. A. Farrell et al., "IMU error state modeling for state estimation and
       sensor calibration: a tutorial" (2022), sec. 5.
.. [2] IEEE Std 952-1997, Annex C (Allan variance of noise terms); N. El-Sheimy, H. Hou,
       X. Niu, "Analysis and modeling of inertial sensors using Allan variance", IEEE T-IM
       57(1), 2008, Table 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..base.sensors import ImuSpec, SensorSpec


@dataclass
class SensorErrors:
    """One realisation of a triad's errors.

    ``bias`` (n, 3) total bias at each sample (rad/s or m/s^2); ``bias_const``, ``bias_rw``,
    ``bias_gm`` its parts (n, 3) (``bias_const`` broadcast); ``scale`` (3,); ``misalign``
    (3, 3) with zero diagonal.
    """

    bias_const: np.ndarray
    bias_rw: np.ndarray
    bias_gm: np.ndarray
    scale: np.ndarray
    misalign: np.ndarray

    @property
    def bias(self) -> np.ndarray:
        return self.bias_const + self.bias_rw + self.bias_gm


def random_walk(n: int, q: float, dt: float, rng: np.random.Generator, x0=None) -> np.ndarray:
    """Random walk (n, 3) with PSD ``q`` (variance ``q dt`` per step), starting at ``x0``."""
    x0 = np.zeros(3) if x0 is None else np.asarray(x0, float)
    if q == 0:
        return np.broadcast_to(x0, (n, 3)).copy()
    steps = rng.standard_normal((n, 3)) * np.sqrt(q * dt)
    steps[0] = 0.0
    return x0 + np.cumsum(steps, axis=0)


def gauss_markov(n: int, sd: float, tau: float, dt: float, rng: np.random.Generator,
                 x0=None) -> np.ndarray:
    """First-order Gauss-Markov (n, 3), exact discretisation, stationary start by default."""
    if sd == 0:
        return np.zeros((n, 3))
    from scipy.signal import lfilter

    a = np.exp(-dt / tau)
    w = rng.standard_normal((n, 3)) * sd * np.sqrt(1 - a * a)
    w[0] = rng.standard_normal(3) * sd if x0 is None else np.asarray(x0, float)
    return lfilter([1.0], [1.0, -a], w, axis=0)


def draw_errors(spec: SensorSpec, n: int, dt: float, rng: np.random.Generator) -> SensorErrors:
    """Draw one realisation of a triad's bias processes, scale factor and misalignment."""
    const = rng.standard_normal(3) * spec.bias_sd
    rw = random_walk(n, spec.rw**2, dt, rng)
    gm = gauss_markov(n, spec.gm_sd, spec.gm_tau, dt, rng)
    scale = rng.standard_normal(3) * spec.scale_sd
    M = rng.standard_normal((3, 3)) * spec.misalign_sd
    np.fill_diagonal(M, 0.0)
    return SensorErrors(const, rw, gm, scale, M)


def corrupt(increments: np.ndarray, err: SensorErrors, spec: SensorSpec, dt: float,
            rng: np.random.Generator) -> np.ndarray:
    """Measured increments (n, 3) from exact ones: scale, misalignment, bias, noise, LSB."""
    A = np.diag(1.0 + err.scale) + err.misalign
    out = increments @ A.T + err.bias * dt
    if spec.white > 0:
        out += rng.standard_normal(out.shape) * (spec.white * np.sqrt(dt))
    if spec.quantum > 0:
        q = np.round(np.cumsum(out, axis=0) / spec.quantum) * spec.quantum
        out = np.diff(q, axis=0, prepend=np.zeros((1, 3)))
    return out


@dataclass
class ImuErrors:
    """A realisation of both triads' errors."""

    gyro: SensorErrors
    accel: SensorErrors


def simulate(dtheta, dv, spec: ImuSpec, dt: float, rng: np.random.Generator):
    """Measured increments and the true errors for exact increments (n, 3) each.

    Independent child generators are spawned for the gyro and accelerometer processes so
    that switching one process on or off leaves the other's draws unchanged.

    Returns
    -------
    dtheta_meas, dv_meas : (n, 3) ndarray
    errors : ImuErrors
    """
    n = len(dtheta)
    rg, ra = rng.spawn(2)
    eg = draw_errors(spec.gyro, n, dt, rg)
    ea = draw_errors(spec.accel, n, dt, ra)
    return (corrupt(dtheta, eg, spec.gyro, dt, rg), corrupt(dv, ea, spec.accel, dt, ra),
            ImuErrors(eg, ea))


def allan_deviation(rate: np.ndarray, dt: float, taus=None):
    """Overlapping Allan deviation of a rate record (n,) or (n, k) sampled every ``dt``.

    Returns ``(taus, adev)``; default taus are ~10 per decade from ``dt`` to ``n dt / 9``.
    Computed from the cumulative sum (the integrated signal) as in IEEE Std 952 [2]_.
    """
    rate = np.asarray(rate, float)
    n = rate.shape[0]
    theta = np.concatenate([np.zeros((1,) + rate.shape[1:]), np.cumsum(rate, axis=0) * dt])
    if taus is None:
        m = np.unique(np.logspace(0, np.log10(n / 9), 40).astype(int))
    else:
        m = np.unique(np.maximum(np.round(np.asarray(taus) / dt).astype(int), 1))
    adev = []
    for mi in m:
        d = theta[2 * mi:] - 2 * theta[mi:-mi] + theta[: -2 * mi]
        adev.append(np.sqrt(np.mean(d**2, axis=0) / (2 * (mi * dt) ** 2)))
    return m * dt, np.array(adev)


def allan_variance_model(taus, spec: SensorSpec, dt: float) -> np.ndarray:
    """Analytic Allan variance of a triad's stochastic errors at cluster times ``taus``.

    Sum of the independent terms [2]_: white ``N^2/T``, random walk ``K^2 T/3``,
    Gauss-Markov ``(q tau^2/T)(1 - tau/(2T)(3 - 4 e^{-T/tau} + e^{-2T/tau}))`` with
    ``q = 2 sigma^2/tau``, and quantisation ``3 Q^2 / T^2`` (Q the increment LSB).
    """
    T = np.asarray(taus, float)
    av = spec.white**2 / T + spec.rw**2 * T / 3
    if spec.gm_sd > 0:
        tc = spec.gm_tau
        q = 2 * spec.gm_sd**2 / tc
        av = av + q * tc**2 / T * (1 - tc / (2 * T) * (3 - 4 * np.exp(-T / tc) + np.exp(-2 * T / tc)))
    if spec.quantum > 0:
        av = av + 3 * spec.quantum**2 / T**2
    return av
