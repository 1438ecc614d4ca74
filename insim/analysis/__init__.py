"""Analysis layer: errors against a reference, RMS, NEES/NIS and chi-square consistency.

:mod:`~insim.analysis.metrics` reads a stored ``Solution`` and its scenario's
:class:`~insim.simulation.scenario.Reference`; it never re-runs a filter.

May import: :mod:`insim.base`, :mod:`insim.formats`, :mod:`insim.simulation`,
:mod:`insim.navigation`.
"""
