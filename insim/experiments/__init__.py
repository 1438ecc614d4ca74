"""Experiments layer: configuration, the Monte Carlo runner, tables, reports, figures, the CLI.

:mod:`~insim.experiments.config` (Hydra-composed configuration checked against dataclass
schemas, made a :class:`~insim.experiments.study.StudySpec`), :mod:`~insim.experiments.study`
(the study in library terms, its fingerprints), :mod:`~insim.experiments.tasks` (one run: every
model on one realisation, scored; all a worker imports), :mod:`~insim.experiments.montecarlo`
(seeds x models through joblib/dask, resumable), :mod:`~insim.experiments.storage` (the atomic,
checked result files), :mod:`~insim.experiments.tabulate` (the tidy tables and solution files
from the stored results), :mod:`~insim.experiments.report` (console and Markdown tables),
:mod:`~insim.experiments.plots` (figures from stored results) and :mod:`~insim.experiments.cli`
(the ``insim`` command; Hydra is imported only there and in ``studies/``).

May import: every layer above. The runner imports neither the configuration nor the plots,
nor the tables before it needs them.
"""
