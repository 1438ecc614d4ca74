"""Readers and writers for recorded IMU, GNSS and reference-trajectory logs.

Two encodings of the same three tables:

* the i2Nav / KF-GINS text formats: whitespace separated, no header, one record per line;
* CSV with a header row naming the columns (any file ending in ``.csv``).

=========== =====================================================================================
table       columns (text order; the CSV header uses these names)
=========== =====================================================================================
IMU         ``time_s, dtheta_x_rad, dtheta_y_rad, dtheta_z_rad, dv_x_mps, dv_y_mps, dv_z_mps``:
            increments over the interval ending at ``time_s``, body forward-right-down
GNSS        ``time_s, lat_deg, lon_deg, height_m, sd_n_m, sd_e_m, sd_d_m``: antenna position
            and its per-epoch standard deviations (the update uses them as R)
reference   ``week, time_s, lat_deg, lon_deg, height_m, vel_n_mps, vel_e_mps, vel_d_mps,
            roll_deg, pitch_deg, heading_deg``
=========== =====================================================================================

Reading is fast (pandas' C parser) and strict: a malformed line, a wrong number of fields, a
time that does not increase, a gap in IMU time (an interval over 1.5 times the median) or an
unknown CSV column stops with a :class:`DataError` naming the file and line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

IMU_COLUMNS = ("time_s", "dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_mps", "dv_y_mps",
               "dv_z_mps")
GNSS_COLUMNS = ("time_s", "lat_deg", "lon_deg", "height_m", "sd_n_m", "sd_e_m", "sd_d_m")
REFERENCE_COLUMNS = ("week", "time_s", "lat_deg", "lon_deg", "height_m", "vel_n_mps", "vel_e_mps",
                     "vel_d_mps", "roll_deg", "pitch_deg", "heading_deg")
TABLES = {"imu": IMU_COLUMNS, "gnss": GNSS_COLUMNS, "reference": REFERENCE_COLUMNS}
FORMATS = ("text", "csv")


class DataError(ValueError):
    """A problem with a data file; the message names the file and, where known, the line."""


def _is_csv(path: Path) -> bool:
    return path.suffix.lower() == ".csv"


def _first_bad_line(path: Path, n_cols: int, sep, skip: int) -> str:
    """Slow scan for the first malformed line (only after the fast parser has failed)."""
    with path.open() as f:
        for lineno, line in enumerate(f, start=1):
            if lineno <= skip:
                continue
            parts = line.strip().split(sep) if sep else line.split()
            if len(parts) != n_cols:
                return f"{path}:{lineno}: expected {n_cols} fields, found {len(parts)}"
            try:
                vals = [float(p) for p in parts]
            except ValueError:
                return f"{path}:{lineno}: not a number in {line.strip()[:80]!r}"
            if not np.all(np.isfinite(vals)):
                return f"{path}:{lineno}: non-finite value"
    return f"{path}: could not be parsed"


def read_table(path, table: str) -> np.ndarray:
    """Read one table (``imu``, ``gnss`` or ``reference``) as a float array (n, k).

    The format follows the name: ``.csv`` is CSV with a header, anything else the KF-GINS
    whitespace text format.
    """
    path = Path(path)
    columns = TABLES[table]
    if not path.is_file():
        raise DataError(f"{path}: no such {table} file")
    csv = _is_csv(path)
    skip = 0
    if csv:
        with path.open() as f:
            header = [h.strip() for h in f.readline().strip().split(",")]
        unknown = [h for h in header if h not in columns]
        if unknown:
            raise DataError(f"{path}:1: unknown column `{unknown[0]}`; {table} columns are "
                            f"{', '.join(columns)}")
        missing = [c for c in columns if c not in header]
        if missing:
            raise DataError(f"{path}:1: missing column `{missing[0]}`")
        skip = 1
    try:
        df = pd.read_csv(path, sep="," if csv else r"\s+", header=None, skiprows=skip,
                         dtype=np.float64, engine="c", skip_blank_lines=False,
                         names=header if csv else None)
    except (ValueError, pd.errors.ParserError):
        raise DataError(_first_bad_line(path, len(columns), "," if csv else None, skip)) from None
    if csv:
        df = df[list(columns)]
    data = df.to_numpy()
    if data.ndim != 2 or data.shape[1] != len(columns) or not np.all(np.isfinite(data)):
        raise DataError(_first_bad_line(path, len(columns), "," if csv else None, skip))
    if len(data) < 2:
        raise DataError(f"{path}: needs at least two records, has {len(data)}")
    t = data[:, columns.index("time_s")]
    if table == "reference":
        t = t + data[:, 0] * 604800.0  # GPS week
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        raise DataError(f"{path}:{bad[0] + 2 + skip}: time does not increase "
                        f"({t[bad[0]]:.6f} then {t[bad[0] + 1]:.6f})")
    if table == "imu":
        med = np.median(dt)
        gap = np.flatnonzero(dt > 1.5 * med)
        if gap.size:
            k = gap[0]
            raise DataError(f"{path}:{k + 2 + skip}: gap in IMU time of {dt[k]:.6f} s "
                            f"(median interval {med:.6f} s)")
    return data


def write_table(path, table: str, data: np.ndarray) -> None:
    """Write a table in the format its name implies (see :func:`read_table`)."""
    path = Path(path)
    columns = TABLES[table]
    fmt = {"imu": ["%.6f"] + ["%.15e"] * 6,
           "gnss": ["%.6f", "%.12f", "%.12f", "%.6f", "%.6f", "%.6f", "%.6f"],
           "reference": ["%d", "%.6f", "%.12f", "%.12f", "%.6f"] + ["%.9f"] * 3 + ["%.10f"] * 3}[table]
    path.parent.mkdir(parents=True, exist_ok=True)
    if _is_csv(path):
        np.savetxt(path, data, fmt=fmt, delimiter=",", header=",".join(columns), comments="")
    else:
        np.savetxt(path, data, fmt=fmt, delimiter=" ")


@dataclass
class Log:
    """A recorded data set in SI units.

    ``imu_time`` (n + 1,) s: the start of the first interval, then the end of each;
    ``dtheta``, ``dv`` (n, 3); ``gnss_time`` (g,), ``gnss_lla`` (g, 3) rad/m, ``gnss_sd`` (g, 3) m;
    ``ref_time``/``ref_lla``/``ref_vel_n``/``ref_rph`` or None.
    """

    imu_time: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray
    gnss_time: np.ndarray
    gnss_lla: np.ndarray
    gnss_sd: np.ndarray
    ref_time: np.ndarray | None = None
    ref_lla: np.ndarray | None = None
    ref_vel_n: np.ndarray | None = None
    ref_rph: np.ndarray | None = None


def read_log(imu_path, gnss_path, reference_path=None, start_s=None, end_s=None,
             rate_hz: float | None = None) -> Log:
    """Read the three files, cut to [start_s, end_s] and check them against each other."""
    imu = read_table(imu_path, "imu")
    dt = np.diff(imu[:, 0])
    med = float(np.median(dt))
    if rate_hz is not None and abs(1.0 / med - rate_hz) > 0.01 * rate_hz:
        raise DataError(f"{imu_path}: sampled at {1 / med:.3f} Hz but `imu.rate_hz` is {rate_hz}")
    t = np.concatenate([[imu[0, 0] - med], imu[:, 0]])
    lo = -np.inf if start_s is None else start_s
    hi = np.inf if end_s is None else end_s
    keep = (t[1:] > lo) & (t[1:] <= hi)
    if keep.sum() < 2:
        raise DataError(f"{imu_path}: fewer than two IMU records between start_s and end_s")
    first = int(np.argmax(keep))
    last = first + int(keep.sum())
    imu_time = t[first:last + 1]
    g = read_table(gnss_path, "gnss")
    gk = (g[:, 0] > imu_time[0]) & (g[:, 0] <= imu_time[-1])
    log = Log(imu_time, imu[first:last, 1:4], imu[first:last, 4:7], g[gk, 0],
              np.column_stack([np.radians(g[gk, 1:3]), g[gk, 3]]), g[gk, 4:7])
    if np.any(log.gnss_sd <= 0):
        k = int(np.flatnonzero(np.any(g[:, 4:7] <= 0, axis=1))[0])
        line = k + 1 + _is_csv(Path(gnss_path))
        raise DataError(f"{gnss_path}:{line}: standard deviations must be positive")
    if reference_path is not None:
        r = read_table(reference_path, "reference")
        log.ref_time = r[:, 1]
        log.ref_lla = np.column_stack([np.radians(r[:, 2:4]), r[:, 4]])
        log.ref_vel_n = r[:, 5:8]
        log.ref_rph = np.radians(r[:, 8:11])
        if log.ref_time[0] > imu_time[0] + 1e-6 or log.ref_time[-1] < imu_time[-1] - 1e-6:
            raise DataError(f"{reference_path}: does not cover the IMU span "
                            f"[{imu_time[0]:.3f}, {imu_time[-1]:.3f}] s")
    return log


def read_scenario_yaml(path) -> dict:
    """The metadata written by :func:`export_scenario` (paths resolved beside it)."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no such scenario file")
    meta = yaml.safe_load(path.read_text())
    for k, v in meta.get("files", {}).items():
        meta["files"][k] = str(path.parent / v)
    return meta


def write_scenario_yaml(path, meta: dict, comment: str = "") -> None:
    """Write scenario metadata (see :func:`read_scenario_yaml`), with a leading comment."""
    import yaml

    path = Path(path)
    with path.open("w") as f:
        f.write("".join(f"# {line}\n" for line in comment.splitlines()))
        yaml.safe_dump(meta, f, sort_keys=False)
