"""Navigation solution files: the i2Nav/KF-GINS ``.nav`` text layout, and CSV with named columns.

A solution file has one line per output epoch. Its first 11 columns are those of the
i2Nav/KF-GINS navigation result and of insim's reference table
(:data:`insim.formats.logs.TABLES` ``["reference"]``): ``week, time_s, lat_deg, lon_deg,
height_m, vel_n_mps, vel_e_mps, vel_d_mps, roll_deg, pitch_deg, heading_deg``, so the first
11 columns of a ``.nav`` file (``cut -d' ' -f1-11``) are a reference trajectory that
``trajectory=file`` or a replay's ``data.reference`` reads. Then come the filter's standard
deviations of position (m, NED), velocity (m/s) and roll, pitch, heading (deg), and for each
sensor quantity the filter has, its total estimate and standard deviation per axis in the
units below. The
``.nav`` file is whitespace separated without a header (as KF-GINS writes it); the CSV has
the column names in its first line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..base import units
from .logs import REFERENCE_COLUMNS

NAV_SD_COLUMNS = ["sd_n_m", "sd_e_m", "sd_d_m", "sd_vel_n_mps", "sd_vel_e_mps", "sd_vel_d_mps",
                  "sd_roll_deg", "sd_pitch_deg", "sd_heading_deg"]
"""Columns 12-20: the filter's sds of position, velocity and Euler angles."""
SENSOR_UNITS = {"gyro_bias": ("deg_per_h", 1 / units.DEG_PER_H),
                "accel_bias": ("micro_g", 1 / units.MICRO_G),
                "gyro_scale": ("ppm", 1 / units.PPM), "accel_scale": ("ppm", 1 / units.PPM),
                "lever_arm": ("m", 1.0)}
"""Unit name and factor from SI of each sensor quantity's columns."""


def sensor_columns(quantity: str) -> list[str]:
    """The six columns of a sensor quantity: estimate x, y, z, then sd x, y, z."""
    unit = SENSOR_UNITS[quantity][0]
    return ([f"{quantity}_{a}_{unit}" for a in "xyz"]
            + [f"sd_{quantity}_{a}_{unit}" for a in "xyz"])


def columns(quantities) -> list[str]:
    """All columns of a solution with these sensor quantities, in file order."""
    return [*REFERENCE_COLUMNS, *NAV_SD_COLUMNS, *(c for q in quantities for c in sensor_columns(q))]


def write_solution(stem, time, lla, vel_n, rph, sd_pos, sd_vel, sd_rph, sensors: dict,
                   week: int = 0) -> tuple[Path, Path]:
    """Write ``<stem>.nav`` and ``<stem>.csv``; returns their paths.

    Parameters
    ----------
    time : (m,) s (seconds of GPS week ``week``). lla : (m, 3) rad, rad, m.
    vel_n : (m, 3) m/s. rph : (m, 3) roll, pitch, heading in rad.
    sd_pos, sd_vel, sd_rph : (m, 3) filter sds in m, m/s and rad.
    sensors : quantity -> (estimate (m, 3), sd (m, 3)) in SI units, in the order written.
    """
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    m = len(time)
    blocks = [np.full((m, 1), week, float), np.reshape(time, (m, 1)), np.degrees(lla[:, :2]),
              lla[:, 2:3], vel_n, np.degrees(rph), sd_pos, sd_vel, np.degrees(sd_rph)]
    fmts = ["%d", "%.6f", "%.12f", "%.12f", "%.6f"] + ["%.9f"] * 3 + ["%.10f"] * 3 \
        + ["%.6g"] * 9
    for q, (est, sd) in sensors.items():
        f = SENSOR_UNITS[q][1]
        blocks += [np.asarray(est) * f, np.asarray(sd) * f]
        fmts += ["%.8g"] * 6
    data = np.column_stack(blocks)
    row = " ".join(fmts)
    lines = [row % tuple(r) for r in data.tolist()]  # formatted once, written twice
    text = "\n".join(lines) + "\n" if lines else ""
    nav, csv = stem.with_suffix(".nav"), stem.with_suffix(".csv")
    nav.write_text(text)
    csv.write_text(",".join(columns(sensors)) + "\n" + text.replace(" ", ","))
    return nav, csv
