"""IMU noise parameters from a static record: overlapping Allan variance and its fit.

From a record of increments taken at rest (``dtheta`` rad, ``dv`` m/s at ``fs`` Hz, the IMU
table of :mod:`insim.formats.logs`), per axis of the gyro and accelerometer triads:

1. **Allan variance.** The overlapping Allan deviation [2]_ (eq. 11) by
   :func:`allantools.oadev` at about :data:`TAUS_PER_DECADE` cluster times per decade, from
   ``T = 1/fs`` to :data:`MAX_TAU_FRACTION` of the record. The data given to it are the
   rates ``increments * fs`` as ``data_type="freq"``: an increment is the integral of the
   rate over one interval, so ``increments * fs`` is exactly the interval-averaged rate that
   the Allan variance is defined on (the "fractional frequency" ``y_k`` of [2]_, eq. 1), and
   allantools integrates it back to ``x_k = sum(increments)``, the sampled angle (velocity)
   itself, the "phase" of eq. 11. (Passing the increments as ``"phase"`` would be wrong: they
   are the first differences of the phase, not the phase.) Before that the per-axis mean is
   taken off: a constant rate (earth rate, gravity, a turn-on bias, a scale factor or
   misalignment times them) is a linear phase, which the second difference in the Allan
   variance removes exactly; taking it off first only keeps the cumulative sum small.
2. **Noise model** (IEEE Std 952-1997 [1]_, Annex C; El-Sheimy et al. [4]_, Table 1), the
   terms of :mod:`insim.simulation.imu`::

       AVAR(T) = N^2/T  +  K^2 T/3  +  (q_c tau^2/T) [1 - tau/(2T) (3 - 4 e^{-T/tau} + e^{-2T/tau})]

   with ``N`` the white-noise density (angle / velocity random walk), ``K`` the rate random
   walk, and a first-order Gauss-Markov bias of sd ``sigma`` and correlation time ``tau``,
   ``q_c = 2 sigma^2/tau`` (the Gauss-Markov line is IEEE 952's "exponentially correlated
   (Markov) noise"). It follows from the phase structure function of the integrated
   process, whose rate has the autocorrelation ``sigma^2 e^{-|s|/tau}`` (Brown and Hwang
   [8]_; Groves [5]_, sec. 4.4, for the IMU error processes): ``D(s) = E[(x(t+s) -
   x(t))^2] = 2 sigma^2 tau^2 (s/tau - 1 + e^{-s/tau})`` and ``AVAR = (4 D(T) - D(2T)) /
   (2 T^2)`` (the variance of ``x(t+2T) - 2 x(t+T) + x(t)`` over ``2 T^2``), which is the line above;
   it tends to ``q_c T/3`` (a random walk) for ``T << tau`` and to ``2 sigma^2 tau/T`` (white
   noise) for ``T >> tau``, and :func:`avar_terms` agrees with
   :func:`insim.simulation.imu.allan_variance_model` (checked in the tests). The model is
   linear in ``(N^2, K^2, sigma^2)`` for a given ``tau``.
3. **Equivalent degrees of freedom and the confidence band.** For Gaussian noise the
   covariance of two overlapping Allan-variance estimates is exact in terms of the model
   (Isserlis: ``Cov(d^2, d'^2) = 2 Cov(d, d')^2`` for the second differences ``d``), computed
   by :func:`avar_covariance` from the phase's generalised covariance (``-N^2|s|/2``,
   ``K^2|s|^3/12`` and ``-D(s)/2`` for the three terms). The edf of each estimate is
   ``2 AVAR^2 / Var`` (Riley [2]_, sec. 5.3) and the confidence band of the Allan deviation is
   the chi-square interval of [2]_, eq. 45, by :func:`allantools.confidence_interval`. For
   pure power-law noise this edf agrees with Greenhall's (:func:`allantools.edf_greenhall`,
   [3]_) within a few per cent for ``T >= 2/fs`` (the tests check it), and it also holds for
   the Gauss-Markov term and for mixtures, which have no single power-law type. Before the
   fit, and for the fit's first weights, Greenhall's edf is used with the noise type read
   from the local slope of the measured curve.
4. **Fit.** Weighted non-linear least squares on the Allan variance, weights ``1/Var`` =
   ``edf / (2 AVAR^2)``, iteratively reweighted with the model's own values (the
   quasi-likelihood estimating equations, unbiased because the estimates are), all
   coefficients ``>= 0`` (NNLS for ``(N^2, K^2, sigma^2)``, profiled over ``log tau`` in
   :data:`GM_TAU_RANGE` of the cluster times: a Gauss-Markov time outside that range looks
   like white noise or a random walk and is not identifiable). The Gauss-Markov term is
   kept only if its time is inside the range, not on its edge (there it is the term it
   mimics), and the term is resolved from 0 (its interval, step 5, does not reach 0);
   otherwise the axis is refitted with white noise and random walk alone. Without that
   selection a spurious weak term, found in about half of the records of an IMU that has
   none, takes some of the white noise's power and biases the other terms.
5. **Intervals** (95 %). The linearised estimator ``theta_hat - theta = L (AVAR_hat -
   AVAR)``, ``L = (J' W J)^-1 J' W`` from the Jacobian of the weighted fit, with the full
   model covariance ``S`` of the Allan-variance estimates (the *sandwich* ``L S L'``):
   neighbouring cluster times share most of their data and are strongly correlated (0.53
   between octaves for white noise, 0.89 for a random walk, about 0.8 between neighbours at
   six per decade), so treating them as independent would make the intervals several times
   too narrow. Because ``S`` is a
   quadratic form in the coefficients ``c = (N^2, K^2, sigma^2)``, the variance of each
   estimate is a quadratic ``a + b c_p + g c_p^2`` in its own coefficient, and the interval
   inverts the test of each candidate ``c_p`` with the variance *at that candidate*
   (:func:`inverted_interval`): a normal test, as Wilson's interval for a proportion, which
   decides whether the term is resolved from 0 (if not, the interval reaches down to 0),
   and for a resolved term Satterthwaite's scaled chi-square of mean ``c_p`` and variance
   ``Var(c_p)``, as for the Allan deviation itself. A plug-in ``c_hat +- 1.96 sd(c_hat)``
   would be too short whenever the estimate happens to be low (it covered a rate random
   walk 75-80 % of the time in our Monte Carlo runs). The sds' intervals are the square
   roots. ``tau`` gets a normal interval on ``log tau``. Without a Gauss-Markov term (none
   found, or dropped in step 4) the white-noise and random-walk intervals are those of the
   two-term fit, ``sigma``'s (from 0) is that of a Gauss-Markov term at the middle of the
   range of ``tau``, and ``tau`` is not identified (NaN interval); when the four-parameter
   fit is ill-conditioned ``tau`` is not identified either and every interval is the one at
   the estimated ``tau``. The nuisance coefficients are held at their estimates.

Not identifiable from a static log: the turn-on bias (a random constant, one value per
switch-on, removed with the mean and invisible to the Allan variance anyway: a constant's
second difference is zero), scale factors and misalignments (they multiply constant true
inputs, so they only add constants too), and anything that needs motion. They are written
as comments in the preset (:func:`preset_yaml`) or copied from a given base preset. The
rest check (:func:`check_static`) refuses turns, shakes and records without gravity; a
motion at constant velocity in a straight line looks like rest to an IMU and cannot be
refused from the increments alone.

References
----------
.. [1] IEEE Std 952-1997, "IEEE Standard Specification Format Guide and Test Procedure for
       Single-Axis Interferometric Fiber Optic Gyros", Annex C (Allan variance method).
.. [2] W. J. Riley, "Handbook of Frequency Stability Analysis", NIST SP 1065 (2008):
       eq. 1 (fractional frequency), eq. 11 (overlapping Allan variance), sec. 5.3 and
       eq. 45 (edf and chi-square confidence intervals).
.. [3] C. A. Greenhall, W. J. Riley, "Uncertainty of stability variances based on finite
       differences", Proc. 35th PTTI (2003).
.. [4] N. El-Sheimy, H. Hou, X. Niu, "Analysis and modeling of inertial sensors using Allan
       variance", IEEE T-IM 57(1), 2008, Table 1.
.. [5] P. D. Groves, *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
       Systems*, 2nd ed. (2013), secs. 4.4 and 14.2.
.. [6] E. B. Wilson, "Probable inference, the law of succession, and statistical
       inference", J. American Statistical Association 22(158), 1927 (the inverted test).
.. [7] F. E. Satterthwaite, "An approximate distribution of estimates of variance
       components", Biometrics Bulletin 2(6), 1946.
.. [8] R. G. Brown, P. Y. C. Hwang, *Introduction to Random Signals and Applied Kalman
       Filtering*, 4th ed. (2012): the first-order Gauss-Markov process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from scipy import optimize, stats

from ..base import units
from ..base.sensors import DATASHEET_KEYS, ImuSpec
from ..formats import logs
from ..simulation import imu as imu_sim
from ..simulation.trajectory import Motion, exact_imu

AXES = ("x", "y", "z")
KINDS = ("gyro", "accel")
TERMS = ("white", "rw", "gm_sd", "gm_tau")
"""The fitted :class:`~insim.base.sensors.SensorSpec` fields, in the order of the tables."""
LEVEL = 0.95
"""Confidence level of every interval."""
TAUS_PER_DECADE = 6
MAX_TAU_FRACTION = 0.2
"""Longest cluster time as a fraction of the record (Stable32's stop ratio for the
overlapping Allan deviation is 1/4; one fifth keeps at least 3 edf at the longest time)."""
MIN_SAMPLES = 2000
"""Shortest record (samples) the fit accepts: three decades of cluster times."""
GM_TAU_RANGE = (5.0, 0.2)
"""The Gauss-Markov time is searched in ``[5 T_min, T_max / 5]`` of the cluster times: a
shorter one looks like white noise over the whole curve (``2 sigma^2 tau / T``), a longer one
like a rate random walk (``2 sigma^2 T / (3 tau)``), and neither could be told apart."""
STATIC_WINDOW_S = 1.0
"""Averaging window of the rest check (:func:`check_static`)."""
STATIC_MAX_RATE = 1.0 * units.DEG
"""Largest departure (rad/s) of a 1-s average gyro rate from the record's mean at rest."""
STATIC_MAX_ACCEL = 0.5
"""Largest departure (m/s^2) of a 1-s average specific force from the record's mean at rest."""
STATIC_GRAVITY = (9.0, 10.6)
"""Range (m/s^2) of the mean specific force's magnitude at rest: gravity (9.78-9.83 m/s^2)
plus an accelerometer bias of up to about 0.08 g."""

PRESET_DIR = Path(__file__).resolve().parents[1] / "conf" / "imu"
"""insim's IMU presets (``conf/imu/*.yaml``)."""

_DISPLAY = {"gyro": (units.DEG_PER_H, "deg/h"), "accel": (units.MICRO_G, "micro-g")}
"""Unit of the Allan deviation in figures and tables, per triad."""


def _allantools():
    try:
        import allantools
    except ImportError:  # pragma: no cover - depends on the installation
        raise ImportError("the Allan fit needs allantools: pip install allantools") from None
    return allantools


# --- the noise model ----------------------------------------------------------------------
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


def alpha_from_slope(slope) -> np.ndarray:
    """Power-law noise type ``alpha`` (``S_y ~ f^alpha``) of a local Allan-variance slope
    ``mu = dlog AVAR / dlog T``: ``mu = -alpha - 1`` ([2]_, Table 4), rounded and kept in
    [-2, 1], the range where Greenhall's edf applies to the Allan variance."""
    return np.clip(np.round(-np.asarray(slope, float) - 1.0), -2, 1).astype(int)


def greenhall_edf(m, n_phase: int, alpha) -> np.ndarray:
    """Greenhall's edf [3]_ of the overlapping Allan variance (:func:`allantools.edf_greenhall`)
    at cluster sizes ``m`` for noise types ``alpha`` (per cluster size)."""
    at = _allantools()
    alpha = np.broadcast_to(np.asarray(alpha, int), np.shape(m))
    return np.array([float(at.edf_greenhall(int(al), 2, int(mi), int(n_phase), overlapping=True))
                     for mi, al in zip(m, alpha, strict=True)])


# --- the Allan curve ----------------------------------------------------------------------
def cluster_sizes(n: int, per_decade: int = TAUS_PER_DECADE,
                  max_fraction: float = MAX_TAU_FRACTION) -> np.ndarray:
    """Cluster sizes (samples) ``1 .. max_fraction n``, about ``per_decade`` per decade."""
    top = max(int(max_fraction * n), 1)
    k = np.arange(0, int(math.floor(per_decade * math.log10(top))) + 1)
    return np.unique(np.round(10.0 ** (k / per_decade)).astype(np.int64))


@dataclass
class AllanCurve:
    """Overlapping Allan variance of a triad's three axes.

    ``tau`` (k,) s, ``m`` (k,) cluster sizes, ``avar`` (k, 3) in (rad/s)^2 or (m/s^2)^2,
    ``edf`` (k, 3) equivalent degrees of freedom of each estimate, ``n`` increments at
    ``fs`` Hz (``n + 1`` phase samples).
    """

    kind: str
    fs: float
    n: int
    m: np.ndarray
    tau: np.ndarray
    avar: np.ndarray
    edf: np.ndarray

    @property
    def adev(self) -> np.ndarray:
        return np.sqrt(self.avar)

    def band(self, level: float = LEVEL) -> tuple[np.ndarray, np.ndarray]:
        """Chi-square confidence band (lo, hi) of the Allan deviation ([2]_, eq. 45)."""
        at = _allantools()
        edf = np.maximum(self.edf, 1e-3)
        lo, hi = np.empty_like(self.avar), np.empty_like(self.avar)
        for idx in np.ndindex(self.avar.shape):
            dev = float(self.adev[idx])
            if not np.isfinite(edf[idx]) or dev == 0:  # no noise: the estimate is exact
                lo[idx] = hi[idx] = dev
            else:
                lo[idx], hi[idx] = at.confidence_interval(dev, float(edf[idx]), ci=level)
        return lo, hi


def allan_curve(increments, fs: float, kind: str, m=None) -> AllanCurve:
    """Overlapping Allan variance (per axis) of a triad's increments (n, 3) at ``fs`` Hz.

    allantools gets the rates ``(increments - mean) * fs`` as ``data_type="freq"`` (see the
    module docstring); ``m``: cluster sizes (default :func:`cluster_sizes`). The edf are
    Greenhall's with the noise type of the local measured slope (replaced by the model's in
    :func:`fit_curve`).
    """
    at = _allantools()
    x = np.asarray(increments, float)
    n = len(x)
    if m is None:
        m = cluster_sizes(n)
    else:
        m = np.unique(np.asarray(m, np.int64))
        if m.size < 4 or m[0] < 1 or 2 * m[-1] > n - 1:
            raise ValueError(f"cluster sizes must be at least 4 integers in [1, {(n - 1) // 2}] samples, "
                             f"got {m.size} from {m[0] if m.size else None} to {m[-1] if m.size else None}")
    tau = m / fs
    avar = np.empty((len(m), 3))
    for i in range(3):
        rate = (x[:, i] - x[:, i].mean()) * fs
        t_out, ad, _, _ = at.oadev(rate, rate=fs, data_type="freq", taus=tau)
        if len(t_out) != len(m) or not np.allclose(t_out, tau, rtol=1e-9):
            raise ValueError(f"allantools returned cluster times {t_out} for {tau}")
        avar[:, i] = np.asarray(ad) ** 2
    edf = np.empty_like(avar)
    for i in range(3):
        edf[:, i] = greenhall_edf(m, n + 1, alpha_from_slope(_slope(tau, avar[:, i])))
    return AllanCurve(kind, float(fs), n, m, tau, avar, edf)


def _slope(tau, avar) -> np.ndarray:
    """Local log-log slope of a curve (central differences, one-sided at the ends; zero
    where the curve is zero)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        y = np.log(np.where(avar > 0, avar, np.nan))
        s = np.gradient(y, np.log(tau)) if len(tau) > 1 else np.zeros(1)
    return np.nan_to_num(s, nan=0.0)


# --- the fit ------------------------------------------------------------------------------
@dataclass
class AxisFit:
    """The fitted noise of one axis (SI: rad, s, m).

    ``theta`` = ``(N^2, K^2, sigma^2, log tau)``; ``cov`` its (4, 4) covariance at the
    estimate (sandwich, module docstring; the ``log tau`` row and column NaN when ``tau`` is
    not identified, the rest then conditional on it); ``var_basis`` (3, 3, 3): the variance
    of the linearised estimate of coefficient ``p`` under coefficients ``c`` is
    ``sum_qr c_q c_r var_basis[p, q, r]`` (for the intervals, :func:`inverted_interval`);
    ``gm_identified``: a Gauss-Markov term resolved from 0 (its interval's lower end above
    0) with ``tau`` inside its search range and a well-conditioned fit.
    """

    theta: np.ndarray
    cov: np.ndarray
    var_basis: np.ndarray
    gm_identified: bool
    iterations: int = 0
    gm_merged: str = ""
    """Non-empty when a Gauss-Markov term was found and the axis refitted without it: its
    time and why (``long`` / ``short``: at that edge of the range of times; ``weak``: not
    resolved from 0)."""

    @property
    def white(self) -> float:
        return math.sqrt(self.theta[0])

    @property
    def rw(self) -> float:
        return math.sqrt(self.theta[1])

    @property
    def gm_sd(self) -> float:
        return math.sqrt(self.theta[2])

    @property
    def gm_tau(self) -> float:
        return math.exp(self.theta[3])

    def value(self, name: str) -> float:
        return float(getattr(self, name))

    def quadratic(self, p: int) -> np.ndarray:
        """``(a, b, g)``: the variance of coefficient ``p``'s estimate is ``a + b c + g c^2``
        when that coefficient is ``c`` and the others are their estimates."""
        return _quadratic(self.var_basis[p], self.theta[:3], p)

    def interval(self, name: str, level: float = LEVEL) -> tuple[float, float]:
        """Interval of ``white``, ``rw``, ``gm_sd`` (sd units) or ``gm_tau`` (s)."""
        i = TERMS.index(name)
        if name == "gm_tau":
            var = self.cov[3, 3]
            if not np.isfinite(var):
                return (math.nan, math.nan)
            half = stats.norm.ppf(0.5 + level / 2) * math.sqrt(max(var, 0.0))
            return (math.exp(self.theta[3] - half), math.exp(self.theta[3] + half))
        lo, hi = inverted_interval(float(self.theta[i]), self.quadratic(i), level)
        return (math.sqrt(lo), math.sqrt(hi))

    def avar(self, T) -> np.ndarray:
        return avar_model(T, self.white, self.rw, self.gm_sd, self.gm_tau)

    def terms(self, T) -> dict:
        return avar_terms(T, self.white, self.rw, self.gm_sd, self.gm_tau)


def _quadratic(V, c, p: int) -> np.ndarray:
    """Coefficients ``(a, b, g)`` of ``Var(c_p) = sum_qr c_q c_r V[q, r]`` as a polynomial in
    ``c_p``, the other ``c`` fixed."""
    others = [q for q in range(3) if q != p]
    g = V[p, p]
    b = 2.0 * sum(c[q] * V[p, q] for q in others)
    a = sum(c[q] * c[r] * V[q, r] for q in others for r in others)
    return np.array([a, b, g], float)


def inverted_interval(c_hat: float, quadratic, level: float = LEVEL) -> tuple[float, float]:
    """Interval of a variance-type coefficient ``c >= 0`` from its estimate ``c_hat``: the
    values of ``c`` that ``c_hat`` does not reject, with ``Var(c) = a + b c + g c^2``
    (``quadratic``) the variance the estimate would have *if* the coefficient were ``c``.

    First the normal test, ``(c_hat - c)^2 <= z^2 Var(c)`` (the construction of Wilson's
    interval for a proportion [6]_). When its lower end is above 0 the term is resolved and
    the estimate, a quadratic form dominated by the term's own noise, is taken as a scaled
    chi-square of mean ``c`` and ``nu(c) = 2 c^2 / Var(c)`` degrees of freedom
    (Satterthwaite [7]_; the form of the Allan-deviation band, [2]_ eq. 45): accepted are the
    ``c`` with ``chi2_nu(a/2) <= nu c_hat / c <= chi2_nu(1 - a/2)``, an interval skewed
    upwards. Otherwise the interval is ``[0, upper end of the normal test]`` (the term is not
    resolved from 0), whose upper end, when the normal test leaves it unbounded (even a
    large ``c`` would be estimated with more than ``1/z`` relative sd), is the chi-square
    one.
    """
    a, b, g = (float(v) for v in quadratic)
    z2 = stats.norm.ppf(0.5 + level / 2) ** 2
    if not (a + b * c_hat + g * c_hat**2 > 0):
        return (c_hat, c_hat)
    # normal test: f(c) = A c^2 + B c + C <= 0, and f(c_hat) = -z^2 Var(c_hat) < 0
    A, B, C = 1.0 - z2 * g, -(2.0 * c_hat + z2 * b), c_hat**2 - z2 * a
    if A > 0:  # two roots around c_hat
        hi = (-B + math.sqrt(max(B * B - 4.0 * A * C, 0.0))) / (2.0 * A)
        lo = 0.0 if C <= 0 else C / (A * hi)  # the smaller root as C / (A hi)
    else:
        hi = math.inf
        lo = 0.0 if C <= 0 else float(min(r.real for r in np.roots([A, B, C])
                                          if r.real > 0 and abs(r.imag) <= 1e-12 * abs(r)))
    if lo > 0:
        return _chi2_interval(c_hat, (a, b, g), level)
    if math.isinf(hi) and c_hat > 0:
        hi = _chi2_interval(c_hat, (a, b, g), level)[1]
    return (0.0, hi)


def _chi2_interval(c_hat: float, quadratic, level: float) -> tuple[float, float]:
    """The ``c`` accepted by the scaled chi-square test of :func:`inverted_interval`."""
    a, b, g = quadratic

    def position(log_c: float) -> float:  # P(estimate <= c_hat | c)
        c = math.exp(log_c)
        nu = 2.0 * c * c / max(a + b * c + g * c * c, 1e-300)
        return float(stats.chi2.cdf(nu * c_hat / c, nu))

    x0, span = math.log(c_hat), 60.0
    lo_p, hi_p = 0.5 - level / 2, 0.5 + level / 2
    lo = 0.0
    if position(x0) < hi_p < position(x0 - span):
        lo = math.exp(optimize.brentq(lambda x: position(x) - hi_p, x0 - span, x0, xtol=1e-10))
    hi = math.inf
    if position(x0 + span) < lo_p < position(x0):
        hi = math.exp(optimize.brentq(lambda x: position(x) - lo_p, x0, x0 + span, xtol=1e-10))
    return (lo, hi)


def _columns(T, tau) -> np.ndarray:
    return np.column_stack([1.0 / T, T / 3.0, _gm_shape(T, tau)])


def _nnls(X, y, w) -> tuple[np.ndarray, float]:
    """Weighted NNLS ``min sum w (y - X c)^2, c >= 0`` with the columns scaled."""
    sw = np.sqrt(w)
    A = X * sw[:, None]
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    c, r = optimize.nnls(A / scale, y * sw, maxiter=50 * X.shape[1])
    return c / scale, float(r * r)


def _profile(T, y, w, log_lo, log_hi, gm: bool = True) -> np.ndarray:
    """``(N^2, K^2, sigma^2, log tau)`` minimising the weighted sum of squares: NNLS for the
    coefficients on a grid of ``log tau``, refined by a bounded scalar search. Without
    ``gm``: white noise and random walk only, ``sigma^2 = 0`` and ``log tau`` the middle of
    the range (where :class:`AxisFit` gives ``sigma``'s interval)."""
    if not gm:
        c, _ = _nnls(_columns(T, 1.0)[:, :2], y, w)
        return np.array([c[0], c[1], 0.0, 0.5 * (log_lo + log_hi)])
    grid = np.linspace(log_lo, log_hi, 41)
    cost = np.array([_nnls(_columns(T, math.exp(g)), y, w)[1] for g in grid])
    j = int(np.argmin(cost))
    a, b = grid[max(j - 1, 0)], grid[min(j + 1, len(grid) - 1)]
    g = float(grid[j])
    if b > a:
        res = optimize.minimize_scalar(lambda g: _nnls(_columns(T, math.exp(g)), y, w)[1],
                                       bounds=(a, b), method="bounded", options={"xatol": 1e-6})
        if res.fun <= cost[j]:
            g = float(res.x)
    c, _ = _nnls(_columns(T, math.exp(g)), y, w)
    return np.array([c[0], c[1], c[2], g])


def _jacobian(T, theta) -> np.ndarray:
    """d AVAR / d (N^2, K^2, sigma^2, log tau) at ``theta`` (k, 4)."""
    tau = math.exp(theta[3])
    h = 1e-5
    dg = (_gm_shape(T, tau * math.exp(h)) - _gm_shape(T, tau * math.exp(-h))) / (2 * h)
    return np.column_stack([_columns(T, tau), theta[2] * dg])


def fit_axis(T, y, m, n_phase: int, dt: float, edf0=None, max_iter: int = 30) -> tuple[AxisFit, np.ndarray]:
    """Fit the noise model to one axis's Allan variances ``y`` at ``T`` (cluster sizes ``m``,
    ``n_phase`` phase samples spaced ``dt``).

    The Gauss-Markov term is kept only when its time lies inside its range (not on the
    edge) and the term is resolved from 0 (the lower end of its interval above 0);
    otherwise the axis is refitted with white noise and random walk alone. Returns the fit
    and the model edf of each estimate. ``edf0``: the edf of the first weights (default:
    Greenhall's with the measured slope's noise type).
    """
    T, y = np.asarray(T, float), np.asarray(y, float)
    log_lo, log_hi = math.log(GM_TAU_RANGE[0] * T[0]), math.log(GM_TAU_RANGE[1] * T[-1])
    if log_hi <= log_lo:
        log_lo = log_hi = 0.5 * (math.log(T[0]) + math.log(T[-1]))
    middle = 0.5 * (log_lo + log_hi)
    if not np.any(y > 0):  # no noise at all (an ideal IMU): every coefficient 0, exactly
        return (AxisFit(np.array([0.0, 0.0, 0.0, middle]), np.zeros((4, 4)), np.zeros((3, 3, 3)), False),
                np.full(len(T), np.inf))
    if edf0 is None:
        edf0 = greenhall_edf(m, n_phase, alpha_from_slope(_slope(T, y)))
    floor = 1e-30 * float(np.max(y))
    w0 = np.asarray(edf0, float) / (2.0 * np.maximum(y, floor) ** 2)
    edge = 0.01 * (log_hi - log_lo)
    theta, it = _irls(T, y, m, n_phase, dt, w0, log_lo, log_hi, True, floor, max_iter)
    dropped = ""
    if theta[2] > 0 and not log_lo + edge < theta[3] < log_hi - edge:
        # a Gauss-Markov time at the edge of its range is a random walk (or white noise) in
        # disguise: the two cannot be told apart, so the term goes to the one it mimics
        dropped = f"{math.exp(theta[3]):.4g} s, {'long' if theta[3] > middle else 'short'}"
    lin = None
    if theta[2] > 0 and not dropped:
        lin = _linearise(T, m, n_phase, dt, theta, floor, [0, 1, 2, 3])
        if lin is None:  # ill-conditioned: the time is not identified, intervals at the estimate
            lin = _linearise(T, m, n_phase, dt, theta, floor, [0, 1, 2])
            identified = False
        else:
            identified = True
            if inverted_interval(theta[2], _quadratic(lin[1][2], theta[:3], 2))[0] == 0:
                dropped = f"{math.exp(theta[3]):.4g} s, weak"  # not resolved from 0
    if dropped or theta[2] == 0:
        if dropped:
            theta, it = _irls(T, y, m, n_phase, dt, w0, log_lo, log_hi, False, floor, max_iter)
        theta[2], theta[3] = 0.0, middle
        # white noise and random walk from the two-term estimator; sigma's interval (from 0)
        # from the three-term one, with the Gauss-Markov time at the middle of its range
        two = _linearise(T, m, n_phase, dt, theta, floor, [0, 1])
        three = _linearise(T, m, n_phase, dt, theta, floor, [0, 1, 2])
        assert two is not None and three is not None
        L = np.vstack([two[0], three[0][2]])
        var_basis = two[1]
        var_basis[2] = three[1][2]
        lin = (L, var_basis, two[2], two[3])
        identified = False
    assert lin is not None
    L, var_basis, S, edf = lin
    cols = list(range(len(L)))
    cov = np.full((4, 4), np.nan)
    cov[np.ix_(cols, cols)] = L @ S @ L.T
    return AxisFit(theta, cov, var_basis, identified, it, dropped), edf


def _linearise(T, m, n_phase, dt, theta, floor, cols):
    """The linearised estimator ``theta - theta_hat = L (AVAR_hat - AVAR)`` of the weighted
    fit in the parameters ``cols`` (of ``N^2, K^2, sigma^2, log tau``) at ``theta``:
    ``(L, var_basis, S, edf)`` with ``S`` the model covariance of the Allan-variance
    estimates and ``var_basis`` (3, 3, 3) the quadratic form of each coefficient's variance
    (:class:`AxisFit`); None when ``J' W J`` is ill-conditioned (condition number of the
    column-scaled matrix above 1e10)."""
    params = _sd_params(theta)
    B = avar_covariance_basis(m, n_phase, dt, params[3])
    S = np.einsum("p,q,pqij->ij", theta[:3], theta[:3], B)
    var = np.diag(S)
    w = 1.0 / np.maximum(var, (floor * 1e-3) ** 2)
    edf = 2.0 * np.maximum(avar_model(T, *params), floor) ** 2 / np.maximum(var, floor**2 * 1e-6)
    J = _jacobian(T, theta)[:, cols]
    scale = np.sqrt(np.sum(w[:, None] * J * J, axis=0))  # the columns' weighted norms
    scale[scale == 0] = 1.0
    Js = J / scale                                       # scaled: J' W J is correlation-like
    H = Js.T @ (w[:, None] * Js)
    if len(cols) > 3 and np.linalg.cond(H) > 1e10:
        return None
    L = (np.linalg.pinv(H) @ (Js * w[:, None]).T) / scale[:, None]
    var_basis = np.zeros((3, 3, 3))
    k = min(len(cols), 3)
    var_basis[:k] = np.einsum("pi,qrij,pj->pqr", L[:k], B, L[:k])
    return L, var_basis, S, edf


def _irls(T, y, m, n_phase, dt, w, log_lo, log_hi, gm, floor, max_iter):
    """Iteratively reweighted :func:`_profile`: weights 1 / the model variance of each
    estimate (:func:`avar_covariance`) at the last fit, from the first weights ``w``, until
    the model curve changes by less than 1e-5 (relative). Returns ``(theta, iterations)``."""
    theta = _profile(T, y, w, log_lo, log_hi, gm)
    it = 0
    while it < max_iter:
        it += 1
        model = np.maximum(avar_model(T, *_sd_params(theta)), floor)
        var = avar_covariance(m, n_phase, dt, *_sd_params(theta), diagonal=True)
        w = 1.0 / np.maximum(var, (floor * 1e-3) ** 2)
        new = _profile(T, y, w, log_lo, log_hi, gm)
        change = np.max(np.abs(avar_model(T, *_sd_params(new)) - model) / model)
        theta = new
        if change < 1e-5:
            break
    return theta, it


def _sd_params(theta) -> tuple[float, float, float, float]:
    """``(white, rw, gm_sd, gm_tau)`` of ``theta``."""
    return (math.sqrt(theta[0]), math.sqrt(theta[1]), math.sqrt(theta[2]), math.exp(theta[3]))


@dataclass
class SensorFit:
    """A triad's Allan curve (edf from the fitted model) and the fit of each axis."""

    kind: str
    curve: AllanCurve
    axes: list[AxisFit]

    def combined(self, name: str, level: float = LEVEL) -> tuple[float, float, float]:
        """The triad's value of ``name`` and its interval: the RMS of the axes' sds (the mean
        ``c`` of their coefficients; its interval by :func:`inverted_interval` with the
        variance ``sum_i Var c_i / k^2`` of ``k`` independent axes, each hypothesised at
        ``c``), or for ``gm_tau`` the geometric mean. The Gauss-Markov sd and time are over
        the axes where the time is identified (a weak term without a time is no process
        to tune a filter with); with none, the sd is 0 with the upper end of all three
        axes' interval, and the time NaN."""
        if name == "gm_tau":
            ok = [a for a in self.axes if a.gm_identified]
            if not ok:
                return (math.nan, math.nan, math.nan)
            g = np.mean([a.theta[3] for a in ok])
            se = math.sqrt(sum(a.cov[3, 3] for a in ok)) / len(ok)
            z = stats.norm.ppf(0.5 + level / 2)
            return (math.exp(g), math.exp(g - z * se), math.exp(g + z * se))
        i = TERMS.index(name)
        axes = self.axes
        if name == "gm_sd" and any(a.gm_identified for a in axes):
            axes = [a for a in axes if a.gm_identified]
        c = float(np.mean([a.theta[i] for a in axes]))
        quad = sum(a.quadratic(i) for a in axes) / len(axes) ** 2
        lo, hi = inverted_interval(c, quad, level)
        if name == "gm_sd" and not any(a.gm_identified for a in axes):
            return (0.0, 0.0, math.sqrt(hi))
        return (math.sqrt(c), math.sqrt(lo), math.sqrt(hi))


def fit_curve(curve: AllanCurve) -> SensorFit:
    """Fit every axis of an Allan curve; the returned curve carries the model edf."""
    axes, edf = [], np.empty_like(curve.avar)
    for i in range(3):
        fit, edf[:, i] = fit_axis(curve.tau, curve.avar[:, i], curve.m, curve.n + 1, 1.0 / curve.fs,
                                  edf0=curve.edf[:, i])
        axes.append(fit)
    fitted = AllanCurve(curve.kind, curve.fs, curve.n, curve.m, curve.tau, curve.avar, edf)
    return SensorFit(curve.kind, fitted, axes)


@dataclass
class ImuFit:
    """Both triads' fits of one static record of ``n`` samples at ``fs`` Hz."""

    fs: float
    n: int
    gyro: SensorFit
    accel: SensorFit
    notes: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        return self.n / self.fs

    def sensor(self, kind: str) -> SensorFit:
        return self.gyro if kind == "gyro" else self.accel


# --- records ------------------------------------------------------------------------------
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


def fit_static(dtheta, dv, fs: float, m=None) -> ImuFit:
    """Check a static record (:func:`check_record`) and fit both triads."""
    check_record(dtheta, dv, fs)
    n = len(dtheta)
    gyro = fit_curve(allan_curve(dtheta, fs, "gyro", m))
    accel = fit_curve(allan_curve(dv, fs, "accel", m))
    fit = ImuFit(float(fs), n, gyro, accel)
    for s in (gyro, accel):
        for axis, a in zip(AXES, s.axes, strict=True):
            if a.gm_merged:
                time_s, why = a.gm_merged.split(", ")
                if why == "weak":
                    reason = "not resolved from 0 (its interval reached 0)"
                else:
                    mimic = "a rate random walk" if why == "long" else "white noise"
                    reason = f"at the edge of the range of times, where it cannot be told from {mimic}"
                fit.notes.append(f"{s.kind} {axis}: a Gauss-Markov term ({time_s}) was {reason}: fitted "
                                 "without it")
            elif a.theta[2] > 0 and not a.gm_identified:
                fit.notes.append(f"{s.kind} {axis}: the Gauss-Markov time ({a.gm_tau:.4g} s) is not "
                                 "identified (ill-conditioned fit); the intervals are those at that time")
    return fit


def fit_record(record: StaticRecord, m=None) -> ImuFit:
    """:func:`fit_static` of a :class:`StaticRecord`."""
    return fit_static(record.dtheta, record.dv, record.fs, m)


def fit_log(path, m=None) -> ImuFit:
    """Read a static IMU log (:func:`read_static_log`) and fit it."""
    return fit_record(read_static_log(path), m)


# --- presets ------------------------------------------------------------------------------
NOISE_FIELDS = ("white", "rw", "gm_sd", "gm_tau")
"""The :class:`~insim.base.sensors.SensorSpec` fields a static record identifies."""
UNIDENTIFIABLE = {
    "bias_sd": "not identifiable from a static log (turn-on bias: one constant per switch-on, "
               "removed with the mean)",
    "scale_sd": "not identifiable from a static log (scale factor: multiplies the constant inputs at "
                "rest, so it only adds a constant)",
    "misalign_sd": "not identifiable from a static log (misalignment: couples the constant inputs at "
                   "rest, so it only adds a constant)",
    "quantum": "not fitted (quantisation's Allan term 3 Q^2/T^2 shows at the shortest cluster times "
               "only; read the LSB from the datasheet)",
}
"""The other datasheet fields and why a static Allan fit leaves them alone."""


def read_preset(path) -> dict:
    """An IMU preset file (``conf/imu/*.yaml``) as a dict (``{}`` for an empty file)."""
    return yaml.safe_load(Path(path).read_text()) or {}


def preset_spec(preset: dict) -> ImuSpec:
    """The :class:`~insim.base.sensors.ImuSpec` of a preset dict (missing keys are the
    schema's defaults)."""
    return ImuSpec.from_datasheet(dict(preset.get("gyro") or {}), dict(preset.get("accel") or {}))


def _round(v: float) -> float:
    return float(f"{v:.4g}")


def preset(fit: ImuFit, base: dict | None = None, rate_hz: float | None = None) -> dict:
    """The fitted triads as an IMU preset dict (datasheet keys and units of
    ``conf/imu/*.yaml``): each triad's noise fields are :meth:`SensorFit.combined` (RMS over
    the axes; the Gauss-Markov sd and time over the axes where the time is identified, with
    none an sd of 0 and the base's ``gm_tau_s`` or the schema's 3600 s), the fields of
    :data:`UNIDENTIFIABLE` are copied from ``base`` when it gives them, and ``rate_hz`` is
    written when given."""
    out: dict = {}
    if rate_hz is not None:
        out["rate_hz"] = float(f"{rate_hz:.9g}")
    for kind in KINDS:
        s = fit.sensor(kind)
        keys = DATASHEET_KEYS[kind]
        given = dict((base or {}).get(kind) or {})
        block: dict = {}
        for si in NOISE_FIELDS:
            key, unit = keys[si]
            value = s.combined(si)[0]
            if si == "gm_tau":
                if not math.isfinite(value):
                    value = float(given.get(key, 3600.0))
                block[key] = _round(value)
            else:
                block[key] = _round(value / unit)
        for si in UNIDENTIFIABLE:
            key = keys[si][0]
            if key in given:
                block[key] = given[key]
        out[kind] = block
    preset_spec(out)  # the datasheet's own checks (finite, non-negative, bounded)
    return out


def preset_yaml(fit: ImuFit, base: dict | None = None, rate_hz: float | None = None,
                base_name: str | None = None) -> str:
    """:func:`preset` as the text of a ``conf/imu/*.yaml`` file, with comments: how it was
    made, and the fields a static record cannot identify (copied from ``base`` and named
    ``base_name``, or left at the schema's defaults)."""
    p = preset(fit, base, rate_hz)
    lines = [f"# IMU noise fitted from a static record of {fit.duration_s / 3600:.4g} h at {fit.fs:g} Hz by "
             "Allan variance (insim.analysis.allan):",
             "# overlapping Allan variance, weighted least-squares fit of white noise, rate random walk and",
             "# a first-order Gauss-Markov bias; each value is the RMS over the three axes (gm_tau_s: the",
             "# geometric mean). Per-axis values and 95 % intervals: fit.csv / fit.md beside this file."]
    if "rate_hz" in p:
        lines.append(f"rate_hz: {yaml.safe_dump(p['rate_hz']).splitlines()[0]}")
    for kind in KINDS:
        lines.append(f"{kind}:")
        for key, value in p[kind].items():
            lines.append("  " + yaml.safe_dump({key: value}, default_flow_style=False).strip())
        for si, why in UNIDENTIFIABLE.items():
            key = DATASHEET_KEYS[kind][si][0]
            if key in p[kind]:
                continue
            lines.append(f"  # {key}: {why}; schema default 0")
        copied = [k for k in (DATASHEET_KEYS[kind][si][0] for si in UNIDENTIFIABLE) if k in p[kind]]
        if base_name and copied:
            lines.append(f"  # {', '.join(copied)}: {base_name}'s (not identifiable from a static log)")
    return "\n".join(lines) + "\n"


def write_preset(path, fit: ImuFit, base: dict | None = None, rate_hz: float | None = None,
                 base_name: str | None = None) -> Path:
    """Write :func:`preset_yaml` to ``path`` and check it reads back as the same preset."""
    path = Path(path)
    text = preset_yaml(fit, base, rate_hz, base_name)
    if yaml.safe_load(text) != preset(fit, base, rate_hz):
        raise AssertionError("the preset YAML does not read back as written")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# --- tables -------------------------------------------------------------------------------
def parameter_unit(kind: str, name: str) -> tuple[str, float]:
    """Datasheet key and its SI factor of a fitted field (``white``, ``rw``, ``gm_sd``,
    ``gm_tau``) of a triad."""
    return DATASHEET_KEYS[kind][name]


def fit_rows(fit: ImuFit, truth: ImuSpec | None = None, level: float = LEVEL) -> list[dict]:
    """One row per triad, parameter and axis (``x``, ``y``, ``z`` and ``xyz`` for the triad's
    combined value of :meth:`SensorFit.combined`): datasheet key, estimate, interval,
    identified (``tau``) and, when ``truth`` is given, the true value (datasheet units)."""
    rows = []
    for kind in KINDS:
        s = fit.sensor(kind)
        for name in NOISE_FIELDS:
            key, unit = parameter_unit(kind, name)
            entries = [(ax, a.value(name) if name != "gm_tau" or a.theta[2] > 0 else math.nan,
                        *a.interval(name, level), a.gm_identified if name == "gm_tau" else True)
                       for ax, a in zip(AXES, s.axes, strict=True)]
            c, lo, hi = s.combined(name, level)
            entries.append(("xyz", c, lo, hi, name != "gm_tau" or math.isfinite(c)))
            for ax, est, lo, hi, ok in entries:
                row = {"sensor": kind, "parameter": key, "axis": ax, "estimate": est / unit,
                       f"lo{round(level * 100)}": lo / unit, f"hi{round(level * 100)}": hi / unit,
                       "identified": bool(ok)}
                if truth is not None:
                    t = getattr(getattr(truth, kind), name)
                    row["truth"] = t / unit
                    if name == "gm_tau" and getattr(truth, kind).gm_sd == 0:
                        row["truth"] = math.nan
                rows.append(row)
    return rows


def curve_rows(fit: ImuFit, level: float = LEVEL) -> list[dict]:
    """One row per cluster time: ``tau_s`` and, per triad and axis, the Allan deviation, its
    band and the fitted model's (display units: deg/h, micro-g), and the edf."""
    rows = []
    cols = {}
    for kind in KINDS:
        s = fit.sensor(kind)
        scale, _ = _DISPLAY[kind]
        lo, hi = s.curve.band(level)
        for i, ax in enumerate(AXES):
            cols[f"{kind}_{ax}_adev"] = s.curve.adev[:, i] / scale
            cols[f"{kind}_{ax}_lo"] = lo[:, i] / scale
            cols[f"{kind}_{ax}_hi"] = hi[:, i] / scale
            cols[f"{kind}_{ax}_fit"] = np.sqrt(s.axes[i].avar(s.curve.tau)) / scale
            cols[f"{kind}_{ax}_edf"] = s.curve.edf[:, i]
    tau = fit.gyro.curve.tau
    for j in range(len(tau)):
        rows.append({"tau_s": float(tau[j]), **{k: float(v[j]) for k, v in cols.items()}})
    return rows


# --- figures ------------------------------------------------------------------------------
_TERM_STYLE = {"white": ("white noise", "#1f77b4"), "rw": ("rate random walk", "#d62728"),
               "gm": ("Gauss-Markov", "#2ca02c")}


def figure(fit: SensorFit, level: float = LEVEL):
    """Allan deviation of each axis of a triad (log-log, one panel per body axis): the
    measured curve with its confidence band (shaded), each fitted term (dashed) and the
    total fit. Gyro in deg/h, accelerometer in micro-g, against the cluster time in s.
    Returns a :class:`matplotlib.figure.Figure`."""
    from matplotlib.figure import Figure

    scale, unit = _DISPLAY[fit.kind]
    curve = fit.curve
    lo, hi = curve.band(level)
    T = curve.tau
    Tf = np.geomspace(T[0], T[-1], 200)
    fig = Figure(figsize=(10.5, 3.6))
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.14, top=0.92, wspace=0.06)
    axes = fig.subplots(1, 3, sharey=True)
    name = "Gyro" if fit.kind == "gyro" else "Accelerometer"
    for i, (ax, a) in enumerate(zip(axes, fit.axes, strict=True)):
        ax.fill_between(T, lo[:, i] / scale, hi[:, i] / scale, color="0.8", lw=0,
                        label=f"{round(level * 100)} % interval")
        ax.loglog(T, curve.adev[:, i] / scale, "k.-", lw=0.8, ms=3, label="measured")
        for term, av in a.terms(Tf).items():
            if np.any(av > 0):
                label, color = _TERM_STYLE[term]
                ax.loglog(Tf, np.sqrt(av) / scale, ls="--", lw=1.0, color=color, label=label)
        ax.loglog(Tf, np.sqrt(a.avar(Tf)) / scale, color="#ff7f0e", lw=1.3, label="total fit")
        ax.set_title(f"{name}, {AXES[i]} axis", fontsize=9)
        ax.set_xlabel("cluster time T [s]")
        ax.grid(True, which="both", alpha=0.3)
        ax.tick_params(labelsize=8)
    positive = curve.adev[curve.adev > 0]
    if positive.size:
        axes[0].set_ylim(positive.min() / scale / 3, positive.max() / scale * 3)
    axes[0].set_ylabel(f"Allan deviation [{unit}]")
    handles: dict = {}
    for ax in axes:  # every term drawn on some axis, once
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, h)
    order = [f"{round(level * 100)} % interval", "measured", *(v[0] for v in _TERM_STYLE.values()),
             "total fit"]
    labels = [k for k in order if k in handles]
    axes[0].legend([handles[k] for k in labels], labels, fontsize=7, loc="best")
    return fig


__all__ = ["AllanCurve", "AxisFit", "ImuFit", "SensorFit", "StaticRecord", "Stationary", "allan_curve",
           "avar_covariance", "avar_model", "avar_terms", "check_record", "check_static", "curve_rows",
           "figure", "fit_axis", "fit_curve", "fit_log", "fit_record", "fit_rows", "fit_static",
           "preset", "preset_spec", "preset_yaml", "read_preset", "read_static_log", "simulate_static",
           "write_preset"]
