"""IMU noise parameters from a static record: overlapping Allan variance and its fit.

From a record of increments taken at rest (``dtheta`` rad, ``dv`` m/s at ``fs`` Hz, the IMU
table of :mod:`insim.formats.logs`), per axis of the gyro and accelerometer triads:

1. **Allan variance** (:mod:`~insim.analysis.allan.curve`): the overlapping Allan deviation
   [2]_ by allantools of the rates ``increments * fs``, from ``T = 1/fs`` to a fifth of the
   record, with the equivalent degrees of freedom of each estimate and the chi-square
   confidence band ([2]_, [3]_).
2. **Noise model** (:mod:`~insim.analysis.allan.model`): white noise ``N^2/T``, rate random
   walk ``K^2 T/3`` and a first-order Gauss-Markov bias of sd ``sigma`` and time ``tau``
   ([1]_, [4]_, [5]_, [8]_), the terms of :mod:`insim.simulation.imu`, and the exact
   covariance of the overlapping Allan-variance estimates under that model for Gaussian
   noise.
3. **Fit** (:mod:`~insim.analysis.allan.fit`): iteratively reweighted, non-negative weighted
   least squares on the Allan variance, profiled over ``log tau``; the Gauss-Markov term is
   kept only where it is identifiable. Its 95 % intervals use the full covariance of the
   estimates (a sandwich) and invert the test of each candidate value
   (:mod:`~insim.analysis.allan.intervals`, [6]_, [7]_).
4. **Records** (:mod:`~insim.analysis.allan.records`): the checks that refuse what the fit
   cannot use (too short, not at rest), reading a static IMU log, simulating a preset at rest.
   :func:`~insim.analysis.allan.fit.fit_static`, :func:`~insim.analysis.allan.fit.fit_record` and
   :func:`~insim.analysis.allan.fit.fit_log` run steps 1-3 on a record.
5. **Presets and reports** (:mod:`~insim.analysis.allan.presets`,
   :mod:`~insim.analysis.allan.report`): the fit as an ``imu`` preset (``conf/imu/*.yaml``),
   its tables and figures.

A static log identifies the noise only: the turn-on bias, scale factors and misalignments
are invisible to it (:mod:`~insim.analysis.allan.records`); the preset copies them from a
given base preset or leaves them at the schema's defaults, with a comment saying why.

The modules import one way: ``model`` and ``intervals`` import nothing of the package,
``curve`` imports ``intervals``, ``fit`` imports ``model``, ``curve``, ``intervals`` and
``records``, and ``presets`` and ``report`` import ``curve`` and ``fit``. Every public name
is available here (``from insim.analysis import allan; allan.fit_static(...)``).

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

from .curve import (
    AXES,
    KINDS,
    MAX_TAU_FRACTION,
    TAUS_PER_DECADE,
    AllanCurve,
    allan_curve,
    alpha_from_slope,
    cluster_sizes,
    greenhall_edf,
)
from .fit import (
    GM_TAU_RANGE,
    TERMS,
    AxisFit,
    ImuFit,
    SensorFit,
    fit_axis,
    fit_curve,
    fit_log,
    fit_record,
    fit_static,
)
from .intervals import LEVEL, inverted_interval
from .model import avar_covariance, avar_covariance_basis, avar_model, avar_terms
from .presets import (
    NOISE_FIELDS,
    PRESET_DIR,
    UNIDENTIFIABLE,
    preset,
    preset_spec,
    preset_yaml,
    read_preset,
    write_preset,
)
from .records import (
    MIN_SAMPLES,
    STATIC_GRAVITY,
    STATIC_MAX_ACCEL,
    STATIC_MAX_RATE,
    STATIC_WINDOW_S,
    StaticRecord,
    Stationary,
    check_record,
    check_static,
    read_static_log,
    simulate_static,
)
from .report import curve_rows, figure, fit_rows, parameter_unit

__all__ = [
    # curve
    "AXES", "KINDS", "MAX_TAU_FRACTION", "TAUS_PER_DECADE", "AllanCurve", "allan_curve",
    "alpha_from_slope", "cluster_sizes", "greenhall_edf",
    # model
    "avar_covariance", "avar_covariance_basis", "avar_model", "avar_terms",
    # intervals
    "LEVEL", "inverted_interval",
    # fit
    "GM_TAU_RANGE", "TERMS", "AxisFit", "ImuFit", "SensorFit", "fit_axis", "fit_curve", "fit_log",
    "fit_record", "fit_static",
    # records
    "MIN_SAMPLES", "STATIC_GRAVITY", "STATIC_MAX_ACCEL", "STATIC_MAX_RATE", "STATIC_WINDOW_S",
    "StaticRecord", "Stationary", "check_record", "check_static", "read_static_log", "simulate_static",
    # presets
    "NOISE_FIELDS", "PRESET_DIR", "UNIDENTIFIABLE", "preset", "preset_spec", "preset_yaml",
    "read_preset", "write_preset",
    # report
    "curve_rows", "figure", "fit_rows", "parameter_unit",
]
