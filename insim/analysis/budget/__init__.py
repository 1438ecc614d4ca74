"""Error budget of a GNSS/INS filter: what each error source of the truth contributes to the
navigation errors, by linear covariance analysis and by Monte Carlo ablation.

:mod:`~insim.analysis.budget.sources`
    the error sources of a simulated truth (:data:`SOURCES`: per IMU triad the turn-on bias,
    rate random walk, Gauss-Markov part, scale factor and white noise; the GNSS white and
    correlated noise; the initial navigation errors; the lever-arm error), the truth's
    error-state blocks, and the truth with one source alone (:func:`only`).
:mod:`~insim.analysis.budget.covariance`
    the truth-model/filter-model covariance analysis (Maybeck 1979, ch. 6; Gelb 1974,
    ch. 7): the true error covariance of a possibly mis-modelled filter, propagated with the
    filter's own gains and closed-loop reset, split by source; the contributions add up to
    the total (:func:`covariance_budget`).
:mod:`~insim.analysis.budget.ablation`
    the same budget by Monte Carlo, one source on at a time with common random numbers,
    and the agreement of the two (:func:`ablate`, :func:`agreement`).
:mod:`~insim.analysis.budget.quantities`
    the four quantities (position, velocity, roll/pitch, heading) and their mean squared
    errors from a covariance or from a run's errors.

Usable from plain Python::

    from insim.analysis import budget
    b = budget.covariance_budget(model, scenario_spec)          # every source of the truth
    mc = budget.ablate(scenario_spec, {"m12": model}, b.sources, seeds=50)
    table = budget.agreement({"m12": b}, mc, skip_s=300)
"""

from .ablation import ALL, STATS, Ablation, ablate, ablated_scenario, agreement, discrepancy
from .covariance import CovarianceBudget, Layout, covariance_budget
from .quantities import QUANTITIES, UNITS
from .sources import SOURCE_LABELS, SOURCES, active_sources, only

__all__ = ["ALL", "QUANTITIES", "SOURCES", "SOURCE_LABELS", "STATS", "UNITS", "Ablation",
           "CovarianceBudget", "Layout", "ablate", "ablated_scenario", "active_sources",
           "agreement", "covariance_budget", "discrepancy", "only"]
