"""Confidence intervals of a variance-type coefficient by inverting its test.

The fitted coefficients ``c = (N^2, K^2, sigma^2)`` (:mod:`~insim.analysis.allan.fit`) are
linear in the Allan-variance estimates, whose covariance is a quadratic form in ``c``
(:func:`~insim.analysis.allan.model.avar_covariance_basis`); so the variance of each estimate
is a quadratic ``a + b c_p + g c_p^2`` in its own coefficient, and the interval inverts the
test of each candidate ``c_p`` with the variance *at that candidate*
(:func:`inverted_interval`): a normal test, as Wilson's interval for a proportion [6]_,
which decides whether the term is resolved from 0 (if not, the interval reaches down to 0),
and for a resolved term Satterthwaite's scaled chi-square [7]_ of mean ``c_p`` and variance
``Var(c_p)``, as for the Allan deviation itself ([2]_, eq. 45). A plug-in ``c_hat +- 1.96
sd(c_hat)`` would be too short whenever the estimate happens to be low (it covered a rate
random walk 75-80 % of the time in our Monte Carlo runs).

References
----------
Numbered as in :mod:`insim.analysis.allan`.

.. [2] W. J. Riley, "Handbook of Frequency Stability Analysis", NIST SP 1065 (2008),
       eq. 45 (chi-square confidence intervals).
.. [6] E. B. Wilson, "Probable inference, the law of succession, and statistical
       inference", J. American Statistical Association 22(158), 1927 (the inverted test).
.. [7] F. E. Satterthwaite, "An approximate distribution of estimates of variance
       components", Biometrics Bulletin 2(6), 1946.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import optimize, stats

LEVEL = 0.95
"""Confidence level of every interval."""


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
