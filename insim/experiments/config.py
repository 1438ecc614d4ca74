"""Configuration: the root schema, validation, and conversion to library objects.

Hydra composes ``conf/`` onto the schema :class:`Config` (registered as ``insim_schema`` by
:mod:`insim.conf`): every key has its type and default there, and the YAML presets set only
what differs. :func:`validate` checks the result (unknown keys and wrong types are errors
naming the key), calls each group's validator (:mod:`insim.experiments.config_groups`, beside
the group's schema), applies the rules between groups and returns the :class:`StudySpec` it
describes. Every problem is a :class:`ConfigError`, one line naming the key, raised before
any work starts. Nothing here imports Hydra: the CLI and the studies pass an OmegaConf object
or a dict.
"""

from __future__ import annotations

import copy
import functools
import importlib.util
import os
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

from ..simulation.file_trajectory import resolve_path
from ..simulation.scenario import ScenarioSpec
from . import config_groups as groups
from .config_groups import ConfigError, check, describe, fail, plain, value_kind
from .study import StudySpec

SCHEMA_NAME = "insim_schema"
"""Name of :class:`Config` in Hydra's ConfigStore (the first entry of ``config.yaml``'s defaults)."""
KINDS = ("montecarlo", "replay", "export")
BACKENDS = ("loky", "threading", "dask")
MAX_SEED = 2**63 - 1
"""Largest base seed (``seed``)."""
MAX_JOBS = 4096
"""Largest ``n_jobs`` (above the machine's cores a local run is capped, see :func:`workers`)."""
MAX_FIGURE_RUNS = 100
"""Largest ``figure_runs`` (each keeps its full per-epoch series in memory)."""
MAX_FILTER_STEPS = 1e12
"""Largest amount of work of one study: runs x models x IMU samples per run (1e12 is some
300 core-hours); a larger study is refused before it starts instead of running for weeks."""


@dataclass
class Config:
    """The whole experiment (the schema of ``conf/config.yaml`` after composition)."""

    kind: str = "montecarlo"     # montecarlo | replay | export
    name: str = MISSING          # the experiment's name (set by experiment=...)
    seed: int = 0                # base seed: run r uses SeedSequence(seed, spawn_key=(r,))
    seeds: int = 20              # number of Monte Carlo runs (each runs every model)
    models: list = field(default_factory=lambda: ["m6", "m12", "m15"])  # names from `model`
    compare: list = field(default_factory=lambda: [["m12", "m6"], ["m15", "m12"]])  # paired
    n_jobs: int = 2              # parallel workers (joblib); -1 = all cores
    backend: str = "loky"        # loky | threading | dask
    dask_address: str | None = None  # dask scheduler address; null starts a local cluster
    # figures and progress are true or false, nothing else (typed Any and checked by
    # check_run_options: a bool node of OmegaConf would take `figures=2` as true)
    figures: Any = field(default=True, metadata=value_kind("bool"))   # write figures/ (PNG and PDF)
    progress: Any = field(default=True, metadata=value_kind("bool"))  # progress bar on stderr
    figure_runs: int = 1         # runs whose full per-epoch series are kept for figures
    smoother: Any = field(default=False, metadata=value_kind("bool"))  # add the RTS-smoothed pass
    trajectory: groups.TrajectoryConf = field(default_factory=groups.TrajectoryConf)  # type: ignore[valid-type]
    imu: groups.ImuConf = field(default_factory=groups.ImuConf)
    gnss: groups.GnssConf = field(default_factory=groups.GnssConf)
    model: dict = field(default_factory=dict)  # the model library: name -> [[quantity, process], ...]
    tuning: groups.TuningConf = field(default_factory=groups.TuningConf)
    init: groups.InitConf = field(default_factory=groups.InitConf)
    filter: groups.FilterConf = field(default_factory=groups.FilterConf)
    metrics: groups.MetricsConf = field(default_factory=groups.MetricsConf)
    data: groups.DataConf = field(default_factory=groups.DataConf)
    export: groups.ExportConf = field(default_factory=groups.ExportConf)
    camera: groups.CameraConf = field(default_factory=groups.CameraConf)
    solutions: groups.SolutionsConf = field(default_factory=groups.SolutionsConf)


def check_run_options(c) -> None:
    """Check the top-level keys of a run (kind, seeds, workers, figures, backend)."""
    check(c.kind in KINDS, "kind", f"must be one of {', '.join(KINDS)}, got {c.kind!r}")
    check(c.seeds >= 1, "seeds", f"must be at least 1, got {c.seeds}")
    check(c.seeds <= groups.MAX_SEEDS, "seeds", f"must be at most {groups.MAX_SEEDS}, got {c.seeds}")
    check(c.seed >= 0, "seed", f"must be non-negative, got {c.seed}")
    check(c.seed <= MAX_SEED, "seed", f"must be at most 2**63 - 1, got {c.seed}")
    check(c.n_jobs >= 1 or c.n_jobs == -1, "n_jobs", f"must be >= 1 or -1, got {c.n_jobs}")
    check(c.n_jobs <= MAX_JOBS, "n_jobs", f"must be at most {MAX_JOBS}, got {c.n_jobs}")
    check(c.backend in BACKENDS, "backend", f"must be one of {', '.join(BACKENDS)}, got {c.backend!r}")
    check(c.figure_runs >= 0, "figure_runs", f"must be non-negative, got {c.figure_runs}")
    check(c.figure_runs <= MAX_FIGURE_RUNS, "figure_runs",
          f"must be at most {MAX_FIGURE_RUNS}, got {c.figure_runs}")
    for k in ("figures", "progress", "smoother"):
        check(isinstance(c[k], bool), k, f"must be true or false, got {c[k]!r}")
    if c.backend == "dask":
        check(_importable("dask") and _importable("distributed"), "backend",
              "dask is not installed; pip install 'insim[dask]'")


def _importable(module: str) -> bool:
    """Whether ``module`` can be imported (without importing it)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # ValueError: sys.modules[module] is None
        return False


def workers(n_jobs: int, dask_address: str | None) -> int:
    """The number of workers a study uses: ``n_jobs``, capped at the machine's cores for a
    local run (:func:`os.cpu_count`; -1 = all cores stays -1). An existing dask cluster
    (``dask_address``) has its own workers and is not capped. Results do not depend on it."""
    cores = os.cpu_count() or 1
    return n_jobs if dask_address or n_jobs <= cores else cores


def check_work(seeds: int, n_models: int, samples: int, what: str) -> None:
    """Refuse a study of more than :data:`MAX_FILTER_STEPS` filter steps (runs x models x
    IMU samples); ``what`` says where the samples come from."""
    steps = float(seeds) * n_models * samples
    check(steps <= MAX_FILTER_STEPS, "seeds",
          f"{seeds} runs x {n_models} models x {samples} IMU samples ({what}) = {steps:.3g} filter "
          f"steps, more than the limit of {MAX_FILTER_STEPS:g} (about 300 core-hours); use fewer "
          "seeds or a shorter flight, or split the study")


@functools.cache
def _schema() -> DictConfig:
    """The schema as an OmegaConf node, made once (a merge copies it)."""
    return OmegaConf.structured(Config)


def typed(cfg: Any) -> DictConfig:
    """Merge a composed config into the schema: unknown keys and bad types become errors.

    The config is merged as plain data: Hydra composes onto the schema already, but a key
    added with ``+key=value`` is forced into its typed node, which a typed merge would keep.
    """
    try:
        if isinstance(cfg, DictConfig):
            cfg = OmegaConf.to_container(cfg, resolve=False)
        tree = {k: v for k, v in cfg.items() if k != "hydra"}
        _check_shape(_schema(), tree)
        merged = OmegaConf.merge(_schema(), tree)
    except OmegaConfBaseException as e:
        if isinstance(e, ConfigKeyError) and e.full_key:
            raise ConfigError(unknown_key(str(e.full_key))) from None
        message = describe(e)
        raise ConfigError(message if message.startswith("`") else f"`config`: {message}") from None
    try:
        OmegaConf.resolve(merged)
    except OmegaConfBaseException as e:  # name the key whose interpolation fails
        message = describe(e)
        if not message.startswith("`"):
            message = f"`{_failing_interpolation(merged) or 'config'}`: {message}"
        raise ConfigError(message) from None
    return typing.cast(DictConfig, merged)


def _check_shape(schema: DictConfig, tree: Mapping, prefix: str = "") -> None:
    """A mapping where the schema has a list, or anything else where it has a mapping, is a
    ConfigError naming the key (OmegaConf's merge would name none); interpolations pass."""
    for k, v in tree.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if k not in schema or (isinstance(v, str) and v.startswith("${")) or v is None:
            continue
        node = schema._get_node(k)
        if isinstance(node, ListConfig) and isinstance(v, Mapping):
            fail(key, f"must be a list, got a mapping {plain(v)!r}")
        if isinstance(node, DictConfig):
            if not isinstance(v, Mapping):
                fail(key, f"must be a mapping of keys, got {v!r}")
            _check_shape(node, v, key)


def unknown_key(key: str) -> str:
    """"`key`: is not a key of insim", with the key of the same level nearest to it suggested
    when one is at most two edits away (ties go to the name of the same length)."""
    parent, _, word = key.rpartition(".")
    node = OmegaConf.select(_schema(), parent) if parent else _schema()
    names = [str(n) for n in node.keys()] if isinstance(node, DictConfig) else []

    def edits(a: str, b: str) -> int:
        row = list(range(len(b) + 1))
        for i, ca in enumerate(a, 1):
            prev, row[0] = row[0], i
            for j, cb in enumerate(b, 1):
                prev, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, prev + (ca != cb))
        return row[-1]

    best = min(names, key=lambda n: (edits(word, n), abs(len(n) - len(word))), default=None)
    near = best is not None and edits(word, best) <= 2
    return f"`{key}`: is not a key of insim" + (f" (did you mean `{parent + '.' if parent else ''}{best}`?)"
                                                 if near else "")


def _failing_interpolation(node: Any, prefix: str = "") -> str | None:
    """The dotted key of the first value of the DictConfig ``node`` (at ``prefix``) whose
    interpolation cannot be resolved."""
    for k in node:
        key = f"{prefix}.{k}" if prefix else str(k)
        if OmegaConf.is_interpolation(node, k):
            try:
                node[k]
            except OmegaConfBaseException:
                return key
        elif isinstance(node._get_node(k), DictConfig):
            found = _failing_interpolation(node[k], key)
            if found:
                return found
    return None


def validate(cfg: Any, given: Iterable[str] | None = None) -> StudySpec:
    """Check a composed configuration and build the :class:`StudySpec` it describes.

    Every key is checked in every experiment, used or not (the survey flight's keys with
    ``trajectory=file``, ``data`` and ``export`` outside a replay or an export); the files a
    study reads (a trajectory file, a replay's logs) are read here, before any work; and the
    study's size is bounded (:func:`check_work`). ``n_jobs`` above the machine's cores is
    capped (:func:`workers`; the CLI says so).

    ``given``: the dotted keys the user gave (on the command line or in their own experiment
    file; :func:`insim.experiments.cli.given_keys`), in order; None (plain Python) means none
    was given explicitly. A replay refuses a given simulation key
    (:data:`~insim.experiments.config_groups.REPLAY_SIMULATION_KEYS`), and some keys act in a
    replay only when given (:data:`~insim.experiments.config_groups.REPLAY_GIVEN_KEYS`:
    ``gnss.rate_hz`` decimates the log's epochs, ``gnss.sd_*_m`` replace the file's sds);
    see :class:`~insim.experiments.config_groups.GnssConf`.
    """
    return validate_typed(typed(cfg), given)


def validate_typed(c: DictConfig, given: Iterable[str] | None = None) -> StudySpec:
    """:func:`validate` of a configuration already merged into the schema (:func:`typed`)."""
    given = list(given or ())
    check_run_options(c)
    notes: list[str] = []
    if c.kind == "replay":
        groups.check_replay_keys(given)
        if c.data.scenario:
            c = copy.deepcopy(c)  # the recorded defaults go into a copy, not the caller's config
            notes = _recorded_defaults(c, given)
    trajectory = groups.trajectory_spec(c.trajectory)
    imu_spec = groups.imu_spec(c.imu)
    tuning = groups.tuning_spec(c.tuning, c.imu)
    gnss_spec = groups.gnss_spec(c.gnss)
    nav_sd = groups.nav_sd(c.init)
    groups.check_filter(c.filter)
    groups.check_metrics(c.metrics)
    groups.check_data(c.data)
    export = groups.export_options(c.export)
    camera = groups.camera_spec(c.camera)
    solutions_format = groups.check_solutions(c.solutions)

    # rules between groups
    rate = c.imu.rate_hz
    _within_imu_rate(c, "gnss.rate_hz", "filter.cov_rate_hz", "metrics.rate_hz")
    if trajectory.kind == "survey_strips" and c.kind != "replay":
        duration = c.trajectory.duration_s
        check(c.metrics.skip_s < duration, "metrics.skip_s",
              f"must be less than trajectory.duration_s ({duration}), got {c.metrics.skip_s}")
    if c.kind != "replay":
        check(c.gnss.sd_scale == 1.0, "gnss.sd_scale",
              "scales a replayed log's GNSS standard deviations and must be 1 in a simulation (set "
              f"gnss.sd_n_m / sd_e_m / sd_d_m: they are the simulated noise and the filter's R), "
              f"got {c.gnss.sd_scale}")

    library = plain(c.model)
    models = groups.filter_models(list(c.models), library, tuning, nav_sd, float(c.gnss.lever_arm_sd_m))
    compare = groups.comparisons(c.compare, models, library)

    spec = ScenarioSpec(trajectory, float(rate), imu_spec, gnss_spec, nav_sd=nav_sd,
                        lever_arm_sd=float(c.gnss.lever_arm_sd_m))
    replay = None
    if c.kind == "replay":
        check(c.seeds == 1, "seeds", "must be 1 for a replay (a log is one realisation)")
        replay, samples, warnings = groups.replay_spec(c.data, rate, c.gnss, c.metrics.skip_s, given)
        notes += warnings
        what = "the log"
    elif trajectory.kind == "file":
        try:
            flight = trajectory.build()
        except ValueError as e:
            fail("trajectory.path", str(e))
        span = flight.end_time - flight.start_time
        check(c.metrics.skip_s < span, "metrics.skip_s",
              f"must be less than the trajectory file's span ({span:.6g} s), got {c.metrics.skip_s}")
        samples, what = int(span * rate), "the trajectory file"
    else:
        samples, what = int(c.trajectory.duration_s * rate), "trajectory.duration_s x imu.rate_hz"
    if c.kind == "export":
        check(c.export.run < c.seeds, "export.run",
              f"must be less than seeds ({c.seeds}), got {c.export.run}")
        _within_imu_rate(c, "export.reference_rate_hz")
    else:
        check_work(int(c.seeds), len(models), samples, what)
    if camera is not None:
        check(c.kind != "replay", "camera",
              "is not used by a replay (a log has no exposures); use camera=none")
        if c.kind == "montecarlo":
            _camera_on_flight(camera, spec, float(c.metrics.skip_s))
        else:
            camera = None   # an export writes the flight's data, not its images
    return StudySpec(
        name=c.name, scenario=spec, models=models, seed=int(c.seed), seeds=int(c.seeds),
        compare=compare, skip_s=float(c.metrics.skip_s),
        cov_every=max(1, int(round(rate / c.filter.cov_rate_hz))),
        n_jobs=workers(int(c.n_jobs), c.dask_address), backend=c.backend, dask_address=c.dask_address,
        figures=bool(c.figures), progress=bool(c.progress), figure_runs=int(c.figure_runs),
        config=_fingerprinted(plain(c), replay, given), kind=c.kind, replay=replay,
        export=export if c.kind == "export" else None,
        exclude_inconsistent=bool(c.metrics.exclude_inconsistent), rate_hz=float(c.metrics.rate_hz),
        smoother=bool(c.smoother),
        imu_datasheet={"rate_hz": rate, "gyro": dict(c.imu.gyro), "accel": dict(c.imu.accel)},
        notes=notes, camera=camera, solutions_format=solutions_format, tree=plain(c), given=given)


def _within_imu_rate(c: DictConfig, *keys: str) -> None:
    """Rates that must not exceed ``imu.rate_hz`` (a rule between groups)."""
    for key in keys:
        value = OmegaConf.select(c, key)
        check(value <= c.imu.rate_hz, key, f"must not exceed imu.rate_hz ({c.imu.rate_hz}), got {value}")


def _camera_on_flight(camera, scenario_spec: ScenarioSpec, skip_s: float) -> None:
    """Check a camera study's exposures on its flight (rules between ``camera``,
    ``trajectory`` and ``metrics``): at least one in the scored window, strips above the
    terrain, the map grid covering them (:func:`~insim.experiments.config_groups.check_crs_area`).
    Their geometry is what the runs use, computed here
    and kept in the disk cache (:func:`insim.analysis.georef.scoring.cached_geometry`), so a
    warm command checks its camera without building its flight."""
    from ..analysis.georef import scoring
    from ..simulation.scenario import trajectory_for, trajectory_source

    try:
        geo = scoring.cached_geometry(lambda: trajectory_for(scenario_spec), camera, skip_s,
                                      repr(scenario_spec.trajectory), trajectory_source(scenario_spec))
    except ValueError as e:
        message = str(e)
        if message.startswith("`camera` gives no exposure"):
            what = f"camera.interval_s = {camera.trigger.interval_s:g} s" if camera.trigger.interval_s \
                is not None else f"a forward overlap of {camera.trigger.forward_overlap * 100:g} %"
            fail("camera", f"gives no exposure in the scored window ({what}, after metrics.skip_s = "
                           f"{skip_s:g} s, on the straight strips of the flight, none in turns): fly a "
                           "longer flight or more strips, or score earlier")
        if message.startswith("`epsg`"):
            fail("camera.crs", message.split(" ", 1)[1])
        fail("camera.terrain_height_m" if "terrain" in message else "camera",
             message.replace("`terrain_height_m` must", "the terrain must"))
    if camera.epsg is not None:
        groups.check_crs_area(camera.epsg, geo.eo.lla)


def _recorded_defaults(c: DictConfig, given: list[str]) -> list[str]:
    """A replay of an insim export (``data.scenario``) replays as it was recorded: the
    scenario's IMU rate and IMU datasheet (the filter's tuning) are the replay's defaults,
    set into ``c`` here; keys given on the command line or in an experiment file win, and
    the returned notes say which (the lever arm follows the same rule in
    :func:`insim.experiments.config_groups.replay_spec`)."""
    groups.imu_spec(c.imu)  # the values being replaced are checked like any other
    meta = groups.scenario_meta(c.data.scenario)
    notes = []
    recorded_rate = float(meta["imu_rate_hz"])
    if "imu.rate_hz" in given:
        if abs(float(c.imu.rate_hz) - recorded_rate) > 1e-6 * recorded_rate:
            fail("imu.rate_hz", f"must match the exported scenario's {recorded_rate:g} Hz (the log's "
                 f"rate), got {c.imu.rate_hz:g}")
    else:
        c.imu.rate_hz = recorded_rate
    datasheet = meta.get("imu") or {}
    sensor_keys = [k for k in given if k.startswith("imu.") and k != "imu.rate_hz"]
    if datasheet.get("gyro") and datasheet.get("accel"):
        if sensor_keys:
            shown = ", ".join(sorted(sensor_keys)[:3]) + (" ..." if len(sensor_keys) > 3 else "")
            notes.append(f"replay of {c.data.scenario}: the filter is tuned with the IMU "
                         f"datasheet given ({shown}), not the one the scenario recorded")
        else:
            for sensor in ("gyro", "accel"):
                for key, value in datasheet[sensor].items():
                    check(key in c.imu[sensor], "data.scenario",
                          f"{c.data.scenario}: `imu.{sensor}.{key}` is not an IMU datasheet key")
                    c.imu[sensor][key] = value
            notes.append(f"replay of {c.data.scenario}: tuned with the IMU datasheet it recorded "
                         f"({recorded_rate:g} Hz); give imu=... or imu.* to tune otherwise")
    init_given = [k for k in given if groups.key_in(k, ("init",))]
    if meta.get("init_sd") and not init_given:
        for key, value in meta["init_sd"].items():
            c.init[key] = value
    elif meta.get("init_sd"):
        notes.append(f"replay of {c.data.scenario}: the filter's initial sds are the ones given "
                     f"({', '.join(sorted(init_given)[:3])}), not the recorded ones")
    if "lever_arm_sd_m" in meta and not groups.key_in("gnss.lever_arm_sd_m", given):
        c.gnss.lever_arm_sd_m = meta["lever_arm_sd_m"]
    whole = c.data.start_s is None and c.data.end_s is None
    if "skip_s" in meta and whole and not groups.key_in("metrics.skip_s", given):
        c.metrics.skip_s = meta["skip_s"]   # the whole scenario: score what the direct run scored
    return notes


def _fingerprinted(cfg: dict, replay, given: list[str]) -> dict:
    """The configuration ``cfg`` (all of it) as :func:`insim.experiments.study.fingerprint` hashes it.

    Keys left out where they do not act, so studies made before they existed keep their
    fingerprints: ``camera`` of ``kind: none``, ``gnss.sd_scale`` at its default of 1, the
    velocity keys of a simulation without velocities, and a replay's ``gnss.velocity`` null
    and its ``sd_vel_*`` (the file's sds unless given, see ``_replay``). Added: for a replay,
    what the given keys made of it that the values alone do not say (``_replay``: the
    decimation rate, the replacing sds, a lever arm given over a ``data.scenario``'s; a replay
    with ``gnss.sd_n_m=0.03`` given is not one with the file's sds); and ``_files``, the size
    and mtime of the files the study reads (a replay's logs, a trajectory file), so a changed
    file changes the fingerprint instead of reusing stale results."""
    cfg = dict(cfg)
    if cfg["camera"]["kind"] == "none":
        del cfg["camera"]
    g = cfg["gnss"]
    no_velocity = not g["velocity"] and replay is None   # a simulation without velocities
    cfg["gnss"] = {k: v for k, v in g.items()
                   if not (k == "sd_scale" and v == 1.0)
                   and not (k.startswith("sd_vel_") and (no_velocity or replay is not None))
                   and not (k == "velocity" and (no_velocity or v is None))}
    if replay is not None:
        extra: dict[str, Any] = {}
        if replay.gnss_rate_hz is not None:
            extra["gnss_rate_hz"] = replay.gnss_rate_hz
        if any(v is not None for v in replay.sd_ned):
            extra["sd_ned"] = list(replay.sd_ned)
        if any(v is not None for v in replay.sd_vel):
            extra["sd_vel"] = list(replay.sd_vel)
        if cfg["data"]["scenario"] and groups.key_in("gnss.lever_arm_m", given):
            extra["lever_arm_b"] = list(replay.lever_arm_b)
        if extra:
            cfg["_replay"] = extra
    paths = [replay.imu, replay.gnss, replay.reference] if replay is not None else []
    if cfg["trajectory"]["kind"] == "file" and cfg["trajectory"]["path"]:
        paths.append(str(resolve_path(cfg["trajectory"]["path"])))
    if paths := [p for p in paths if p]:
        cfg["_files"] = {p: [os.path.getsize(p), os.path.getmtime(p)] for p in paths}
    return cfg


__all__ = ["Config", "ConfigError", "SCHEMA_NAME", "describe", "typed", "validate", "validate_typed",
           "workers"]
