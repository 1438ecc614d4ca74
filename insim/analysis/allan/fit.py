"""The fit of the noise model to a triad's Allan variances, with its intervals.

**Fit.** Weighted non-linear least squares on the Allan variance, weights ``1/Var`` = ``edf
/ (2 AVAR^2)``, iteratively reweighted with the model's own values (the quasi-likelihood
estimating equations, unbiased because the estimates are), all coefficients ``>= 0`` (NNLS
for ``(N^2, K^2, sigma^2)``, profiled over ``log tau`` in :data:`GM_TAU_RANGE` of the
cluster times: a Gauss-Markov time outside that range looks like white noise or a random
walk and is not identifiable). The Gauss-Markov term is kept only if its time is inside the
range, not on its edge (there it is the term it mimics), and the term is resolved from 0
(its interval, below, does not reach 0); otherwise the axis is refitted with white noise and
random walk alone. Without that selection a spurious weak term, found in about half of the
records of an IMU that has none, takes some of the white noise's power and biases the other
terms.

**Intervals** (95 %). The linearised estimator ``theta_hat - theta = L (AVAR_hat - AVAR)``,
``L = (J' W J)^-1 J' W`` from the Jacobian of the weighted fit, with the full model
covariance ``S`` of the Allan-variance estimates
(:func:`~insim.analysis.allan.model.avar_covariance`; the *sandwich* ``L S L'``):
neighbouring cluster times share most of their data and are strongly correlated (0.53
between octaves for white noise, 0.89 for a random walk, about 0.8 between neighbours at six
per decade), so treating them as independent would make the intervals several times too
narrow. Because ``S`` is a quadratic form in the coefficients ``c = (N^2, K^2, sigma^2)``,
the variance of each estimate is a quadratic ``a + b c_p + g c_p^2`` in its own coefficient,
and the interval inverts the test of each candidate ``c_p`` with the variance at that
candidate (:func:`~insim.analysis.allan.intervals.inverted_interval`). The sds' intervals
are the square roots. ``tau`` gets a normal interval on ``log tau``. Without a Gauss-Markov
term (none found, or dropped by the selection above) the white-noise and random-walk
intervals are those of the two-term fit, ``sigma``'s (from 0) is that of a Gauss-Markov term
at the middle of the range of ``tau``, and ``tau`` is not identified (NaN interval); when
the four-parameter fit is ill-conditioned ``tau`` is not identified either and every
interval is the one at the estimated ``tau``. The nuisance coefficients are held at their
estimates.

:func:`fit_static` checks a record (:func:`~insim.analysis.allan.records.check_record`) and
fits both triads into an :class:`ImuFit`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from .curve import AXES, AllanCurve, _slope, allan_curve, alpha_from_slope, greenhall_edf
from .intervals import LEVEL, inverted_interval
from .model import _gm_shape, avar_covariance, avar_covariance_basis, avar_model, avar_terms
from .records import StaticRecord, check_record, read_static_log

TERMS = ("white", "rw", "gm_sd", "gm_tau")
"""The fitted :class:`~insim.base.sensors.SensorSpec` fields, in the order of the tables."""
GM_TAU_RANGE = (5.0, 0.2)
"""The Gauss-Markov time is searched in ``[5 T_min, T_max / 5]`` of the cluster times: a
shorter one looks like white noise over the whole curve (``2 sigma^2 tau / T``), a longer one
like a rate random walk (``2 sigma^2 T / (3 tau)``), and neither could be told apart."""


@dataclass
class AxisFit:
    """The fitted noise of one axis (SI: rad, s, m).

    ``theta`` = ``(N^2, K^2, sigma^2, log tau)``; ``cov`` its (4, 4) covariance at the
    estimate (sandwich, module docstring; the ``log tau`` row and column NaN when ``tau`` is
    not identified, the rest then conditional on it); ``var_basis`` (3, 3, 3): the variance
    of the linearised estimate of coefficient ``p`` under coefficients ``c`` is
    ``sum_qr c_q c_r var_basis[p, q, r]`` (for the intervals,
    :func:`~insim.analysis.allan.intervals.inverted_interval`); ``gm_identified``: a
    Gauss-Markov term resolved from 0 (its interval's lower end above 0) with ``tau`` inside
    its search range and a well-conditioned fit.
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
    estimate (:func:`~insim.analysis.allan.model.avar_covariance`) at the last fit, from the
    first weights ``w``, until the model curve changes by less than 1e-5 (relative). Returns
    ``(theta, iterations)``."""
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
        ``c`` of their coefficients; its interval by
        :func:`~insim.analysis.allan.intervals.inverted_interval` with the variance ``sum_i
        Var c_i / k^2`` of ``k`` independent axes, each hypothesised at ``c``), or for
        ``gm_tau`` the geometric mean. The Gauss-Markov sd and time are over the axes where
        the time is identified (a weak term without a time is no process to tune a filter
        with); with none, the sd is 0 with the upper end of all three axes' interval, and
        the time NaN."""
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


def fit_static(dtheta, dv, fs: float, m=None) -> ImuFit:
    """Check a static record (:func:`~insim.analysis.allan.records.check_record`) and fit both triads."""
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
    """:func:`fit_static` of a :class:`~insim.analysis.allan.records.StaticRecord`."""
    return fit_static(record.dtheta, record.dv, record.fs, m)


def fit_log(path, m=None) -> ImuFit:
    """Read a static IMU log (:func:`~insim.analysis.allan.records.read_static_log`) and fit it."""
    return fit_record(read_static_log(path), m)
