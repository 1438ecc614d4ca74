"""The overlapping Allan variance of a static record's triads, its edf and confidence band.

The overlapping Allan deviation [2]_ (eq. 11) by :func:`allantools.oadev` at about
:data:`TAUS_PER_DECADE` cluster times per decade, from ``T = 1/fs`` to
:data:`MAX_TAU_FRACTION` of the record. The data given to it are the rates ``increments *
fs`` as ``data_type="freq"``: an increment is the integral of the rate over one interval, so
``increments * fs`` is exactly the interval-averaged rate that the Allan variance is defined
on (the "fractional frequency" ``y_k`` of [2]_, eq. 1), and allantools integrates it back to
``x_k = sum(increments)``, the sampled angle (velocity) itself, the "phase" of eq. 11.
(Passing the increments as ``"phase"`` would be wrong: they are the first differences of
the phase, not the phase.) Before that the per-axis mean is taken off: a constant rate
(earth rate, gravity, a turn-on bias, a scale factor or misalignment times them) is a linear
phase, which the second difference in the Allan variance removes exactly; taking it off
first only keeps the cumulative sum small.

**Equivalent degrees of freedom and the confidence band.** The confidence band of the Allan
deviation is the chi-square interval of [2]_, eq. 45, by
:func:`allantools.confidence_interval`, with the edf ``2 AVAR^2 / Var`` of the fitted model
(:func:`~insim.analysis.allan.model.avar_covariance`, set by
:func:`~insim.analysis.allan.fit.fit_curve`). For pure power-law noise this edf agrees with
Greenhall's (:func:`allantools.edf_greenhall`, [3]_) within a few per cent for ``T >= 2/fs``
(the tests check it), and it also holds for the Gauss-Markov term and for mixtures, which
have no single power-law type. Before the fit, and for the fit's first weights, Greenhall's
edf is used with the noise type read from the local slope of the measured curve
(:func:`greenhall_edf`, :func:`alpha_from_slope`).

References
----------
Numbered as in :mod:`insim.analysis.allan`.

.. [2] W. J. Riley, "Handbook of Frequency Stability Analysis", NIST SP 1065 (2008):
       eq. 1 (fractional frequency), eq. 11 (overlapping Allan variance), sec. 5.3 and
       eq. 45 (edf and chi-square confidence intervals).
.. [3] C. A. Greenhall, W. J. Riley, "Uncertainty of stability variances based on finite
       differences", Proc. 35th PTTI (2003).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .intervals import LEVEL

AXES = ("x", "y", "z")
"""The body axes of a triad, the columns of its (n, 3) arrays."""
KINDS = ("gyro", "accel")
"""The triads: gyros and accelerometers."""
TAUS_PER_DECADE = 6
"""Cluster times per decade of the Allan curve (:func:`cluster_sizes`)."""
MAX_TAU_FRACTION = 0.2
"""Longest cluster time as a fraction of the record (Stable32's stop ratio for the
overlapping Allan deviation is 1/4; one fifth keeps at least 3 edf at the longest time)."""


def _allantools():
    try:
        import allantools
    except ImportError:  # pragma: no cover - depends on the installation
        raise ImportError("the Allan fit needs allantools: pip install allantools") from None
    return allantools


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
    :func:`~insim.analysis.allan.fit.fit_curve`).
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
