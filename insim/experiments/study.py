"""A study in library terms: what the Monte Carlo runner executes, and its fingerprints.

:func:`insim.experiments.config.validate` builds a :class:`StudySpec` from a configuration;
:mod:`insim.experiments.montecarlo` runs it without knowing about configuration files.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

from ..simulation.scenario import ScenarioSpec


class StudyError(RuntimeError):
    """A study that cannot run as configured, found before any run (one line naming the key;
    for example a dask scheduler that does not answer)."""


@dataclass
class StudySpec:
    """A validated Monte Carlo study in library terms (SI units)."""

    name: str
    scenario: ScenarioSpec
    models: dict  # name -> FilterModel
    seed: int
    seeds: int
    compare: list
    skip_s: float
    cov_every: int
    n_jobs: int
    backend: str
    dask_address: str | None
    figures: bool
    progress: bool
    figure_runs: int
    config: dict = field(default_factory=dict)
    kind: str = "montecarlo"
    replay: Any = None        # insim.simulation.replay.ReplaySpec for kind == replay
    export: dict | None = None  # export options for kind == export
    imu_datasheet: dict | None = None
    exclude_inconsistent: bool = False  # leave inconsistent runs out of the means (see montecarlo)
    rate_hz: float = 10.0  # record and scoring rate (metrics.rate_hz), GNSS epochs always included
    notes: list = field(default_factory=list)  # what validation chose for the user, said on the console
    smoother: bool = False  # add the RTS-smoothed pass of every model (insim.navigation.smoother)
    camera: Any = None  # insim.analysis.georef.scoring.GeorefSpec, or None: no camera (camera=none)
    solutions_format: str = "text"  # solution files: text (.nav and .csv) or sbet (and .out)
    tree: dict = field(default_factory=dict, repr=False)  # the whole configuration it was built from
    given: list = field(default_factory=list, repr=False)  # the keys given (config.validate)


def fingerprint(spec: StudySpec, model: str) -> str:
    """A short hash of everything that determines one model's per-run results: the scenario
    (trajectory, IMU, GNSS, initial errors, base seed), the filter tuning and that model's
    blocks, and the camera (``camera=none`` is left out: a study without one keeps the
    fingerprint it had before cameras existed). Not seeds, n_jobs, backend, figures, the
    solution files' format, ``metrics.exclude_inconsistent`` (which runs the means keep), the
    other models, or the smoother (it adds a pass without changing the forward one; a result
    lacking a smoothed pass the study needs is recomputed,
    :func:`insim.experiments.storage.scan_results`). A resumed run reuses a stored result only
    when its fingerprint matches; a run directory holding another fingerprint's results is
    refused (:func:`insim.experiments.storage.check_results`)."""
    cfg = {k: v for k, v in spec.config.items()
           if k not in ("seeds", "n_jobs", "backend", "dask_address", "figures", "progress",
                        "figure_runs", "compare", "name", "models", "model", "smoother", "solutions")}
    if isinstance(cfg.get("metrics"), dict) and "exclude_inconsistent" in cfg["metrics"]:
        cfg["metrics"] = {k: v for k, v in cfg["metrics"].items() if k != "exclude_inconsistent"}
    cfg["model"] = spec.config["model"][model]
    blob = json.dumps(cfg, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
