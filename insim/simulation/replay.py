"""Scenarios from recorded logs, and simulated scenarios written out as logs.

:func:`replay_scenario` turns a log (:mod:`insim.formats.logs`) into the same
:class:`~insim.simulation.scenario.Scenario` a simulation produces, so every filter, metric,
table and figure serves both; :func:`export_scenario` writes a simulated scenario as a log
that another tool (or a replay) can read.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..base.records import GnssMeasurements, Measurements, pack
from ..base.rotations import dcm_to_euler, euler_to_dcm, quat_to_dcm, wrap_angle
from ..formats.logs import DataError, Log, read_log, write_scenario_yaml, write_table
from .scenario import Reference, Scenario
from .trajectory import Truth


def interpolate_reference(log: Log, t: np.ndarray):
    """Reference (lla, vel_n, rph) at times t: linear in position and velocity, linear in
    unwrapped Euler angles (exact at the reference's own samples)."""
    lla = np.column_stack([np.interp(t, log.ref_time, log.ref_lla[:, i]) for i in range(3)])
    vel = np.column_stack([np.interp(t, log.ref_time, log.ref_vel_n[:, i]) for i in range(3)])
    unwrapped = np.unwrap(log.ref_rph, axis=0)
    rph = np.column_stack([np.interp(t, log.ref_time, unwrapped[:, i]) for i in range(3)])
    rph[:, 2] = wrap_angle(rph[:, 2])
    return lla, vel, rph


@dataclass(frozen=True)
class ReplaySpec:
    """A log to replay (paths and options; hashable, cheap to send to workers).

    ``init``: (lat, lon rad, h m, v_N, v_E, v_D m/s, roll, pitch, heading rad) of the
    filter's initial estimate, or None to take it from the reference at the first sample.
    """

    imu: str
    gnss: str
    reference: str | None = None
    start_s: float | None = None
    end_s: float | None = None
    init: tuple | None = None
    rate_hz: float | None = None
    lever_arm_b: tuple = (0.0, 0.0, 0.0)


@functools.lru_cache(maxsize=2)
def replay_scenario(spec: ReplaySpec):
    """The :class:`~insim.simulation.scenario.Scenario` of a log (cached per process)."""

    log = read_log(spec.imu, spec.gnss, spec.reference, spec.start_s, spec.end_s, spec.rate_hz)
    truth = None
    if log.ref_time is not None:
        lla, vel, rph = interpolate_reference(log, log.imu_time)
        truth = Truth(log.imu_time, lla, vel, rph, None, None)
    if spec.init is not None:
        x = np.asarray(spec.init, float)
        nav0 = pack(x[:3], x[3:6], euler_to_dcm(x[6:9]))
    elif truth is not None:
        nav0 = pack(truth.lla[0], truth.vel_n[0], euler_to_dcm(truth.rph[0]))
    else:
        raise DataError(f"{spec.imu}: the initial state needs `data.reference` or `data.init`")
    meas = GnssMeasurements(log.gnss_time, log.gnss_lla, log.gnss_sd)
    return Scenario(None, 0, 0, Measurements(log.imu_time, log.dtheta, log.dv, meas,
                                             np.asarray(spec.lever_arm_b, float), nav0),
                    Reference(truth))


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
    tr = ref.truth
    write_table(paths["reference"], "reference",
                np.column_stack([np.zeros(len(idx)), tr.time[idx], np.degrees(tr.lla[idx, :2]),
                                 tr.lla[idx, 2], tr.vel_n[idx], np.degrees(tr.rph[idx])]))
    rph0 = dcm_to_euler(quat_to_dcm(m.nav0[6:]))
    init = {"lat_deg": float(np.degrees(m.nav0[0])), "lon_deg": float(np.degrees(m.nav0[1])),
            "height_m": float(m.nav0[2]), "vel_n_mps": float(m.nav0[3]),
            "vel_e_mps": float(m.nav0[4]), "vel_d_mps": float(m.nav0[5]),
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
