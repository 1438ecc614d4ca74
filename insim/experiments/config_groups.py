"""The configuration groups: each group's schema (``*Conf``) and, after it, its validator.

A schema gives every key of its group of ``conf/`` its type and default (datasheet units, as
in the YAML files); the validator checks a typed node of the group and builds its library
object. Ranges of values that become library objects (survey flight, IMU datasheet, GNSS) are
checked once, by the library's constructors, and :func:`library_object` turns their
:class:`ValueError` ("`speed_mps` must lie in ...") into a :class:`ConfigError` naming the key
("`trajectory.speed_mps`: must lie in ..."); the other keys (IMU rate, initial-error sigmas,
rates of the filter and of an export) are checked here, against this module's bounds. Every
float must be finite and within a physical range (:func:`bounded`); a key that may be null
says so in its type (``float | None``) or, typed ``Any``, in its field's metadata
(:func:`value_kind`, read by the tests that feed every key bad values). Rules between groups
are applied by :func:`insim.experiments.config.validate`.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import re
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, make_dataclass
from typing import Any, NoReturn, TypeVar

import numpy as np
from omegaconf import DictConfig, ListConfig, OmegaConf

from ..base import units
from ..base.sensors import DATASHEET_KEYS, ImuSpec, SensorSpec, sensor_from_datasheet
from ..formats import logs
from ..navigation import error_state
from ..simulation.gnss import GnssSpec
from ..simulation.scenario import TrajectorySpec
from ..simulation.survey import SurveyParams

T = TypeVar("T")


# --- errors -----------------------------------------------------------------------------
class ConfigError(ValueError):
    """A configuration problem; ``str()`` is one line naming the key."""


def fail(key: str, message: str) -> NoReturn:
    """Raise a :class:`ConfigError` "`key`: message"."""
    raise ConfigError(f"`{key}`: {message}")


def check(condition: bool, key: str, message: str) -> None:
    """Raise a :class:`ConfigError` "`key`: message" unless ``condition``."""
    if not condition:
        fail(key, message)


def finite(value) -> bool:
    """Whether ``value`` is a finite real number (not a bool)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def shown(value) -> str:
    """A value as a message shows it: numbers as they print (``1e+300``), the rest as repr."""
    return str(value) if isinstance(value, numbers.Real) and not isinstance(value, bool) else repr(value)


def bounded(key: str, value, lo: float, hi: float, unit: str = "", lo_open: bool = False) -> None:
    """Raise a :class:`ConfigError` unless ``value`` is a finite number (not a bool) in
    [lo, hi], or (lo, hi] with ``lo_open``: "`key`: must lie in [lo, hi] unit, got value"."""
    ok = finite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    check(ok, key, f"must lie in {'(' if lo_open else '['}{lo:g}, {hi:g}]{' ' + unit if unit else ''}, "
                   f"got {shown(value)}")


def up_to(key: str, value, hi: float, unit: str, positive: bool = False) -> None:
    """Raise a :class:`ConfigError` unless ``value`` is finite and non-negative (with ``positive``:
    positive), "`key`: must be finite and non-negative, got value", and at most ``hi`` ``unit``
    (:func:`bounded`'s message)."""
    sign = "positive" if positive else "non-negative"
    check(finite(value) and (value > 0 if positive else value >= 0), key,
          f"must be finite and {sign}, got {value}")
    bounded(key, value, 0, hi, unit, lo_open=positive)


def value_kind(kind: str, **details) -> dict:
    """Field metadata saying what a key typed ``Any`` holds (for readers of the schema, such as
    the tests that feed every numeric key bad values): ``kind`` is ``number`` (with
    ``null=True``: or null), ``bool``, ``vector`` (``length`` numbers), ``pairs`` (a list of
    [start, end] pairs) or ``record`` (a mapping of the numbers ``keys``, or null)."""
    return {"value": {"kind": kind, **details}}


def plain(node) -> Any:
    """An OmegaConf node as plain Python data (dicts, lists, values); any other value as it is."""
    return OmegaConf.to_container(node) if isinstance(node, DictConfig | ListConfig) else node


def describe(error: BaseException) -> str:
    """One line for an error of OmegaConf, or of Hydra composing a configuration (whose cause
    is OmegaConf's): "`key`: message" when the error names a key, else the message."""
    cause: BaseException | None = error
    while cause is not None:
        key = getattr(cause, "full_key", None)
        if key:
            return f"`{key}`: {str(cause).splitlines()[0]}"
        cause = cause.__cause__
    return " ".join(str(error).split())[:400]


_LIBRARY_MESSAGE = re.compile(r"`(?P<name>(?P<base>[^`\[]+)(?P<index>\[\d+\])?)` (?P<text>.*)", re.S)


def library_object(prefix: str, build: Callable[[], T], keys: Mapping[str, str] | None = None,
                   shown: Mapping[str, Any] | None = None) -> T:
    """Call the library constructor ``build``; re-raise its ValueError as a ConfigError.

    The library's message starts with the parameter's name in backticks ("`name` must ...").
    The key named instead is ``keys[name]``, else ``keys[base] + index`` for ``base[i]``, else
    ``prefix.name``. When the message ends in ", got <value>" and ``shown`` has the key, the
    value shown is ``shown[key]``: the configuration's value in its own units, not the
    library's SI value.
    """
    try:
        return build()
    except ValueError as e:
        message = " ".join(str(e).split())
        m = _LIBRARY_MESSAGE.fullmatch(message)
        if m is None:
            fail(prefix, message)
        keys = keys or {}
        name, base, index = m["name"], m["base"], m["index"] or ""
        if name in keys:
            key = keys[name]
        elif base in keys:
            key = keys[base] + index
        else:
            key = f"{prefix}.{name}"
        text = m["text"]
        if shown and key in shown and isinstance(shown[key], numbers.Real) and ", got " in text:
            text = f"{text.rpartition(', got ')[0]}, got {shown[key]}"
        raise ConfigError(f"`{key}`: {text}") from None


# --- trajectory -------------------------------------------------------------------------
TRAJECTORY_KINDS = ("survey_strips", "file")

_SURVEY_TYPES = typing.get_type_hints(SurveyParams)
TrajectoryConf = make_dataclass(
    "TrajectoryConf",
    [("kind", str, field(default="survey_strips"))]
    + [(f.name, _SURVEY_TYPES[f.name], field(default=f.default)) for f in fields(SurveyParams)]
    + [("path", str | None, field(default=None))],
    namespace={"__doc__": "``trajectory``: ``kind``, the survey flight's parameters (derived from "
                          ":class:`~insim.simulation.survey.SurveyParams`, their one definition) "
                          "and the CSV ``path`` of ``kind: file``."},
)


def trajectory_spec(t) -> TrajectorySpec:
    """Check ``trajectory`` and describe it as a :class:`TrajectorySpec`. The survey
    parameters are checked for ``kind: file`` too (they are unused there)."""
    check(t.kind in TRAJECTORY_KINDS, "trajectory.kind",
          f"must be {' or '.join(TRAJECTORY_KINDS)}, got {t.kind!r}")
    survey = {f.name: t[f.name] for f in fields(SurveyParams)}
    library_object("trajectory", lambda: SurveyParams(**survey))
    if t.kind == "file":
        check(bool(t.path), "trajectory.path", "is required with trajectory=file")
        return TrajectorySpec("file", (("path", str(t.path)),))
    return TrajectorySpec("survey_strips", tuple(sorted(survey.items())))


# --- imu --------------------------------------------------------------------------------
def _sensor_schema(kind: str):
    """Schema of a triad's datasheet keys, derived from :data:`DATASHEET_KEYS`; the defaults
    are :class:`SensorSpec`'s (no errors, ``gm_tau_s`` 3600 s)."""
    si_default = dataclasses.asdict(SensorSpec())
    return make_dataclass(f"{kind.capitalize()}Conf",
                          [(k, float, field(default=si_default[si] / u))
                           for si, (k, u) in DATASHEET_KEYS[kind].items()])


GyroConf = _sensor_schema("gyro")
AccelConf = _sensor_schema("accel")
IMU_RATE_HZ = (50, 2000)


@dataclass
class ImuConf:
    """``imu``: sample rate and datasheet of the IMU (the truth; default: no errors)."""

    rate_hz: float = 250.0
    # (a schema made by make_dataclass is a variable to a type checker, a type to OmegaConf)
    gyro: GyroConf = field(default_factory=GyroConf)  # type: ignore[valid-type]
    accel: AccelConf = field(default_factory=AccelConf)  # type: ignore[valid-type]


def _sensor(kind: str, values: dict, tuned=()) -> SensorSpec:
    """A triad's SensorSpec from datasheet ``values``; errors name the key (``tuning.<kind>.<key>``
    for a datasheet key of ``tuned``, else ``imu.<kind>.<key>``) and show the datasheet value."""
    key = {k: f"{'tuning' if k in tuned else 'imu'}.{kind}.{k}" for k, _ in DATASHEET_KEYS[kind].values()}
    keys = {**key, **{si: key[k] for si, (k, _) in DATASHEET_KEYS[kind].items()}}
    shown = {key[k]: v for k, v in values.items()}
    return library_object(f"imu.{kind}", lambda: sensor_from_datasheet(kind, values), keys, shown)


def imu_spec(imu) -> ImuSpec:
    """Check ``imu`` and build the true IMU's :class:`ImuSpec` (SI)."""
    bounded("imu.rate_hz", imu.rate_hz, *IMU_RATE_HZ, "Hz")
    return ImuSpec(*(_sensor(kind, dict(imu[kind])) for kind in ("gyro", "accel")))


# --- tuning -----------------------------------------------------------------------------
def _tuning_schema(kind: str):
    """The datasheet keys of a triad, all None (= the imu value). Typed Any, not float, so a
    value is stored as written (60 stays 60) and run fingerprints stay what they were; the
    library checks that it is a finite number."""
    return make_dataclass(f"{kind.capitalize()}TuningConf",
                          [(k, Any, field(default=None, metadata=value_kind("number", null=True)))
                           for k, _ in DATASHEET_KEYS[kind].values()])


GyroTuningConf = _tuning_schema("gyro")
AccelTuningConf = _tuning_schema("accel")


@dataclass
class TuningConf:
    """``tuning``: the IMU spec the filter is tuned with is ``imu`` with every non-null value
    here instead (all null: tuned to the truth)."""

    gyro: GyroTuningConf = field(default_factory=GyroTuningConf)  # type: ignore[valid-type]
    accel: AccelTuningConf = field(default_factory=AccelTuningConf)  # type: ignore[valid-type]


def tuning_spec(tuning, imu) -> ImuSpec:
    """The filter's :class:`ImuSpec`: ``imu`` with the overrides of ``tuning``."""
    triads = []
    for kind in ("gyro", "accel"):
        overrides = {k: v for k, v in dict(tuning[kind]).items() if v is not None}
        triads.append(_sensor(kind, {**dict(imu[kind]), **overrides}, overrides))
    return ImuSpec(*triads)


# --- gnss -------------------------------------------------------------------------------
@dataclass
class GnssConf:
    """``gnss``: antenna-position measurements (default: preset ``ppk``).

    In a simulation: epochs every ``1 / rate_hz`` from the start (plus ``offset_s``), white
    noise of sd ``sd_{n,e,d}_m`` (the filter's R is the same sds) plus an optional
    Gauss-Markov error (``gm_*``), outages ``[[start_s, end_s], ...]`` (s from the start,
    half-open: an epoch at ``start_s`` is dropped, one at ``end_s`` kept); ``sd_scale``
    must be 1 there (set the sds themselves: they are both the noise and R).

    In a replay (``kind: replay``) the epochs, positions and sds are the log's, and:
    ``outages`` remove the log's epochs by the same rule (s from the first replayed IMU
    sample); ``rate_hz``, when given, decimates them (the first epoch at or after every
    multiple of ``1 / rate_hz`` from that sample; not above the log's own rate); each of
    ``sd_{n,e,d}_m`` given replaces the file's sd of that axis; ``sd_scale`` multiplies the
    sds used (R = (sd_scale * sd)^2, sd_scale in (0, 1000]); ``lever_arm_m`` given replaces a
    ``data.scenario``'s lever arm; ``lever_arm_sd_m`` is the filter's initial lever-arm sd.
    ``gm_sd_*``, ``gm_tau_s`` and ``offset_s`` are simulation keys, errors when given to a
    replay (:data:`REPLAY_SIMULATION_KEYS`). "Given" means on the command line or in your own
    experiment file, not a schema default or insim's presets.

    Velocity (``velocity``, ``sd_vel_{n,e,d}_mps``): in a simulation ``velocity: true``
    adds the antenna velocity to every epoch with white noise of those sds (also the
    filter's R), and the filter updates position and velocity together; null or false:
    positions only. In a replay null uses the GNSS file's velocity columns when it has them,
    true requires them, false ignores them; each ``sd_vel_*`` given replaces the file's sd of
    that axis, and ``sd_scale`` multiplies them as it does the position sds.
    """

    rate_hz: float = 1.0
    sd_n_m: float = 0.03
    sd_e_m: float = 0.03
    sd_d_m: float = 0.05
    sd_scale: float = 1.0
    gm_sd_n_m: float = 0.0
    gm_sd_e_m: float = 0.0
    gm_sd_d_m: float = 0.0
    gm_tau_s: float = 300.0
    lever_arm_m: list = field(default_factory=lambda: [0.3, 0.1, -1.2],
                              metadata=value_kind("vector", length=3))
    lever_arm_sd_m: float = 0.02
    outages: list = field(default_factory=list, metadata=value_kind("pairs"))
    offset_s: float = 0.0
    velocity: bool | None = None
    sd_vel_n_mps: float = 0.02
    sd_vel_e_mps: float = 0.02
    sd_vel_d_mps: float = 0.04


LEVER_ARM_SD_M = (0.0, 10.0)
"""Range of ``gnss.lever_arm_sd_m`` (the sd of the true lever arm about the nominal), m."""
SD_SCALE = (0.0, 1000.0)
"""Range of ``gnss.sd_scale`` (open below: a zero sd is no measurement model)."""


_GNSS_KEYS = {
    **{f"sd_ned[{i}]": f"gnss.sd_{axis}_m" for i, axis in enumerate("ned")},
    **{f"gm_sd_ned[{i}]": f"gnss.gm_sd_{axis}_m" for i, axis in enumerate("ned")},
    **{f"sd_vel_ned[{i}]": f"gnss.sd_vel_{axis}_mps" for i, axis in enumerate("ned")},
    "lever_arm_b": "gnss.lever_arm_m",
}
"""Config key of each :class:`GnssSpec` parameter whose name differs."""


def gnss_spec(g) -> GnssSpec:
    """Check ``gnss`` and build its :class:`GnssSpec` (``lever_arm_sd_m`` is checked here: it
    goes to the scenario, not the spec)."""
    spec = library_object("gnss", lambda: GnssSpec(
        rate_hz=float(g.rate_hz), sd_ned=(g.sd_n_m, g.sd_e_m, g.sd_d_m),
        gm_sd_ned=(g.gm_sd_n_m, g.gm_sd_e_m, g.gm_sd_d_m), gm_tau_s=g.gm_tau_s,
        lever_arm_b=plain(g.lever_arm_m), outages=plain(g.outages),
        offset_s=g.offset_s, velocity=bool(g.velocity),
        sd_vel_ned=(g.sd_vel_n_mps, g.sd_vel_e_mps, g.sd_vel_d_mps)), _GNSS_KEYS)
    up_to("gnss.lever_arm_sd_m", g.lever_arm_sd_m, LEVER_ARM_SD_M[1], "m")
    bounded("gnss.sd_scale", g.sd_scale, *SD_SCALE, lo_open=True)
    return spec


# --- initial errors, filter, metrics ------------------------------------------------------
@dataclass
class InitConf:
    """``init``: sd of the initial navigation errors (the truth is perturbed; P0 matches)."""

    pos_sd_m: float = 0.1
    vel_sd_mps: float = 0.05
    roll_pitch_sd_deg: float = 0.01
    heading_sd_deg: float = 0.05


@dataclass
class FilterConf:
    """``filter``: covariance propagation rate (and at every update)."""

    cov_rate_hz: float = 10.0


@dataclass
class MetricsConf:
    """``metrics``: runs are recorded and scored at ``rate_hz`` (every GNSS epoch included,
    so outages are scored too); RMS and mean NEES over the records after ``skip_s``;
    ``exclude_inconsistent`` leaves the runs whose consistency verdict is "inconsistent" out
    of the means (they are kept, and counted, by default)."""

    skip_s: float = 300.0
    rate_hz: float = 10.0
    exclude_inconsistent: Any = field(default=False, metadata=value_kind("bool"))  # true or false


INIT_SD_MAX = {"pos_sd_m": (1000.0, "m"), "vel_sd_mps": (100.0, "m/s"), "roll_pitch_sd_deg": (10.0, "deg"),
               "heading_sd_deg": (90.0, "deg")}
"""Largest initial-error sd of each ``init`` key: the error-state filter linearises about
small attitude errors, and a kilometre of position error is no longer an aided survey."""
MAX_SKIP_S = 48 * 3600.0
"""Largest ``metrics.skip_s`` (the longest survey flight), s."""


def nav_sd(init) -> tuple:
    """Check ``init``; the (9,) sd of the initial position, velocity and attitude errors (SI)."""
    for k, v in init.items():
        check(finite(v) and v >= 0, f"init.{k}", f"must be finite and non-negative, got {shown(v)}")
        top, unit = INIT_SD_MAX[k]
        check(v <= top, f"init.{k}", f"must be at most {top:g} {unit}, got {v}")
    rp, hd = init.roll_pitch_sd_deg * units.DEG, init.heading_sd_deg * units.DEG
    return (init.pos_sd_m,) * 3 + (init.vel_sd_mps,) * 3 + (rp, rp, hd)


def check_filter(f) -> None:
    """Check ``filter`` (its bound by ``imu.rate_hz`` is a rule between groups)."""
    up_to("filter.cov_rate_hz", f.cov_rate_hz, IMU_RATE_HZ[1], "Hz", positive=True)


def check_metrics(m) -> None:
    """Check ``metrics`` (its bound by the flight's or log's span is a rule between groups)."""
    up_to("metrics.skip_s", m.skip_s, MAX_SKIP_S, "s")
    up_to("metrics.rate_hz", m.rate_hz, IMU_RATE_HZ[1], "Hz", positive=True)
    check(isinstance(m.exclude_inconsistent, bool), "metrics.exclude_inconsistent",
          f"must be true or false, got {m.exclude_inconsistent!r}")


# --- models and compare (keys of the root schema) ------------------------------------------
def filter_models(names, library: dict, tuning: ImuSpec, nav_sd: tuple, lever_arm_sd: float) -> dict:
    """Check ``models`` against the library ``model`` and build each FilterModel."""
    check(len(names) >= 1, "models", "must name at least one model")
    check(len(set(names)) == len(names), "models", "lists a model twice")
    for name in names:
        check(name in library, "models", f"unknown model {name!r}; defined: {', '.join(library)}")
    built = {}
    for name, blocks in library.items():  # every model of the library is checked, run or not
        try:
            built[name] = error_state.build_model(name, [tuple(b) for b in blocks], tuning, nav_sd,
                                                  lever_arm_sd)
        except (TypeError, ValueError) as e:
            fail(f"model.{name}", str(e))
    return {name: built[name] for name in names}


def comparisons(compare, models: dict, library: dict) -> list:
    """Check ``compare``; the pairs of models that both run (pairs of library models that do
    not run are dropped)."""
    pairs = []
    for i, pair in enumerate(compare):
        pair = list(pair)
        check(len(pair) == 2, f"compare[{i}]", "must be a pair [model_a, model_b]")
        if all(p in models for p in pair):
            pairs.append(tuple(pair))
        else:
            check(all(p in library for p in pair), f"compare[{i}]", f"unknown model in {pair}")
    return pairs


# --- camera -----------------------------------------------------------------------------
CAMERA_KINDS = ("none", "frame")


@dataclass
class CameraConf:
    """``camera``: a frame camera flown with the IMU, and the direct georeferencing of its
    images (default ``kind: none``: no camera, and a study is what it was without one).

    ``kind: frame`` needs the optics (a preset sets them: ``camera=large_format``,
    ``camera=medium_format``, :data:`insim.simulation.camera.PRESETS`): ``focal_length_mm``,
    ``pixel_pitch_um``, ``width_px``, ``height_px``, ``principal_point_px`` (offset from the
    image centre, columns and rows). The mount: ``lever_arm_m`` from the IMU to the
    perspective centre (body forward-right-down, m) and the nominal boresight
    ``boresight_deg`` (roll, pitch, yaw of the camera's forward-right-down axes in the
    IMU's, :mod:`insim.simulation.camera`). Triggering: along the strips, none in the turns,
    every ``1 - forward_overlap_pct / 100`` of the along-track footprint, or every
    ``interval_s`` (:mod:`insim.simulation.exposures`); the terrain is flat at the
    ellipsoidal height ``terrain_height_m``. The installation's truth, drawn per run: a
    residual boresight error of sd ``boresight_sd_deg`` about the camera's forward, right,
    down axes (``boresight_error_deg`` fixes it instead), a lever-arm error of sd
    ``lever_arm_sd_m`` per axis, a constant trigger ``latency_s`` and a per-exposure timing
    jitter of sd ``jitter_sd_s``. ``crs``: the map grid's EPSG code (a projected CRS in
    metres; null: the WGS84 UTM zone of the flight's first exposure). ``image_grid``: the
    columns and rows of image points the ground errors are scored on (corners included).
    Every value is checked with any ``kind``.
    """

    kind: str = "none"
    focal_length_mm: float | None = None
    pixel_pitch_um: float | None = None
    width_px: int | None = None
    height_px: int | None = None
    principal_point_px: list = field(default_factory=lambda: [0.0, 0.0],
                                     metadata=value_kind("vector", length=2))
    lever_arm_m: list = field(default_factory=lambda: [0.0, 0.0, 0.0],
                              metadata=value_kind("vector", length=3))
    boresight_deg: list = field(default_factory=lambda: [0.0, 0.0, 0.0],
                                metadata=value_kind("vector", length=3))
    forward_overlap_pct: float = 60.0
    interval_s: float | None = None
    terrain_height_m: float = 0.0
    boresight_sd_deg: list = field(default_factory=lambda: [0.001, 0.001, 0.004],
                                   metadata=value_kind("vector", length=3))
    boresight_error_deg: Any = field(default=None, metadata=value_kind("vector", length=3, null=True))
    lever_arm_sd_m: float = 0.005
    latency_s: float = 0.0
    jitter_sd_s: float = 0.0
    crs: int | None = None
    image_grid: list = field(default_factory=lambda: [5, 5], metadata=value_kind("vector", length=2))


CAMERA_OPTICS = ("focal_length_mm", "pixel_pitch_um", "width_px", "height_px")
"""The keys a camera of ``kind: frame`` needs (a preset sets them)."""
BORESIGHT_MAX_DEG = 5.0
"""Largest boresight sd or fixed boresight error per axis, deg (a residual after calibration)."""
IMAGE_GRID_MAX = 51
"""Most columns (rows) of ``camera.image_grid``."""


def camera_preset(spec) -> dict:
    """The ``camera`` keys of a camera of :data:`insim.simulation.camera.PRESETS` (the
    preset's YAML file holds the same, a test compares them)."""
    return {"kind": "frame", "focal_length_mm": round(spec.focal_length_m * 1e3, 9),
            "pixel_pitch_um": round(spec.pixel_pitch_m * 1e6, 9), "width_px": int(spec.width_px),
            "height_px": int(spec.height_px)}


def _numbers(key: str, value, length: int, integer: bool = False) -> list:
    """``value`` as ``length`` finite numbers (integers with ``integer``; not booleans)."""
    def number(v) -> bool:
        return (isinstance(v, numbers.Integral) and not isinstance(v, bool)) if integer else finite(v)

    ok = isinstance(value, list | tuple) and len(value) == length and all(number(v) for v in value)
    what = "integers" if integer else "finite numbers"
    got = list(value) if isinstance(value, list | tuple) else shown(value)
    check(ok, key, f"must be {length} {what}, got {got}")
    return [int(v) if integer else float(v) for v in value]


def camera_spec(c):
    """Check ``camera`` (every key, with any ``kind``) and build its
    :class:`~insim.analysis.georef.scoring.GeorefSpec`, or None for ``kind: none``. The map
    grid is checked and its default chosen later, with the flight
    (:func:`insim.experiments.config.validate`)."""
    from ..analysis.georef.scoring import GeorefSpec
    from ..simulation import camera as cam
    from ..simulation.exposures import MIN_INTERVAL_S, InstallationSpec, TriggerSpec

    check(c.kind in CAMERA_KINDS, "camera.kind", f"must be {' or '.join(CAMERA_KINDS)}, got {c.kind!r}")
    given = {k: c[k] for k in CAMERA_OPTICS if c[k] is not None}
    if c.kind == "frame":
        missing = [k for k in CAMERA_OPTICS if k not in given]
        check(not missing, f"camera.{missing[0] if missing else ''}",
              "is required with camera.kind=frame (or choose a preset: camera=large_format or "
              "camera=medium_format)")
    if "focal_length_mm" in given:
        bounded("camera.focal_length_mm", given["focal_length_mm"], 0.0, 2000.0, "mm", lo_open=True)
    if "pixel_pitch_um" in given:
        bounded("camera.pixel_pitch_um", given["pixel_pitch_um"], 0.0, 100.0, "um", lo_open=True)
    # checked whatever the kind: the values given, on the large-format camera for the rest
    base = cam.LARGE_FORMAT
    optics = {"focal_length_mm": base.focal_length_m * 1e3, "pixel_pitch_um": base.pixel_pitch_m * 1e6,
              "width_px": base.width_px, "height_px": base.height_px, **given}
    pp = _numbers("camera.principal_point_px", plain(c.principal_point_px), 2)
    keys = {"focal_length_m": "camera.focal_length_mm", "pixel_pitch_m": "camera.pixel_pitch_um"}

    def si(value, scale: float) -> float:   # to 12 digits: 3.76 um is 3.76e-06 m, as the library's
        return float(f"{float(value) * scale:.12g}")

    camera = library_object("camera", lambda: cam.CameraSpec(
        focal_length_m=si(optics["focal_length_mm"], 1e-3), pixel_pitch_m=si(optics["pixel_pitch_um"], 1e-6),
        width_px=optics["width_px"], height_px=optics["height_px"], principal_point_px=tuple(pp)),
        keys, shown={f"camera.{k}": v for k, v in optics.items()})
    lever = _numbers("camera.lever_arm_m", plain(c.lever_arm_m), 3)
    check(float(np.sqrt(sum(x * x for x in lever if abs(x) <= 1e3))) <= 100 and max(map(abs, lever)) <= 100,
          "camera.lever_arm_m", f"must be at most 100 m long, got {lever}")
    bore = _numbers("camera.boresight_deg", plain(c.boresight_deg), 3)
    check(abs(bore[0]) <= 180 and abs(bore[1]) < 90 and abs(bore[2]) <= 180, "camera.boresight_deg",
          f"must be roll, pitch, yaw with |roll|, |yaw| <= 180 deg and |pitch| < 90 deg, got {bore}")
    mount = library_object("camera", lambda: cam.CameraMount(np.array(lever), np.radians(bore)),
                           {"lever_arm_b": "camera.lever_arm_m", "boresight_rad": "camera.boresight_deg"})
    bounded("camera.forward_overlap_pct", c.forward_overlap_pct, 0.0, 95.0, "%")
    if c.interval_s is not None:
        bounded("camera.interval_s", c.interval_s, MIN_INTERVAL_S, 3600.0, "s")
    bounded("camera.terrain_height_m", c.terrain_height_m, -1000.0, 9000.0, "m")
    trigger = library_object("camera", lambda: TriggerSpec(
        c.forward_overlap_pct / 100.0, None if c.interval_s is None else float(c.interval_s),
        float(c.terrain_height_m)), {"forward_overlap": "camera.forward_overlap_pct"})
    sd = _numbers("camera.boresight_sd_deg", plain(c.boresight_sd_deg), 3)
    for x in sd:
        bounded("camera.boresight_sd_deg", x, 0.0, BORESIGHT_MAX_DEG, "deg")
    error = None
    if c.boresight_error_deg is not None:
        error = _numbers("camera.boresight_error_deg", plain(c.boresight_error_deg), 3)
        for x in error:
            bounded("camera.boresight_error_deg", x, -BORESIGHT_MAX_DEG, BORESIGHT_MAX_DEG, "deg")
    bounded("camera.lever_arm_sd_m", c.lever_arm_sd_m, 0.0, 1.0, "m")
    bounded("camera.latency_s", c.latency_s, -1.0, 1.0, "s")
    bounded("camera.jitter_sd_s", c.jitter_sd_s, 0.0, 0.1, "s")
    installation = library_object("camera", lambda: InstallationSpec(
        tuple(np.radians(sd)), None if error is None else tuple(np.radians(error)), float(c.lever_arm_sd_m),
        float(c.latency_s), float(c.jitter_sd_s)),
        {"boresight_sd_rad": "camera.boresight_sd_deg", "boresight_error_rad": "camera.boresight_error_deg"})
    grid = _numbers("camera.image_grid", plain(c.image_grid), 2, integer=True)
    check(all(2 <= g <= IMAGE_GRID_MAX for g in grid), "camera.image_grid",
          f"must be two integers in [2, {IMAGE_GRID_MAX}] (columns, rows; corners included), got {grid}")
    if c.crs is not None:
        ok = isinstance(c.crs, numbers.Integral) and not isinstance(c.crs, bool) and 1024 <= c.crs <= 999_999
        check(ok, "camera.crs",
              f"must be an EPSG code (an integer, e.g. 32650 for UTM zone 50N), got {shown(c.crs)}")
        _projected_crs(int(c.crs))
    if c.kind == "none":
        return None
    epsg = None if c.crs is None else int(c.crs)
    return GeorefSpec(camera, mount, trigger, installation, epsg, tuple(grid))


def _projected_crs(epsg: int) -> None:
    """A map grid must be a projected CRS pyproj knows, in metres: else a ConfigError."""
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    try:
        crs = CRS.from_epsg(epsg)
    except CRSError:
        fail("camera.crs", f"EPSG:{epsg} is not a coordinate reference system PROJ knows")
    check(crs.is_projected, "camera.crs", f"EPSG:{epsg} ({crs.name}) is not a projected grid (a map grid in "
                                          "metres, e.g. a UTM zone)")
    unit = crs.axis_info[0].unit_name if crs.axis_info else ""
    check(unit in ("metre", "meter"), "camera.crs",
          f"EPSG:{epsg} ({crs.name}) is in {unit or 'unknown units'}, not metres")


CRS_MARGIN_DEG = 3.0
"""How far (deg) a flight may reach beyond its map grid's area of use (a block that straddles
two UTM zones is mapped in one of them)."""


def check_crs_area(epsg: int, lla) -> None:
    """The exposures ``lla`` (k, 3) rad must lie within the area of use of the grid ``epsg``
    widened by :data:`CRS_MARGIN_DEG`: a ConfigError naming ``camera.crs`` otherwise."""
    from pyproj import CRS

    crs = CRS.from_epsg(int(epsg))
    area = crs.area_of_use
    if area is None or area.west > area.east:   # unknown, or across the antimeridian
        return
    lat, lon = np.degrees(np.asarray(lla, float)[:, 0]), np.degrees(np.asarray(lla, float)[:, 1])
    m = CRS_MARGIN_DEG
    inside = ((lon >= area.west - m) & (lon <= area.east + m) & (lat >= area.south - m)
              & (lat <= area.north + m))
    if not np.all(inside):
        k = int(np.flatnonzero(~inside)[0])
        fail("camera.crs", f"EPSG:{epsg} ({crs.name}) is for {area.west:g} to {area.east:g} deg E, "
                           f"{area.south:g} to {area.north:g} deg N; the flight's exposures reach "
                           f"{lat[k]:.4f} N, {lon[k]:.4f} E")


# --- solutions ---------------------------------------------------------------------------
SOLUTION_FORMATS = ("text", "sbet")


@dataclass
class SolutionsConf:
    """``solutions``: the files of ``solutions/`` (the figure runs, a replay): ``format: text``
    writes ``.nav`` (i2Nav text) and ``.csv``; ``sbet`` also ``.out``, an Applanix SBET of the
    same records (:mod:`insim.formats.sbet`). It changes no result."""

    format: str = "text"


def check_solutions(s) -> str:
    """Check ``solutions``; its format."""
    check(s.format in SOLUTION_FORMATS, "solutions.format",
          f"must be {' or '.join(SOLUTION_FORMATS)}, got {s.format!r}")
    return str(s.format)


# --- data (kind: replay) ------------------------------------------------------------------
INIT_KEYS = logs.INIT_KEYS


@dataclass
class DataConf:
    """``data``: a recorded log for ``kind: replay`` (see :mod:`insim.formats.logs`).

    ``start_s`` / ``end_s`` (log time, s) select the replayed window: it starts at the last
    IMU sample at or before ``start_s`` (KF-GINS takes the first at or after) and ends at the
    last at or before ``end_s``; every time of a replay (``gnss.outages``, the ``gnss.rate_hz``
    grid, ``metrics.skip_s``) counts from that first sample, and the window must lie inside
    the reference's span (:mod:`insim.simulation.replay`)."""

    imu: str | None = None
    gnss: str | None = None
    reference: str | None = None
    scenario: str | None = None   # a scenario.yaml from experiment=export (files, init, lever arm)
    start_s: float | None = None
    end_s: float | None = None
    # lat_deg, lon_deg, height_m, vel_{n,e,d}_mps, roll/pitch/heading_deg. Typed Any: OmegaConf
    # cannot merge a dict into a null Optional[dict] node (data.init={...} on the command line).
    init: Any = field(default=None, metadata=value_kind("record", keys=INIT_KEYS, null=True))


def _init_state(init, key: str) -> tuple:
    """The initial state ``init`` (a mapping of :data:`INIT_KEYS`, degrees) as the 9 SI values
    of :class:`~insim.simulation.replay.ReplaySpec`; errors name ``key`` or ``key.<name>``."""
    init = plain(init)
    if not isinstance(init, Mapping):
        fail(key, f"must be a mapping of {', '.join(INIT_KEYS)}, got {shown(init)}")
    unknown = [k for k in init if k not in INIT_KEYS]
    check(not unknown, f"{key}.{unknown[0] if unknown else ''}",
          f"is not a key of the initial state; one of {', '.join(INIT_KEYS)}")
    missing = [k for k in INIT_KEYS if k not in init]
    check(not missing, key, f"needs {', '.join(INIT_KEYS)}; missing {', '.join(missing)}")
    for k in INIT_KEYS:
        check(finite(init[k]), f"{key}.{k}", f"must be a finite number, got {init[k]!r}")
    x = [float(init[k]) for k in INIT_KEYS]
    return (np.radians(x[0]), np.radians(x[1]), x[2], x[3], x[4], x[5],
            np.radians(x[6]), np.radians(x[7]), np.radians(x[8]))


def scenario_meta(path) -> dict:
    """The exported scenario ``data.scenario`` (:func:`insim.formats.logs.read_scenario_yaml`);
    a file that cannot be read is an error naming the key."""
    try:
        return logs.read_scenario_yaml(path)
    except (logs.DataError, OSError) as e:
        fail("data.scenario", str(e))


def check_data(d) -> None:
    """Check the values of ``data`` in every experiment (a bad value is an error even where it
    goes unused; the files are read by :func:`replay_spec`): the cut ``start_s``/``end_s`` and
    the initial state ``init``, by :class:`~insim.simulation.replay.ReplaySpec`'s checks."""
    from ..simulation.replay import ReplaySpec

    library_object("data", lambda: ReplaySpec.check_window(d.start_s, d.end_s))
    if d.init is not None:
        si = _init_state(d.init, "data.init")
        library_object("data", lambda: ReplaySpec.check_init(si),
                       shown={f"data.init.{k}": d.init[k] for k in INIT_KEYS})


REPLAY_SIMULATION_KEYS = {
    "seed": "it seeds a simulation's random errors; a log is one realisation",
    "trajectory": "it sets the simulated flight; a replay flies the log, and `data.start_s` / `data.end_s` "
                  "select a window of it",
    **dict.fromkeys([*(f"gnss.gm_sd_{a}_m" for a in "ned"), "gnss.gm_tau_s"],
                    "it sets a simulated correlated GNSS error; a log's errors are its own"),
    "gnss.offset_s": "it shifts the simulated GNSS epochs; a replay uses the log's epochs, and "
                     "`gnss.rate_hz` decimates them",
    "export": "it is an option of experiment=export",
    "camera": "it simulates a camera's exposures on the simulated flight; a log has no exposures",
}
"""The simulation keys a replay refuses when they are given (key or group prefix: why)."""
REPLAY_ACTING_KEYS = (
    "kind", "models", "compare", "model", "imu", "tuning", "gnss.rate_hz", "gnss.sd_n_m", "gnss.sd_e_m",
    "gnss.sd_d_m", "gnss.sd_scale", "gnss.lever_arm_m", "gnss.lever_arm_sd_m", "gnss.outages",
    "gnss.velocity", "gnss.sd_vel_n_mps", "gnss.sd_vel_e_mps", "gnss.sd_vel_d_mps", "init",
    "filter", "metrics", "data", "smoother")
"""The keys (or groups) that act in a replay: the models and their tuning (``imu`` is the
filter's datasheet, ``imu.rate_hz`` must be the log's rate, ``tuning`` overrides it), the
GNSS options of :class:`GnssConf`, ``init`` (the filter's initial sds, P0: a replay starts
at the reference or ``data.init`` without perturbing it), the filter, the smoother, the
metrics and the data."""
REPLAY_HARMLESS_KEYS = ("name", "seeds", "n_jobs", "backend", "dask_address", "figures", "progress",
                        "figure_runs", "solutions")
"""The keys that run a replay without changing its results (``seeds`` must be 1)."""
REPLAY_GIVEN_KEYS = ("gnss.rate_hz", "gnss.sd_n_m", "gnss.sd_e_m", "gnss.sd_d_m", "gnss.lever_arm_m",
                     "gnss.sd_vel_n_mps", "gnss.sd_vel_e_mps", "gnss.sd_vel_d_mps")
"""The keys that act in a replay only when given (not given: the log's epochs, the file's sds,
a ``data.scenario``'s lever arm)."""


def key_in(key: str, keys) -> bool:
    """Whether the dotted ``key`` is one of ``keys`` or inside one of them (a group)."""
    return any(key == k or key.startswith(k + ".") or key.startswith(k + "[") for k in keys)


def check_replay_keys(given) -> None:
    """Refuse a simulation key given to a replay (:data:`REPLAY_SIMULATION_KEYS`); the first
    such key of ``given`` (in its order) is named."""
    for key in given:
        for refused, why in REPLAY_SIMULATION_KEYS.items():
            if key_in(key, (refused,)):
                fail(key, f"is not used by a replay ({why}): remove it")


_REPLAY_GNSS_FIELDS = {"outages": "gnss.outages", "sd_scale": "gnss.sd_scale", "gnss_rate_hz": "gnss.rate_hz",
                       **{f"sd_ned[{i}]": f"gnss.sd_{a}_m" for i, a in enumerate("ned")},
                       **{f"sd_vel[{i}]": f"gnss.sd_vel_{a}_mps" for i, a in enumerate("ned")},
                       "velocity": "gnss.velocity"}
"""Config key of each GNSS field of ReplaySpec."""


def replay_spec(d, rate_hz: float, g, skip_s: float, given=()):
    """Check ``data`` and its files (before any work) and build the ReplaySpec; returns it and
    the number of IMU samples replayed.

    The log is replayed at ``imu.rate_hz``, which must match an exported scenario's rate;
    ``metrics.skip_s`` must be shorter than the replayed window. ``g`` is the ``gnss`` group:
    its outages and ``sd_scale`` always act, ``rate_hz``, ``sd_{n,e,d}_m`` and
    ``lever_arm_m`` (over a ``data.scenario``'s) only when in ``given``
    (:data:`REPLAY_GIVEN_KEYS`). No GNSS epoch in the window is an error naming
    ``data.gnss``; none left after the decimation or the outages, or a decimation rate above
    the log's own, an error naming ``gnss.rate_hz`` or ``gnss.outages``.
    """
    from ..simulation import replay

    given = list(given)
    imu_path, gnss_path, ref_path, init = d.imu, d.gnss, d.reference, d.init
    init_key, lever_key = "data.init", "gnss.lever_arm_m"
    lever = tuple(float(x) for x in g.lever_arm_m)
    if d.scenario:
        meta = scenario_meta(d.scenario)
        files = meta["files"]
        imu_path = imu_path or files.get("imu")
        gnss_path = gnss_path or files.get("gnss")
        ref_path = ref_path or files.get("reference")
        if not init and meta.get("init"):
            init, init_key = meta["init"], "data.scenario"
        if not key_in("gnss.lever_arm_m", given):  # given: it replaces the scenario's
            lever, lever_key = tuple(float(x) for x in meta["lever_arm_m"]), "data.scenario"
        check(abs(meta["imu_rate_hz"] - rate_hz) <= 1e-6 * rate_hz, "imu.rate_hz",
              f"must match the exported scenario's {meta['imu_rate_hz']} Hz, got {rate_hz}")
    check(bool(imu_path), "data.imu", "is required for a replay (or give data.scenario)")
    check(bool(gnss_path), "data.gnss", "is required for a replay (or give data.scenario)")
    init_t = None
    if init:
        init_t = _init_state(init, init_key)
    elif not ref_path:
        fail("data.init", "is required when no data.reference is given")
    gnss_rate = None
    if key_in("gnss.rate_hz", given):
        check(g.rate_hz > 0, "gnss.rate_hz",
              f"must be positive in a replay (it decimates the log's GNSS epochs; a replay needs GNSS), "
              f"got {g.rate_hz}")
        gnss_rate = float(g.rate_hz)
    sd_ned = tuple(float(g[f"sd_{a}_m"]) if key_in(f"gnss.sd_{a}_m", given) else None for a in "ned")
    sd_vel = tuple(float(g[f"sd_vel_{a}_mps"]) if key_in(f"gnss.sd_vel_{a}_mps", given) else None
                   for a in "ned")
    try:
        spec = replay.ReplaySpec(str(imu_path), str(gnss_path), str(ref_path) if ref_path else None,
                                 d.start_s, d.end_s, init_t, float(rate_hz), lever,
                                 outages=tuple(tuple(o) for o in plain(g.outages)),
                                 sd_scale=float(g.sd_scale), sd_ned=sd_ned, gnss_rate_hz=gnss_rate,
                                 velocity=None if g.velocity is None else bool(g.velocity),
                                 sd_vel=sd_vel)
    except ValueError as e:  # the values are checked already (check_data, gnss_spec)
        message = str(e)
        gnss_field = next((k for f, k in _REPLAY_GNSS_FIELDS.items() if message.startswith(f"`{f}")), None)
        key = (init_key if message.startswith("`init") else lever_key if "lever_arm" in message
               else gnss_field or "data")
        fail(key, f"{d.scenario}: {message}" if key == "data.scenario" else message)
    try:
        log = logs.read_log(spec.imu, spec.gnss, spec.reference, spec.start_s, spec.end_s, spec.rate_hz)
    except logs.DataError as e:  # name the key of the file the message is about
        msg = str(e)
        key = next((k for k, p in (("data.imu", spec.imu), ("data.gnss", spec.gnss),
                                   ("data.reference", spec.reference)) if p and msg.startswith(p)),
                   "data")
        if key == "data.reference" and "does not cover the IMU span" in msg:
            msg += _reference_span(spec.reference)
        fail(key, msg)
    t0, t1 = float(log.imu_time[0]), float(log.imu_time[-1])
    in_span = (log.gnss_time > t0) & (log.gnss_time <= t1)
    check(bool(np.any(in_span)), "data.gnss",
          f"{spec.gnss}: no GNSS epoch inside the replayed IMU span [{t0:.3f}, {t1:.3f}] s "
          "(`data.start_s` / `data.end_s` select the window): a replay needs GNSS")
    check(spec.velocity is not True or log.gnss_vel is not None, "gnss.velocity",
          f"is true but {spec.gnss} has no velocity columns ({', '.join(logs.GNSS_VEL_COLUMNS)})")
    library_object("gnss", lambda: replay.replay_gnss(spec, log),
                   {"gnss_rate_hz": "gnss.rate_hz", "outages": "gnss.outages"})
    span = t1 - t0
    check(skip_s < span, "metrics.skip_s",
          f"must be less than the replayed log's span ({span:.6g} s), got {skip_s}")
    if log.ref_time is not None:
        _check_reference_matches_gnss(spec, log)
    notes = [f"WARNING: {w}" for w in logs.plausibility(
        log, spec.imu, spec.reference, None if spec.init is None else spec.init[8])]
    return spec, len(log.dtheta), notes


REFERENCE_GNSS_TOLERANCE_M = 100.0
"""Largest distance (m, beyond the lever arm) between the reference and the GNSS antenna
positions at a replay's first GNSS epochs: a reference farther away belongs to another
place or another time base."""


def _check_reference_matches_gnss(spec, log, epochs: int = 10) -> None:
    """The reference must agree with the GNSS positions at the first ``epochs`` epochs
    inside it, within :data:`REFERENCE_GNSS_TOLERANCE_M` plus the lever arm's length."""
    from ..base import earth
    from ..simulation.replay import interpolate_reference

    g = (log.gnss_time >= log.ref_time[0]) & (log.gnss_time <= log.ref_time[-1])
    t = log.gnss_time[g][:epochs]
    if not len(t):
        return
    lla, _, _ = interpolate_reference(log, t)
    d = np.linalg.norm(earth.lla_difference_ned(log.gnss_lla[g][:epochs], lla), axis=1)
    limit = REFERENCE_GNSS_TOLERANCE_M + float(np.linalg.norm(spec.lever_arm_b))
    worst = int(np.argmax(d))
    check(d[worst] <= limit, "data.reference",
          f"{spec.reference}: does not belong to the log: at t = {t[worst]:.3f} s the reference "
          f"is {d[worst]:.4g} m from the GNSS antenna position of {spec.gnss} (at most "
          f"{limit:.4g} m allowed at the first {len(t)} epochs): another place or another time base?")


def _reference_span(path) -> str:
    """The hint appended to "does not cover the IMU span": the reference's own span and the
    keys that select a window inside it."""
    try:
        t = logs.read_reference(path).time
    except logs.DataError:
        return " (`data.start_s` / `data.end_s` select a window of the log)"
    return (f"; the reference covers [{t[0]:.3f}, {t[-1]:.3f}] s: `data.start_s` / `data.end_s` select a "
            "window inside it")


# --- export (kind: export) ----------------------------------------------------------------
EXPORT_FORMATS = ("text", "csv")
MAX_SEEDS = 100_000
"""Largest number of Monte Carlo runs of one study (``seeds``); ``export.run`` is below it."""


@dataclass
class ExportConf:
    """``export``: which run to export and how (``kind: export``)."""

    run: int = 0
    format: str = "text"          # text (KF-GINS) | csv
    reference_rate_hz: float = 10.0


def export_options(e) -> dict:
    """Check ``export`` in every experiment (its bounds by ``seeds`` and ``imu.rate_hz`` are
    rules between groups, applied for ``kind: export``)."""
    check(e.format in EXPORT_FORMATS, "export.format",
          f"must be {' or '.join(EXPORT_FORMATS)}, got {e.format!r}")
    check(e.run >= 0, "export.run", f"must be non-negative, got {e.run}")
    check(e.run < MAX_SEEDS, "export.run", f"must be less than {MAX_SEEDS}, got {e.run}")
    up_to("export.reference_rate_hz", e.reference_rate_hz, IMU_RATE_HZ[1], "Hz", positive=True)
    return plain(e)
