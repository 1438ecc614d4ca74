"""Scenarios from recorded logs, and simulated scenarios written out as logs.

:func:`replay_scenario` turns a log (:mod:`insim.formats.logs`) into the same
:class:`~insim.simulation.scenario.Scenario` a simulation produces, so every filter, metric,
table and figure serves both; :func:`export_scenario` writes a simulated scenario as a log
that another tool (or a replay) can read.
"""

from __future__ import annotations

import functools
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..base.records import (
    NAV_LLA,
    NAV_QUAT,
    NAV_VEL,
    GnssMeasurements,
    Measurements,
    pack,
    record_indices,
)
from ..base.rotations import dcm_to_euler, euler_to_dcm, quat_to_dcm, wrap_angle
from ..formats.logs import (
    HEIGHT_RANGE_M,
    DataError,
    Log,
    read_log,
    write_reference,
    write_scenario_yaml,
    write_table,
)
from .gnss import MAX_LEVER_ARM_M
from .scenario import Reference, Scenario
from .trajectory import Truth


def interpolate_reference(log: Log, t: np.ndarray):
    """Reference (lla, vel_n, rph) at times t: linear in position and velocity, linear in
    unwrapped Euler angles (exact at the reference's own samples)."""
    if log.ref_time is None or log.ref_lla is None or log.ref_vel_n is None or log.ref_rph is None:
        raise ValueError("the log has no reference trajectory")
    lla = np.column_stack([np.interp(t, log.ref_time, log.ref_lla[:, i]) for i in range(3)])
    vel = np.column_stack([np.interp(t, log.ref_time, log.ref_vel_n[:, i]) for i in range(3)])
    unwrapped = np.unwrap(log.ref_rph, axis=0)
    rph = np.column_stack([np.interp(t, log.ref_time, unwrapped[:, i]) for i in range(3)])
    rph[:, 2] = wrap_angle(rph[:, 2])
    return lla, vel, rph


MAX_TIME_S = 1e10
"""Largest accepted magnitude of a log time (``start_s``, ``end_s``), s: GPS time since 1980
is 1.4e9 s."""
MAX_SPEED_MPS = 1000.0
"""Largest accepted initial velocity component, m/s."""
INIT_RANGES = {  # name: (lo, hi, brackets, unit, SI factor)
    "lat_deg": (-89.0, 89.0, "()", "deg", np.pi / 180), "lon_deg": (-180.0, 180.0, "[]", "deg", np.pi / 180),
    "height_m": (*HEIGHT_RANGE_M, "[]", "m", 1.0),
    "vel_n_mps": (-MAX_SPEED_MPS, MAX_SPEED_MPS, "[]", "m/s", 1.0),
    "vel_e_mps": (-MAX_SPEED_MPS, MAX_SPEED_MPS, "[]", "m/s", 1.0),
    "vel_d_mps": (-MAX_SPEED_MPS, MAX_SPEED_MPS, "[]", "m/s", 1.0),
    "roll_deg": (-180.0, 180.0, "[]", "deg", np.pi / 180),
    "pitch_deg": (-90.0, 90.0, "[]", "deg", np.pi / 180),
    "heading_deg": (-360.0, 360.0, "[]", "deg", np.pi / 180),
}
"""The physical range of each initial-state value, in the units of its name (``init`` is
stored in SI: radians), in the order of :data:`insim.formats.logs.INIT_KEYS`."""


def _finite(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True)
class ReplaySpec:
    """A log to replay (paths and options; hashable, cheap to send to workers).

    ``init``: (lat, lon rad, h m, v_N, v_E, v_D m/s, roll, pitch, heading rad) of the
    filter's initial estimate, or None to take it from the reference at the first sample.

    Construction checks the values (not the files; :func:`insim.formats.logs.read_log` reads
    them) and raises :class:`ValueError` naming the field: ``start_s`` and ``end_s`` finite
    (or None) within :data:`MAX_TIME_S` and in order (:meth:`check_window`), ``init`` within
    :data:`INIT_RANGES` (:meth:`check_init`, named as ``init.height_m``), ``rate_hz`` positive,
    ``lever_arm_b`` three finite numbers within
    :data:`insim.simulation.gnss.MAX_LEVER_ARM_M`.
    """

    imu: str
    gnss: str
    reference: str | None = None
    start_s: float | None = None
    end_s: float | None = None
    init: tuple | None = None
    rate_hz: float | None = None
    lever_arm_b: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        for name in ("imu", "gnss"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ValueError(f"`{name}` must be a file name, got {getattr(self, name)!r}")
        self.check_window(self.start_s, self.end_s)
        if self.init is not None:
            self.check_init(self.init)
            object.__setattr__(self, "init", tuple(float(x) for x in self.init))
        if self.rate_hz is not None and not (_finite(self.rate_hz) and 0 < self.rate_hz <= 1e4):
            raise ValueError(f"`rate_hz` must lie in (0, 10000] Hz, got {self.rate_hz}")
        lever = self.lever_arm_b
        if (isinstance(lever, str) or not isinstance(lever, Sequence | np.ndarray) or len(lever) != 3
                or not all(_finite(x) for x in lever)):
            raise ValueError(f"`lever_arm_b` must be three finite numbers (body forward, right, down; m), "
                             f"got {lever!r}")
        for i, x in enumerate(lever):
            if abs(x) > MAX_LEVER_ARM_M:
                raise ValueError(f"`lever_arm_b[{i}]` must lie in [-{MAX_LEVER_ARM_M:g}, "
                                 f"{MAX_LEVER_ARM_M:g}] m, got {x}")
        object.__setattr__(self, "lever_arm_b", tuple(float(x) for x in lever))

    @staticmethod
    def check_window(start_s, end_s) -> None:
        """Check the cut ``[start_s, end_s]`` of a log (either None: from the start / to the
        end); ValueError naming ``start_s`` or ``end_s``."""
        for name, v in (("start_s", start_s), ("end_s", end_s)):
            if v is not None and not (_finite(v) and abs(v) <= MAX_TIME_S):
                raise ValueError(f"`{name}` must be a finite time within +-{MAX_TIME_S:g} s (or null), "
                                 f"got {v}")
        if start_s is not None and end_s is not None and not end_s > start_s:
            raise ValueError(f"`end_s` must be greater than start_s ({start_s}), got {end_s}")

    @staticmethod
    def check_init(init) -> None:
        """Check an initial state (9 values in SI, the order of :data:`INIT_RANGES`);
        ValueError naming the value as ``init.<name>`` and showing it in its own unit."""
        if (isinstance(init, str) or not isinstance(init, Sequence | np.ndarray)
                or len(init) != len(INIT_RANGES)):
            raise ValueError(f"`init` must be {len(INIT_RANGES)} numbers ({', '.join(INIT_RANGES)}), "
                             f"got {init!r}")
        for x, (name, (lo, hi, brackets, unit, si)) in zip(init, INIT_RANGES.items(), strict=True):
            if not _finite(x):
                raise ValueError(f"`init.{name}` must be a finite number, got {x!r}")
            v = x / si
            ok = (v >= lo if brackets[0] == "[" else v > lo) and (v <= hi if brackets[1] == "]" else v < hi)
            if not ok:
                raise ValueError(f"`init.{name}` must lie in {brackets[0]}{lo:g}, {hi:g}{brackets[1]} "
                                 f"{unit}, got {v:.10g}")


@functools.lru_cache(maxsize=2)
def replay_scenario(spec: ReplaySpec, rate_hz: float | None = None):
    """The :class:`~insim.simulation.scenario.Scenario` of a log (cached per process).

    The reference, if any, is interpolated at the records of ``rate_hz``
    (:func:`insim.base.records.record_indices`, as a filter run at that rate records), or at
    every IMU sample when None. A log with no GNSS epoch in the replayed window is refused
    (:class:`~insim.formats.logs.DataError` naming the GNSS file): a replay is an aided run.
    """
    log = read_log(spec.imu, spec.gnss, spec.reference, spec.start_s, spec.end_s, spec.rate_hz)
    t = log.imu_time
    inside = (log.gnss_time >= t[0]) & (log.gnss_time <= t[-1])
    if not np.any(inside):
        raise DataError(f"{spec.gnss}: no GNSS epoch inside the replayed IMU span "
                        f"[{t[0]:.3f}, {t[-1]:.3f}] s (`data.start_s` / `data.end_s` select it)")
    index = None if rate_hz is None else record_indices(t, log.gnss_time, rate_hz)[0]
    at = t if index is None else t[index]
    truth = None
    if log.ref_time is not None:
        lla, vel, rph = interpolate_reference(log, at)
        truth = Truth(at, lla, vel, rph, None, None)
    if spec.init is not None:
        lla0, vel0, rph0 = np.reshape(np.asarray(spec.init, float), (3, 3))
        nav0 = pack(lla0, vel0, euler_to_dcm(rph0))
    elif truth is not None:
        nav0 = pack(truth.lla[0], truth.vel_n[0], euler_to_dcm(truth.rph[0]))
    else:
        raise DataError(f"{spec.imu}: the initial state needs `data.reference` or `data.init`")
    meas = GnssMeasurements(log.gnss_time, log.gnss_lla, log.gnss_sd)
    return Scenario(None, 0, 0, Measurements(log.imu_time, log.dtheta, log.dv, meas,
                                             np.asarray(spec.lever_arm_b, float), nav0),
                    Reference(truth, index=index))


def export_scenario(sc, out_dir, fmt: str = "text", reference_rate_hz: float = 10.0,
                    imu_datasheet: dict | None = None) -> dict[str, Path]:
    """Write a simulated scenario as a log: IMU increments, GNSS positions with their sds,
    the truth as a reference trajectory (at ``reference_rate_hz``, on IMU samples), and
    ``scenario.yaml`` with the sensor spec, lever arm and the filter's initial state."""
    out_dir = Path(out_dir)
    m, ref = sc.measurements, sc.reference
    ext = ".csv" if fmt == "csv" else ".txt"
    paths = {k: out_dir / f"{k}{ext}" for k in ("imu", "gnss", "reference")}
    write_table(paths["imu"], "imu", np.column_stack([m.time[1:], m.dtheta, m.dv]))
    g = m.gnss
    write_table(paths["gnss"], "gnss",
                np.column_stack([g.time, np.degrees(g.lla[:, :2]), g.lla[:, 2], g.sd_ned]))
    dt = m.dt
    step = max(1, int(round(1.0 / (reference_rate_hz * dt))))
    idx = np.arange(0, len(m.time), step)
    if idx[-1] != len(m.time) - 1:
        idx = np.append(idx, len(m.time) - 1)
    tr, r = ref.truth, ref.rows(idx)
    write_reference(paths["reference"], tr.time[r], tr.lla[r], tr.vel_n[r], tr.rph[r])
    lla0, vel0 = m.nav0[NAV_LLA], m.nav0[NAV_VEL]
    rph0 = dcm_to_euler(quat_to_dcm(m.nav0[NAV_QUAT]))
    init = {"lat_deg": float(np.degrees(lla0[0])), "lon_deg": float(np.degrees(lla0[1])),
            "height_m": float(lla0[2]), "vel_n_mps": float(vel0[0]),
            "vel_e_mps": float(vel0[1]), "vel_d_mps": float(vel0[2]),
            "roll_deg": float(np.degrees(rph0[0])), "pitch_deg": float(np.degrees(rph0[1])),
            "heading_deg": float(np.degrees(rph0[2]))}
    meta = {
        "imu_rate_hz": float(round(1.0 / dt, 9)),
        "lever_arm_m": [float(x) for x in m.lever_arm_b],
        "true_lever_arm_m": [float(x) for x in ref.lever_arm_b],
        "init": init,
        "imu": imu_datasheet or {},
        "files": {k: p.name for k, p in paths.items()},
        "seed": int(sc.seed), "run": int(sc.run),
    }
    paths["scenario"] = out_dir / "scenario.yaml"
    write_scenario_yaml(paths["scenario"], meta,
                        "insim scenario export: replay it with\n"
                        f"  insim experiment=replay data.scenario={paths['scenario']}")
    return paths
