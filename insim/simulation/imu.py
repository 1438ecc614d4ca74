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

Memory is bounded for any record length: :func:`simulate` generates the processes and the
measured increments in chunks, carrying each process's state (the random walk's and the
Gauss-Markov process's last value, the quantiser's running sum) from chunk to chunk, and
keeps the true bias processes only at the intervals asked for. Every random process draws
from its own child generator, consecutively chunk after chunk, so a realisation does not
depend on the chunk size, and switching one process on or off leaves the others unchanged.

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

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..base.sensors import ImuSpec, SensorSpec

CHUNK = 1 << 16
"""Default number of IMU intervals :func:`simulate` generates at a time (about 1.5 MB per
(chunk, 3) temporary); the result does not depend on it."""


@dataclass
class SensorErrors:
    """One realisation of a triad's errors.

    Attributes
    ----------
    bias_const : (3,) turn-on bias (rad/s or m/s^2).
    bias_rw, bias_gm : (r, 3) random-walk and Gauss-Markov parts of the bias at the intervals
        ``rows`` (the value used for interval k is its value at k).
    scale : (3,) scale-factor errors.
    misalign : (3, 3) non-orthogonality, zero diagonal.
    rows : (r,) sorted interval indices whose values ``bias_rw`` and ``bias_gm`` hold, or
        None when they hold every interval (r = n, row k is interval k). :meth:`index` maps
        interval indices to rows.
    """

    bias_const: np.ndarray
    bias_rw: np.ndarray
    bias_gm: np.ndarray
    scale: np.ndarray
    misalign: np.ndarray
    rows: np.ndarray | None = None

    @property
    def bias(self) -> np.ndarray:
        """Total bias (r, 3) at the held rows."""
        return self.bias_const + self.bias_rw + self.bias_gm

    def index(self, k) -> np.ndarray:
        """Rows of ``bias_rw`` / ``bias_gm`` holding intervals ``k``; ValueError if one is not held."""
        k = np.asarray(k)
        if self.rows is None:
            return k
        if k.size == 0:
            return np.zeros(k.shape, np.intp)
        pos = np.minimum(np.searchsorted(self.rows, k), max(len(self.rows) - 1, 0))
        if len(self.rows) == 0 or np.any(self.rows[pos] != k):
            raise ValueError("interval indices not held by these errors (see `rows`)")
        return pos


@dataclass
class ImuErrors:
    """A realisation of both triads' errors."""

    gyro: SensorErrors
    accel: SensorErrors


class _RandomWalk:
    """Random walk with PSD ``q`` in consecutive chunks: ``x_0 = x0``, ``x_k = x_{k-1} + s_k``,
    ``s_k ~ N(0, q dt)``; one (m, 3) draw per chunk (m - 1 for the first), so the sequence does
    not depend on the chunk sizes."""

    def __init__(self, q: float, dt: float, rng: np.random.Generator, x0=None):
        self.sd = math.sqrt(q * dt)
        self.rng = rng
        self.x0 = np.zeros(3) if x0 is None else np.asarray(x0, float)
        self.last: np.ndarray | None = None

    def next(self, m: int) -> np.ndarray:
        x = np.empty((m, 3))
        if self.sd == 0:
            x[:] = self.x0
            return x
        if self.last is None:
            x[0] = self.x0
            self.rng.standard_normal(out=x[1:])
            x[1:] *= self.sd
        else:
            self.rng.standard_normal(out=x)
            x *= self.sd
            x[0] += self.last
        np.cumsum(x, axis=0, out=x)
        self.last = x[-1].copy()
        return x


class _GaussMarkov:
    """First-order Gauss-Markov in consecutive chunks: ``x_0 = x0``,
    ``x_k = a x_{k-1} + w_k``, ``a = exp(-dt/tau)``, ``Var w = sd^2 (1 - a^2)``; the filter
    state (``a`` times the last value) is carried to the next chunk."""

    def __init__(self, sd: float, tau: float, dt: float, rng: np.random.Generator, x0):
        self.sd = sd
        self.a = math.exp(-dt / tau)
        self.c = sd * math.sqrt(-math.expm1(-2 * dt / tau))  # sd sqrt(1 - a^2)
        self.rng = rng
        self.x0 = np.asarray(x0, float)
        self.last: np.ndarray | None = None

    def next(self, m: int) -> np.ndarray:
        if self.sd == 0:
            return np.zeros((m, 3))
        from scipy.signal import lfilter

        w = np.empty((m, 3))
        if self.last is None:
            w[0] = self.x0
            self.rng.standard_normal(out=w[1:])
            w[1:] *= self.c
            zi = np.zeros((1, 3))
        else:
            self.rng.standard_normal(out=w)
            w *= self.c
            zi = self.a * self.last[None, :]
        x, _ = lfilter([1.0], [1.0, -self.a], w, axis=0, zi=zi)
        self.last = x[-1].copy()
        return x


_NO_NOISE = np.zeros((0, 3))


@njit(cache=True)
def _measure(x, A, const, rw, gm, dt, w, white, out):
    """``out = x A^T + (const + rw + gm) dt + white w`` row by row (``w`` empty: no noise);
    one pass, and a row's value does not depend on how the record is chunked."""
    noise = w.shape[0] > 0
    for k in range(x.shape[0]):
        for i in range(3):
            v = x[k, 0] * A[i, 0] + x[k, 1] * A[i, 1] + x[k, 2] * A[i, 2]
            v += (const[i] + rw[k, i] + gm[k, i]) * dt
            if noise:
                v += w[k, i] * white
            out[k, i] = v


class _Measure:
    """Measured increments from exact ones, chunk after chunk, writing into ``out``:
    ``x A^T + b dt`` plus white noise, then quantisation of the running sum, whose
    unquantised value and last quantised value are carried between chunks so the output is
    the difference of the quantised running sum however the record is chunked."""

    def __init__(self, err: SensorErrors, spec: SensorSpec, dt: float, rng: np.random.Generator):
        self.A = np.diag(1.0 + err.scale) + err.misalign
        self.const = err.bias_const
        self.dt = dt
        self.white = spec.white * math.sqrt(dt)
        self.quantum = spec.quantum
        self.rng = rng
        self.sum = np.zeros(3)  # running sum of the unquantised increments
        self.q_last = np.zeros(3)  # its quantised value at the last sample

    def __call__(self, x: np.ndarray, rw: np.ndarray, gm: np.ndarray, out: np.ndarray) -> None:
        w = self.rng.standard_normal(out.shape) if self.white > 0 else _NO_NOISE
        _measure(x, self.A, self.const, rw, gm, self.dt, w, self.white, out)
        if self.quantum > 0:
            out[0] += self.sum
            s = np.cumsum(out, axis=0)
            self.sum = s[-1].copy()
            s /= self.quantum
            np.round(s, out=s)
            s *= self.quantum
            np.subtract(s[1:], s[:-1], out=out[1:])
            out[0] = s[0] - self.q_last
            self.q_last = s[-1].copy()


def _streams(rng: np.random.Generator) -> list[np.random.Generator]:
    """A triad's independent child generators: constants (turn-on bias, scale, misalignment,
    Gauss-Markov start, always all drawn in that order), random-walk steps, Gauss-Markov
    driving noise, white noise."""
    return rng.spawn(4)


def _constants(spec: SensorSpec, rng: np.random.Generator):
    """Turn-on bias (3,), scale (3,), misalignment (3, 3) and the Gauss-Markov start (3,)."""
    const = rng.standard_normal(3) * spec.bias_sd
    scale = rng.standard_normal(3) * spec.scale_sd
    M = rng.standard_normal((3, 3)) * spec.misalign_sd
    np.fill_diagonal(M, 0.0)
    gm0 = rng.standard_normal(3) * spec.gm_sd
    return const, scale, M, gm0


def random_walk(n: int, q: float, dt: float, rng: np.random.Generator, x0=None) -> np.ndarray:
    """Random walk (n, 3) with PSD ``q`` (variance ``q dt`` per step), starting at ``x0``
    (zero by default); draws ``n - 1`` steps from ``rng`` (none if ``q`` is zero)."""
    return _RandomWalk(q, dt, rng, x0).next(n) if n else np.zeros((0, 3))


def gauss_markov(n: int, sd: float, tau: float, dt: float, rng: np.random.Generator,
                 x0=None) -> np.ndarray:
    """First-order Gauss-Markov (n, 3), exact discretisation, starting at ``x0`` or, by
    default, in its stationary distribution (drawn first from ``rng``, then the ``n - 1``
    driving-noise steps)."""
    if sd == 0:
        return np.zeros((n, 3))
    if x0 is None:
        x0 = rng.standard_normal(3) * sd
    return _GaussMarkov(sd, tau, dt, rng, x0).next(n) if n else np.zeros((0, 3))


def draw_errors(spec: SensorSpec, n: int, dt: float, rng: np.random.Generator) -> SensorErrors:
    """Draw one realisation of a triad's bias processes (n, 3), scale factor and misalignment.

    Uses the first three of the triad's child streams (:func:`_streams` of ``rng``): the
    same errors :func:`simulate` draws for a triad generator ``rng``.
    """
    r_const, r_rw, r_gm, _ = _streams(rng)
    const, scale, M, gm0 = _constants(spec, r_const)
    rw = random_walk(n, spec.rw**2, dt, r_rw)
    gm = gauss_markov(n, spec.gm_sd, spec.gm_tau, dt, r_gm, x0=gm0)
    return SensorErrors(const, rw, gm, scale, M)


def corrupt(increments: np.ndarray, err: SensorErrors, spec: SensorSpec, dt: float,
            rng: np.random.Generator, chunk: int = CHUNK) -> np.ndarray:
    """Measured increments (n, 3) from exact ones: scale, misalignment, bias, noise, LSB.

    ``err`` must hold every interval (``rows`` None); the white noise is drawn from ``rng``.
    """
    if err.rows is not None:
        raise ValueError("`corrupt` needs the errors at every interval (`rows` None)")
    x = np.asarray(increments, float)
    out = np.empty(x.shape)
    measure = _Measure(err, spec, dt, rng)
    for s in range(0, len(x), chunk):
        e = min(s + chunk, len(x))
        measure(x[s:e], err.bias_rw[s:e], err.bias_gm[s:e], out[s:e])
    return out


def _check_keep(keep, n: int) -> np.ndarray | None:
    if keep is None:
        return None
    k = np.asarray(keep)
    if k.ndim != 1 or not (np.issubdtype(k.dtype, np.integer) or k.size == 0):
        raise ValueError("`keep` must be a 1-D array of interval indices")
    k = k.astype(np.intp)  # a copy, shared read-only by both triads' `rows`
    if k.size and (k[0] < 0 or k[-1] >= n or np.any(np.diff(k) <= 0)):
        raise ValueError(f"`keep` must be sorted unique interval indices in [0, {n})")
    k.flags.writeable = False
    return k


def _simulate_triad(x: np.ndarray, spec: SensorSpec, dt: float, rng: np.random.Generator,
                    keep: np.ndarray | None, chunk: int) -> tuple[np.ndarray, SensorErrors]:
    n = len(x)
    r_const, r_rw, r_gm, r_white = _streams(rng)
    const, scale, M, gm0 = _constants(spec, r_const)
    rows = n if keep is None else len(keep)
    err = SensorErrors(const, np.zeros((rows, 3)), np.zeros((rows, 3)), scale, M, keep)
    rw_proc = _RandomWalk(spec.rw**2, dt, r_rw)
    gm_proc = _GaussMarkov(spec.gm_sd, spec.gm_tau, dt, r_gm, gm0)
    measure = _Measure(err, spec, dt, r_white)
    out = np.empty((n, 3))
    for s in range(0, n, chunk):
        e = min(s + chunk, n)
        rw, gm = rw_proc.next(e - s), gm_proc.next(e - s)
        if keep is None:
            err.bias_rw[s:e], err.bias_gm[s:e] = rw, gm
        else:
            i0, i1 = np.searchsorted(keep, [s, e])
            err.bias_rw[i0:i1], err.bias_gm[i0:i1] = rw[keep[i0:i1] - s], gm[keep[i0:i1] - s]
        measure(x[s:e], rw, gm, out[s:e])
    return out, err


def simulate(dtheta, dv, spec: ImuSpec, dt: float, rng: np.random.Generator, keep=None,
             chunk: int = CHUNK) -> tuple[np.ndarray, np.ndarray, ImuErrors]:
    """Measured increments and the true errors for exact increments (n, 3) each.

    Parameters
    ----------
    dtheta, dv : (n, 3) exact angular and velocity increments.
    spec : the IMU's error spec; dt : the IMU interval in s.
    rng : the generator; two children are spawned from it, for the gyro and the
        accelerometer, so that switching one triad's process on or off leaves the other's
        draws unchanged. Each triad's child is split in turn (:func:`_streams`) into
        streams for the constants, the random-walk steps, the Gauss-Markov driving noise
        and the white noise, each drawn chunk after chunk, so a process switched on or off
        leaves the others' draws unchanged too.
    keep : None (keep the bias processes at every interval) or sorted unique interval
        indices (r,) in [0, n): the returned ``bias_rw`` and ``bias_gm`` are then (r, 3),
        their values at those intervals, and ``rows`` is ``keep``.
    chunk : intervals generated at a time; the memory beyond the outputs and the kept errors
        is a few (chunk, 3) arrays. The result does not depend on it (bit for bit).

    Returns
    -------
    dtheta_meas, dv_meas : (n, 3) ndarray
    errors : ImuErrors
    """
    dtheta, dv = np.asarray(dtheta, float), np.asarray(dv, float)
    if dtheta.ndim != 2 or dtheta.shape[1] != 3 or dv.shape != dtheta.shape:
        raise ValueError(f"`dtheta` and `dv` must both be (n, 3), got {dtheta.shape} and {dv.shape}")
    if not dt > 0:
        raise ValueError(f"`dt` must be positive, got {dt}")
    chunk = int(chunk)
    if chunk < 1:
        raise ValueError(f"`chunk` must be a positive integer, got {chunk}")
    keep = _check_keep(keep, len(dtheta))
    rg, ra = rng.spawn(2)
    dtheta_meas, eg = _simulate_triad(dtheta, spec.gyro, dt, rg, keep, chunk)
    dv_meas, ea = _simulate_triad(dv, spec.accel, dt, ra, keep, chunk)
    return dtheta_meas, dv_meas, ImuErrors(eg, ea)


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
