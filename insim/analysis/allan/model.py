"""The noise model's Allan variance and the covariance of its overlapping estimates.

**Noise model** (IEEE Std 952-1997 [1]_, Annex C; El-Sheimy et al. [4]_, Table 1), the terms
of :mod:`insim.simulation.imu`::

    AVAR(T) = N^2/T  +  K^2 T/3  +  (q_c tau^2/T) [1 - tau/(2T) (3 - 4 e^{-T/tau} + e^{-2T/tau})]

with ``N`` the white-noise density (angle / velocity random walk), ``K`` the rate random
walk, and a first-order Gauss-Markov bias of sd ``sigma`` and correlation time ``tau``,
``q_c = 2 sigma^2/tau`` (the Gauss-Markov line is IEEE 952's "exponentially correlated
(Markov) noise"). It follows from the phase structure function of the integrated process,
whose rate has the autocorrelation ``sigma^2 e^{-|s|/tau}`` (Brown and Hwang [8]_; Groves
[5]_, sec. 4.4, for the IMU error processes): ``D(s) = E[(x(t+s) - x(t))^2] = 2 sigma^2
tau^2 (s/tau - 1 + e^{-s/tau})`` and ``AVAR = (4 D(T) - D(2T)) / (2 T^2)`` (the variance of
``x(t+2T) - 2 x(t+T) + x(t)`` over ``2 T^2``), which is the line above; it tends to ``q_c
T/3`` (a random walk) for ``T << tau`` and to ``2 sigma^2 tau/T`` (white noise) for ``T >>
tau``, and :func:`avar_terms` agrees with :func:`insim.simulation.imu.allan_variance_model`
(checked in the tests). The model is linear in ``(N^2, K^2, sigma^2)`` for a given ``tau``.

**Covariance of the estimates.** For Gaussian noise the covariance of two overlapping
Allan-variance estimates is exact in terms of the model (Isserlis: ``Cov(d^2, d'^2) = 2
Cov(d, d')^2`` for the second differences ``d``), computed by :func:`avar_covariance` from
the phase's generalised covariance (``-N^2|s|/2``, ``K^2|s|^3/12`` and ``-D(s)/2`` for the
three terms, :func:`_phase_gcov`). The edf of each estimate is ``2 AVAR^2 / Var`` (Riley
[2]_, sec. 5.3); the Allan curve's confidence band and Greenhall's edf, with which it is
compared, are in :mod:`~insim.analysis.allan.curve`.

References
----------
Numbered as in :mod:`insim.analysis.allan`.

.. [1] IEEE Std 952-1997, "IEEE Standard Specification Format Guide and Test Procedure for
       Single-Axis Interferometric Fiber Optic Gyros", Annex C (Allan variance method).
.. [2] W. J. Riley, "Handbook of Frequency Stability Analysis", NIST SP 1065 (2008),
       sec. 5.3 (edf).
.. [4] N. El-Sheimy, H. Hou, X. Niu, "Analysis and modeling of inertial sensors using Allan
       variance", IEEE T-IM 57(1), 2008, Table 1.
.. [5] P. D. Groves, *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
       Systems*, 2nd ed. (2013), sec. 4.4.
.. [8] R. G. Brown, P. Y. C. Hwang, *Introduction to Random Signals and Applied Kalman
       Filtering*, 4th ed. (2012): the first-order Gauss-Markov process.
"""

from __future__ import annotations

import numpy as np


def _gm_shape(T, tau):
    """``AVAR_gm / sigma^2 = (2 tau/T) [1 - tau/(2T)(3 - 4 e^{-x} + e^{-2x})]``, ``x = T/tau``;
    by its series ``2x/3 - x^2/2 + 7x^3/30 - x^4/12 + 31x^5/1260`` below ``x = 0.01``, where
    the closed form cancels."""
    x = np.asarray(T, float) / tau
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        u = -np.expm1(-x)                               # 1 - e^{-x}
        closed = (2.0 / x) * (1.0 - u * (2.0 + u) / (2.0 * x))  # 3 - 4e^-x + e^-2x = u (2 + u)
    series = x * (2 / 3 - x * (1 / 2 - x * (7 / 30 - x * (1 / 12 - x * 31 / 1260))))
    return np.where(x < 1e-2, series, closed)


def avar_terms(T, white: float, rw: float, gm_sd: float = 0.0, gm_tau: float = 3600.0) -> dict:
    """Allan variance of each noise term at cluster times ``T`` (s): ``white`` ``N^2/T``,
    ``rw`` ``K^2 T/3`` and ``gm`` (first-order Gauss-Markov, see the module docstring)."""
    T = np.asarray(T, float)
    return {"white": white**2 / T, "rw": rw**2 * T / 3.0,
            "gm": gm_sd**2 * _gm_shape(T, gm_tau) if gm_sd > 0 else np.zeros_like(T)}


def avar_model(T, white: float, rw: float, gm_sd: float = 0.0, gm_tau: float = 3600.0) -> np.ndarray:
    """Total model Allan variance at ``T`` (the sum of :func:`avar_terms`)."""
    return sum(avar_terms(T, white, rw, gm_sd, gm_tau).values())


def _phase_gcov(s, white: float, rw: float, gm_sd: float, gm_tau: float) -> np.ndarray:
    """Generalised covariance of the phase (the integrated rate) at lags ``s`` (s): valid for
    combinations whose coefficients annihilate constants and lines, as second differences
    do. White rate ``-N^2 |s|/2``, random-walk rate ``K^2 |s|^3/12``, Gauss-Markov rate
    ``-sigma^2 tau^2 (|s|/tau - 1 + e^{-|s|/tau})`` (= ``-D(s)/2``)."""
    a = np.abs(s)
    out = a * (-0.5 * white**2 + rw**2 * a * a / 12.0)
    if gm_sd > 0:
        x = a / gm_tau
        out -= gm_sd**2 * gm_tau**2 * (x + np.expm1(-x))
    return out


_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_SHORT = 48
_GEOMETRIC = np.concatenate([4.0 ** np.arange(-2, 4), -(4.0 ** np.arange(-2, 4))])


def _lag_sum_nodes(points, lo, hi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nodes and weights for the sums ``sum_{l=lo_j}^{hi_j} f_j(l)`` of functions smooth
    between the (rounded) ``points[j]`` (P, K): every integer of a piece up to
    :data:`_SHORT` long, else 8-point Gauss-Legendre on ``[u - 1/2, v - 1/2]`` (the
    midpoint-rule image of the sum over ``u..v-1``). Returns ``(x, w, owner)``, ``owner``
    the row ``j`` of each node."""
    lo, hi = np.asarray(lo, float)[:, None], np.asarray(hi, float)[:, None]
    p = np.clip(np.round(np.asarray(points, float)), lo, hi + 1)
    p = np.sort(np.concatenate([lo, hi + 1, p], axis=1), axis=1)
    u, v = p[:, :-1].ravel(), p[:, 1:].ravel()
    row = np.repeat(np.arange(len(p)), p.shape[1] - 1)
    length = (v - u).astype(np.int64)
    short = (length > 0) & (length <= _SHORT)
    long_ = length > _SHORT
    ls = length[short]
    starts = np.concatenate([[0], np.cumsum(ls)[:-1]])
    ints = np.repeat(u[short] - starts, ls) + np.arange(int(ls.sum()))
    a, b = u[long_] - 0.5, v[long_] - 0.5
    half, mid = (b - a) / 2.0, (b + a) / 2.0
    x = np.concatenate([ints, (mid[:, None] + half[:, None] * _GL_X).ravel()])
    w = np.concatenate([np.ones(len(ints)), (half[:, None] * _GL_W).ravel()])
    owner = np.concatenate([np.repeat(row[short], ls), np.repeat(row[long_], len(_GL_X))])
    return x, w, owner


_SECOND_DIFFERENCE = np.array([1.0, -2.0, 1.0])


def avar_covariance_basis(m, n_phase: int, dt: float, gm_tau: float = 3600.0,
                          diagonal: bool = False) -> np.ndarray:
    """The covariance of overlapping Allan-variance estimates, term by term: ``B`` (3, 3, k,
    k) such that ``Cov = sum_pq c_p c_q B[p, q]`` for the coefficients ``c = (N^2, K^2,
    sigma^2)`` of white noise, rate random walk and a Gauss-Markov term of time ``gm_tau``
    (Gaussian noise; cluster sizes ``m`` (k,), ``n_phase`` phase samples spaced ``dt``).

    The estimate at ``m`` is ``sum_n d_n^2 / (2 m^2 dt^2 M)``, ``d_n = x_{n+2m} - 2 x_{n+m}
    + x_n``, ``M = n_phase - 2m``; so ``Cov = 2 sum_l c(l) C(l)^2 / (4 m_a^2 m_b^2 dt^4 M_a
    M_b)`` with ``C(l) = Cov(d_n(m_a), d_{n+l}(m_b))`` (nine terms of :func:`_phase_gcov`,
    linear in the coefficients, hence the quadratic form) and ``c(l)`` the number of pairs
    at lag ``l``. ``C`` vanishes outside the overlap of the two stencils but for the
    Gauss-Markov tails (``e^{-|l| dt/tau}``, cut at 64 ``tau``); the sum is evaluated by
    :func:`_lag_sum_nodes` between the kinks, all pairs in one vectorised pass.
    ``diagonal``: only the variances, ``B`` (3, 3, k).
    """
    m = np.asarray(m, np.int64)
    k = len(m)
    ts = gm_tau / dt
    pairs = [(a, a) for a in range(k)] if diagonal else [(a, b) for a in range(k) for b in range(a, k)]
    ia = np.array([a for a, _ in pairs], np.int64)
    ib = np.array([b for _, b in pairs], np.int64)
    ma_, mb_ = m[ia].astype(float), m[ib].astype(float)
    Ma, Mb = n_phase - 2 * ma_, n_phase - 2 * mb_
    steps = np.array([0.0, 1.0, 2.0])
    kinks = (ma_[:, None, None] * steps[None, :, None]
             - mb_[:, None, None] * steps[None, None, :]).reshape(-1, 9)  # where a lag changes sign
    refine = (kinks[:, :, None] + ts * _GEOMETRIC[None, None, :]).reshape(len(pairs), -1)
    points = np.concatenate([kinks, np.zeros((len(pairs), 1)), (Mb - Ma)[:, None], refine], axis=1)
    lo = np.maximum(-(Ma - 1), np.floor(-2.0 * mb_ - 64 * ts))
    hi = np.minimum(Mb - 1, np.ceil(2.0 * ma_ + 64 * ts))
    x, w, own = _lag_sum_nodes(points, lo, hi)
    pa, pb = ma_[own], mb_[own]
    # Outside the overlap (all nine lags of one sign) the second differences annihilate the
    # polynomial parts exactly: white and random walk give 0 there, and the Gauss-Markov term
    # -tau^2 sum c_i c_j e^{-|s|/tau} factorises into -tau^2 e^{-gap/tau} (1 - e^{-m_a dt/tau})^2
    # (1 - e^{-m_b dt/tau})^2, gap = the distance between the stencils (evaluating the nine
    # terms would cancel to rounding when tau is long).
    inside = (x > -2 * pb) & (x < 2 * pa)
    r = dt / gm_tau
    xi, pai, pbi = x[inside] * r, pa[inside] * r, pb[inside] * r
    Ci = np.zeros((3, len(xi)))
    for i in range(3):
        for j in range(3):
            coef = _SECOND_DIFFERENCE[i] * _SECOND_DIFFERENCE[j]
            a = np.abs(xi + j * pbi - i * pai)  # |s| / tau
            Ci[0] -= a * (0.5 * coef * gm_tau)
            Ci[1] += a**3 * (coef * gm_tau**3 / 12.0)
            Ci[2] -= (a + np.expm1(-a)) * (coef * gm_tau**2)  # a - 1 + e^{-a}, no cancellation
    C = np.zeros((3, len(x)))
    C[:, inside] = Ci
    out_ = ~inside
    xo, pao, pbo = x[out_], pa[out_], pb[out_]
    gap = np.where(xo >= 2 * pao, xo - 2 * pao, -2 * pbo - xo) * r
    C[2, out_] = -(gm_tau**2) * np.exp(-gap) * (np.expm1(-pao * r) * np.expm1(-pbo * r)) ** 2
    Ma, Mb = n_phase - 2 * pa, n_phase - 2 * pb
    c = np.clip(np.minimum(Ma, Mb - x) - np.maximum(0.0, -x), 0.0, None)
    norm = 2.0 / (4.0 * ma_**2 * mb_**2 * dt**4 * (n_phase - 2 * ma_) * (n_phase - 2 * mb_))
    out = np.empty((3, 3, k) if diagonal else (3, 3, k, k))
    for p in range(3):
        for q in range(p, 3):
            v = norm * np.bincount(own, weights=w * c * C[p] * C[q], minlength=len(pairs))
            if diagonal:
                out[p, q] = out[q, p] = v
            else:
                full = np.empty((k, k))
                full[ia, ib] = v
                full[ib, ia] = v
                out[p, q] = out[q, p] = full
    return out


def avar_covariance(m, n_phase: int, dt: float, white: float, rw: float, gm_sd: float = 0.0,
                    gm_tau: float = 3600.0, diagonal: bool = False) -> np.ndarray:
    """Covariance (k, k) (``diagonal``: the variances (k,)) of overlapping Allan-variance
    estimates at cluster sizes ``m`` for Gaussian noise of the model
    (:func:`avar_covariance_basis` combined with the coefficients)."""
    B = avar_covariance_basis(m, n_phase, dt, gm_tau, diagonal)
    c = np.array([white**2, rw**2, gm_sd**2])
    return np.einsum("p,q,pq...->...", c, c, B)
