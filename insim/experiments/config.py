"""Configuration schemas, validation and conversion to library objects.

Hydra composes ``conf/``; this module checks the result against dataclass schemas (unknown
keys and wrong types are errors naming the key), checks ranges and cross-field rules, and
turns it into plain library objects (:class:`StudySpec`). Every problem is reported as a
:class:`ConfigError` whose message is one line naming the key, before any work starts.
Nothing here imports Hydra: the CLI and the studies pass an OmegaConf object or a dict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, make_dataclass
from typing import Any

import numpy as np
from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ..base import units
from ..base.sensors import DATASHEET_KEYS, ImuSpec
from ..navigation import error_state
from ..simulation.gnss import GnssSpec
from ..simulation.scenario import ScenarioSpec, TrajectorySpec
from .study import StudySpec


class ConfigError(ValueError):
    """A configuration problem; ``str()`` is one line naming the key."""


# --- schemas (datasheet units, as in conf/) -----------------------------------------------
@dataclass
class TrajectoryConf:
    kind: str = "survey_strips"
    duration_s: float = 3600.0
    lat_deg: float = 30.5
    lon_deg: float = 114.3
    height_m: float = 1000.0
    speed_mps: float = 70.0
    strip_length_m: float = 6000.0
    strip_spacing_m: float = 400.0
    n_strips: int = 6
    strip_heading_deg: float = 0.0
    bank_deg: float = 25.0
    roll_time_s: float = 4.0
    lead_in_s: float = 60.0
    climb_m: float = 0.0
    climb_rate_mps: float = 3.0
    pitch_trim_deg: float = 2.0
    path: str | None = None


def _sensor_schema(kind: str):
    """Schema of a triad's datasheet keys, derived from :data:`insim.imu.DATASHEET_KEYS`."""
    defaults = {"gm_tau_s": 3600.0}
    return make_dataclass(f"{kind.capitalize()}Conf",
                          [(k, float, field(default=defaults.get(k, 0.0)))
                           for k, _ in DATASHEET_KEYS[kind].values()])


GyroConf = _sensor_schema("gyro")
AccelConf = _sensor_schema("accel")


@dataclass
class ImuConf:
    rate_hz: float = 250.0
    gyro: GyroConf = field(default_factory=GyroConf)
    accel: AccelConf = field(default_factory=AccelConf)


@dataclass
class TuningConf:
    """Overrides of the IMU spec that the filter is tuned with (empty: same as the truth)."""

    gyro: dict = field(default_factory=dict)
    accel: dict = field(default_factory=dict)


@dataclass
class GnssConf:
    rate_hz: float = 1.0
    sd_n_m: float = 0.03
    sd_e_m: float = 0.03
    sd_d_m: float = 0.05
    gm_sd_n_m: float = 0.0
    gm_sd_e_m: float = 0.0
    gm_sd_d_m: float = 0.0
    gm_tau_s: float = 300.0
    lever_arm_m: list = field(default_factory=lambda: [0.3, 0.1, -1.2])
    lever_arm_sd_m: float = 0.02
    outages: list = field(default_factory=list)
    offset_s: float = 0.0


@dataclass
class InitConf:
    pos_sd_m: float = 0.1
    vel_sd_mps: float = 0.05
    roll_pitch_sd_deg: float = 0.01
    heading_sd_deg: float = 0.05


@dataclass
class FilterConf:
    cov_rate_hz: float = 10.0


@dataclass
class MetricsConf:
    skip_s: float = 300.0


@dataclass
class DataConf:
    """A recorded log for ``kind: replay`` (see :mod:`insim.datasets`)."""

    imu: str | None = None
    gnss: str | None = None
    reference: str | None = None
    scenario: str | None = None   # a scenario.yaml from experiment=export (files, init, lever arm)
    start_s: float | None = None
    end_s: float | None = None
    init: dict | None = None      # lat_deg, lon_deg, height_m, vel_{n,e,d}_mps, roll/pitch/heading_deg


@dataclass
class ExportConf:
    run: int = 0
    format: str = "text"          # text (KF-GINS) | csv
    reference_rate_hz: float = 10.0


@dataclass
class Config:
    """The whole experiment (the schema of ``conf/config.yaml`` after composition)."""

    kind: str = "montecarlo"
    name: str = MISSING
    seed: int = 0
    seeds: int = 20
    models: list = field(default_factory=lambda: ["m6", "m12", "m15"])
    compare: list = field(default_factory=lambda: [["m12", "m6"], ["m15", "m12"]])
    n_jobs: int = 2
    backend: str = "loky"
    dask_address: str | None = None
    figures: bool = True
    progress: bool = True
    figure_runs: int = 1
    trajectory: TrajectoryConf = field(default_factory=TrajectoryConf)
    imu: ImuConf = field(default_factory=ImuConf)
    gnss: GnssConf = field(default_factory=GnssConf)
    model: dict = field(default_factory=dict)
    tuning: TuningConf = field(default_factory=TuningConf)
    init: InitConf = field(default_factory=InitConf)
    filter: FilterConf = field(default_factory=FilterConf)
    metrics: MetricsConf = field(default_factory=MetricsConf)
    data: DataConf = field(default_factory=DataConf)
    export: ExportConf = field(default_factory=ExportConf)


KINDS = ("montecarlo", "replay", "export")
INIT_KEYS = ("lat_deg", "lon_deg", "height_m", "vel_n_mps", "vel_e_mps", "vel_d_mps", "roll_deg",
             "pitch_deg", "heading_deg")
BACKENDS = ("loky", "threading", "dask")


def _fail(key: str, message: str):
    raise ConfigError(f"`{key}`: {message}")


def _check(cond: bool, key: str, message: str):
    if not cond:
        _fail(key, message)


def typed(cfg: Any) -> DictConfig:
    """Merge a composed config into the schema: unknown keys and bad types become errors."""
    schema = OmegaConf.structured(Config)
    try:
        if not isinstance(cfg, DictConfig):
            cfg = OmegaConf.create(cfg)
        cfg = OmegaConf.masked_copy(cfg, [k for k in cfg.keys() if k != "hydra"]) \
            if "hydra" in cfg else cfg
        merged = OmegaConf.merge(schema, cfg)
        OmegaConf.resolve(merged)
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None) or "config"
        msg = str(e).splitlines()[0]
        raise ConfigError(f"`{key}`: {msg}") from None
    return merged


def validate(cfg: Any) -> StudySpec:
    """Check a composed configuration and build the :class:`StudySpec` it describes."""
    c = typed(cfg)
    _check(c.kind in KINDS, "kind", f"must be one of {', '.join(KINDS)}, got {c.kind!r}")
    _check(c.seeds >= 1, "seeds", f"must be at least 1, got {c.seeds}")
    _check(c.seed >= 0, "seed", f"must be non-negative, got {c.seed}")
    _check(c.n_jobs >= 1 or c.n_jobs == -1, "n_jobs", f"must be >= 1 or -1, got {c.n_jobs}")
    _check(c.backend in BACKENDS, "backend", f"must be one of {', '.join(BACKENDS)}, got {c.backend!r}")
    _check(c.figure_runs >= 0, "figure_runs", "must be non-negative")

    # trajectory
    t = c.trajectory
    _check(t.kind in ("survey_strips", "file"), "trajectory.kind",
           f"must be survey_strips or file, got {t.kind!r}")
    if t.kind == "file":
        _check(bool(t.path), "trajectory.path", "is required with trajectory=file")
        params = (("path", str(t.path)),)
    else:
        _check(0 < t.duration_s <= 48 * 3600, "trajectory.duration_s",
               f"must lie in (0, 172800] s, got {t.duration_s}")
        _check(50 <= t.speed_mps <= 300, "trajectory.speed_mps", f"must lie in [50, 300], got {t.speed_mps}")
        _check(0 < t.bank_deg < 60, "trajectory.bank_deg", f"must lie in (0, 60), got {t.bank_deg}")
        _check(-89 < t.lat_deg < 89, "trajectory.lat_deg", f"must lie in (-89, 89), got {t.lat_deg}")
        _check(t.n_strips >= 1, "trajectory.n_strips", "must be at least 1")
        _check(t.strip_length_m > 0, "trajectory.strip_length_m", "must be positive")
        _check(t.strip_spacing_m > 0, "trajectory.strip_spacing_m", "must be positive")
        _check(0.5 <= t.roll_time_s <= 30, "trajectory.roll_time_s", "must lie in [0.5, 30] s")
        _check(t.lead_in_s >= 0, "trajectory.lead_in_s", "must be non-negative")
        _check(-5 < t.pitch_trim_deg < 15, "trajectory.pitch_trim_deg", "must lie in (-5, 15)")
        if t.climb_m:
            _check(0 < t.climb_rate_mps < 20, "trajectory.climb_rate_mps", "must lie in (0, 20) m/s")
            _check(abs(t.climb_m) >= 30 * t.climb_rate_mps / 3, "trajectory.climb_m",
                   "too small for the climb rate (needs the 10 s ramps)")
        kw = OmegaConf.to_container(t)
        kw.pop("kind")
        kw.pop("path")
        params = tuple(sorted(kw.items()))

    # imu
    rate = c.imu.rate_hz
    _check(50 <= rate <= 2000, "imu.rate_hz", f"must lie in [50, 2000] Hz, got {rate}")
    for group in ("gyro", "accel"):
        for k, v in c.imu[group].items():
            _check(math.isfinite(v) and v >= 0, f"imu.{group}.{k}", f"must be finite and >= 0, got {v}")
        _check(c.imu[group].gm_tau_s > 0, f"imu.{group}.gm_tau_s", "must be positive")
    imu_spec = ImuSpec.from_datasheet(dict(c.imu.gyro), dict(c.imu.accel))

    # filter tuning = imu spec with overrides
    tuned = {}
    for group, schema in (("gyro", GyroConf), ("accel", AccelConf)):
        base = dict(c.imu[group])
        for k, v in dict(c.tuning[group]).items():
            if v is None:
                continue
            _check(k in schema.__dataclass_fields__, f"tuning.{group}.{k}",
                   f"unknown key; one of {', '.join(schema.__dataclass_fields__)}")
            _check(isinstance(v, int | float) and math.isfinite(v) and v >= 0,
                   f"tuning.{group}.{k}", f"must be a finite number >= 0, got {v!r}")
            base[k] = float(v)
        tuned[group] = base
    _check(tuned["gyro"]["gm_tau_s"] > 0, "tuning.gyro.gm_tau_s", "must be positive")
    _check(tuned["accel"]["gm_tau_s"] > 0, "tuning.accel.gm_tau_s", "must be positive")
    tuning = ImuSpec.from_datasheet(tuned["gyro"], tuned["accel"])

    # gnss
    g = c.gnss
    _check(g.rate_hz == 0 or 0.1 <= g.rate_hz <= 20, "gnss.rate_hz",
           f"must be 0 (no GNSS) or within [0.1, 20] Hz, got {g.rate_hz}")
    _check(g.rate_hz <= rate, "gnss.rate_hz", f"must not exceed imu.rate_hz ({rate}), got {g.rate_hz}")
    for k in ("sd_n_m", "sd_e_m", "sd_d_m"):
        _check(g[k] > 0, f"gnss.{k}", f"must be positive, got {g[k]}")
    for k in ("gm_sd_n_m", "gm_sd_e_m", "gm_sd_d_m", "lever_arm_sd_m", "offset_s"):
        _check(g[k] >= 0, f"gnss.{k}", f"must be non-negative, got {g[k]}")
    _check(g.gm_tau_s > 0, "gnss.gm_tau_s", "must be positive")
    _check(len(g.lever_arm_m) == 3 and all(isinstance(x, int | float) for x in g.lever_arm_m),
           "gnss.lever_arm_m", "must be three numbers (body forward, right, down; m)")
    outages = []
    for i, o in enumerate(g.outages):
        _check(len(o) == 2 and 0 <= o[0] < o[1], f"gnss.outages[{i}]",
               "must be [start_s, end_s] with start < end")
        outages.append((float(o[0]), float(o[1])))
    gnss_spec = GnssSpec(rate_hz=float(g.rate_hz), sd_ned=(g.sd_n_m, g.sd_e_m, g.sd_d_m),
                         gm_sd_ned=(g.gm_sd_n_m, g.gm_sd_e_m, g.gm_sd_d_m), gm_tau_s=g.gm_tau_s,
                         lever_arm_b=tuple(float(x) for x in g.lever_arm_m), outages=outages,
                         offset_s=g.offset_s)

    # initial errors, filter, metrics
    for k, v in c.init.items():
        _check(v >= 0, f"init.{k}", f"must be non-negative, got {v}")
    i = c.init
    rp, hd = i.roll_pitch_sd_deg * units.DEG, i.heading_sd_deg * units.DEG
    nav_sd = (i.pos_sd_m,) * 3 + (i.vel_sd_mps,) * 3 + (rp, rp, hd)
    _check(0 < c.filter.cov_rate_hz <= rate, "filter.cov_rate_hz",
           f"must lie in (0, imu.rate_hz = {rate}], got {c.filter.cov_rate_hz}")
    cov_every = max(1, int(round(rate / c.filter.cov_rate_hz)))
    duration = t.duration_s if t.kind == "survey_strips" else math.inf
    _check(0 <= c.metrics.skip_s < duration, "metrics.skip_s",
           f"must lie in [0, trajectory.duration_s), got {c.metrics.skip_s}")

    # models
    library = OmegaConf.to_container(c.model)
    _check(len(c.models) >= 1, "models", "must name at least one model")
    _check(len(set(c.models)) == len(c.models), "models", "lists a model twice")
    models = {}
    for name in c.models:
        _check(name in library, "models", f"unknown model {name!r}; defined: {', '.join(library)}")
        blocks = library[name]
        try:
            models[name] = error_state.build_model(
                name, [tuple(b) for b in blocks], tuning, nav_sd, g.lever_arm_sd_m)
        except (TypeError, ValueError) as e:
            _fail(f"model.{name}", str(e))
    compare = []
    for i_pair, pair in enumerate(c.compare):
        pair = list(pair)
        _check(len(pair) == 2, f"compare[{i_pair}]", "must be a pair [model_a, model_b]")
        if all(p in models for p in pair):
            compare.append(tuple(pair))
        else:
            _check(all(p in library for p in pair), f"compare[{i_pair}]",
                   f"unknown model in {pair}")

    spec = ScenarioSpec(TrajectorySpec(t.kind, params), float(rate), imu_spec, gnss_spec,
                        nav_sd=nav_sd, lever_arm_sd=float(g.lever_arm_sd_m))
    replay, export = None, None
    if c.kind == "replay":
        replay = _replay(c, rate)
    elif c.kind == "export":
        e = c.export
        _check(e.format in ("text", "csv"), "export.format", f"must be text or csv, got {e.format!r}")
        _check(0 <= e.run < c.seeds, "export.run", f"must lie in [0, seeds), got {e.run}")
        _check(0 < e.reference_rate_hz <= rate, "export.reference_rate_hz", "must lie in (0, imu.rate_hz]")
        export = dict(OmegaConf.to_container(e))
    if t.kind == "file" and c.kind != "replay":
        try:
            spec.trajectory.build()
        except ValueError as e:
            raise ConfigError(f"`trajectory.path`: {e}") from None
    return StudySpec(
        name=c.name, scenario=spec, models=models, seed=int(c.seed), seeds=int(c.seeds),
        compare=compare, skip_s=float(c.metrics.skip_s), cov_every=cov_every,
        n_jobs=int(c.n_jobs), backend=c.backend, dask_address=c.dask_address,
        figures=bool(c.figures), progress=bool(c.progress), figure_runs=int(c.figure_runs),
        config=_with_file_stamps(OmegaConf.to_container(c), replay), kind=c.kind, replay=replay,
        export=export,
        imu_datasheet={"rate_hz": rate, "gyro": dict(c.imu.gyro), "accel": dict(c.imu.accel)})


def _replay(c, rate):
    """Check a replay's files (before any work) and build its ReplaySpec."""
    from ..formats.logs import DataError, read_log, read_scenario_yaml
    from ..simulation.replay import ReplaySpec

    d = c.data
    imu_path, gnss_path, ref_path, init = d.imu, d.gnss, d.reference, d.init
    lever = tuple(float(x) for x in c.gnss.lever_arm_m)
    if d.scenario:
        try:
            meta = read_scenario_yaml(d.scenario)
        except (DataError, OSError, ValueError) as e:
            _fail("data.scenario", str(e))
        files = meta.get("files", {})
        imu_path = imu_path or files.get("imu")
        gnss_path = gnss_path or files.get("gnss")
        ref_path = ref_path or files.get("reference")
        init = init or meta.get("init")
        lever = tuple(float(x) for x in meta.get("lever_arm_m", lever))
        _check(abs(meta.get("imu_rate_hz", rate) - rate) <= 1e-6 * rate, "imu.rate_hz",
               f"must match the exported scenario's {meta.get('imu_rate_hz')} Hz")
    _check(bool(imu_path), "data.imu", "is required for a replay (or give data.scenario)")
    _check(bool(gnss_path), "data.gnss", "is required for a replay (or give data.scenario)")
    if c.seeds != 1:
        _fail("seeds", "must be 1 for a replay (a log is one realisation)")
    init_t = None
    if init:
        missing = [k for k in INIT_KEYS if k not in init]
        _check(not missing, "data.init", f"needs {', '.join(INIT_KEYS)}; missing {', '.join(missing)}")
        x = [float(init[k]) for k in INIT_KEYS]
        init_t = (np.radians(x[0]), np.radians(x[1]), x[2], x[3], x[4], x[5],
                  np.radians(x[6]), np.radians(x[7]), np.radians(x[8]))
    elif not ref_path:
        _fail("data.init", "is required when no data.reference is given")
    spec = ReplaySpec(str(imu_path), str(gnss_path), str(ref_path) if ref_path else None,
                      d.start_s, d.end_s, init_t, float(rate), lever)
    try:
        read_log(spec.imu, spec.gnss, spec.reference, spec.start_s, spec.end_s, spec.rate_hz)
    except DataError as e:  # name the key of the file the message is about
        msg = str(e)
        key = next((k for k, p in (("data.imu", spec.imu), ("data.gnss", spec.gnss),
                                   ("data.reference", spec.reference)) if p and msg.startswith(p)),
                   "data")
        _fail(key, msg)
    return spec


def _with_file_stamps(cfg: dict, replay) -> dict:
    """Add the size and mtime of a replay's files, so a changed file invalidates its results."""
    if replay is None:
        return cfg
    import os

    cfg = dict(cfg)
    cfg["_files"] = {p: [os.path.getsize(p), os.path.getmtime(p)]
                     for p in (replay.imu, replay.gnss, replay.reference) if p}
    return cfg


__all__ = ["Config", "ConfigError", "validate", "typed"]
