"""IMU noise parameters from a static record: Allan deviation, fitted terms, an IMU preset.

    python studies/allan.py data.imu=static.txt                 # fit a recorded static log
    python studies/allan.py data.imu=static.csv base=tactical   # bias/scale keys from a preset
    python studies/allan.py preset=tactical hours=100 seed=1    # simulate a preset at rest, fit it
    python studies/allan.py preset=mems hours=50 rate_hz=250 out=outputs/allan/mems

Keys (``key=value``; each at most once):

* ``data.imu``: a static IMU log, insim's IMU table (KF-GINS text or CSV with a header;
  :func:`insim.formats.logs.read_table`): ``time_s``, ``dtheta_{x,y,z}_rad``,
  ``dv_{x,y,z}_mps``. The IMU must be at rest the whole time.
* ``preset``: instead of a log, simulate a static record of ``conf/imu/<preset>.yaml`` (or a
  preset file's path): ``hours`` long (default 100) at ``rate_hz`` (default 10; the fitted
  terms do not depend on the rate, and 100 h at 10 Hz takes about half a minute), with base
  seed ``seed`` (default 0), at latitude ``lat_deg`` (default 45). The tables then carry the
  truth.
* ``base``: a preset (name or path) whose bias, scale-factor, misalignment and quantisation
  keys go into the fitted preset (a static record cannot identify them); default: none
  (they are listed as comments and stay at the schema's 0).
* ``out``: the run directory (default ``outputs/allan/<time>``).

Writes into the run directory: ``allan.csv`` (per cluster time: the Allan deviation of each
axis, its 95 % band, the fitted curve and the edf; deg/h and micro-g), ``fit.csv`` /
``fit.md`` (per parameter and axis, and the triad's combined value: estimate, 95 % interval,
truth when simulated), ``imu_fit.yaml`` (an IMU preset: copy it to a ``--config-dir``'s
``imu/`` to use it as ``imu=imu_fit``; it is checked here by composing and validating a
configuration with it), and ``figures/allan_gyro.png``, ``figures/allan_accel.png``. The
method, its choices and references are in :mod:`insim.analysis.allan` and its modules.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from insim.analysis import allan
from insim.experiments import cli, config_groups
from insim.experiments.rundir import RunDirError, RunDirLock

KEYS = ("data.imu", "preset", "hours", "rate_hz", "seed", "lat_deg", "base", "out")
DEFAULTS = {"hours": 100.0, "rate_hz": 10.0, "seed": 0, "lat_deg": 45.0}
MAX_SAMPLES = 200_000_000
"""Largest simulated record (samples): some 10 GB of increments and work arrays."""


class UsageError(ValueError):
    """A bad command line (one line, naming the key)."""


def parse(argv: list[str]) -> dict:
    """``key=value`` pairs of :data:`KEYS`, typed and checked; :class:`UsageError` names the
    key of the first problem."""
    args: dict = {}
    for a in argv:
        key, sep, value = a.partition("=")
        if not sep or not key:
            raise UsageError(f"`{a}`: expected key=value with a key among {', '.join(KEYS)}")
        if key not in KEYS:
            raise UsageError(f"`{key}`: unknown key; the keys are {', '.join(KEYS)}")
        if key in args:
            raise UsageError(f"`{key}`: given twice")
        args[key] = value
    if ("data.imu" in args) == ("preset" in args):
        raise UsageError("`data.imu` / `preset`: give exactly one (a static log to fit, or a preset to "
                         "simulate at rest)")
    if "data.imu" in args:
        sim_keys = [k for k in ("hours", "rate_hz", "seed", "lat_deg") if k in args]
        if sim_keys:
            raise UsageError(f"`{sim_keys[0]}`: simulates a record, not allowed with data.imu")
    for key, kind in (("hours", float), ("rate_hz", float), ("seed", int), ("lat_deg", float)):
        raw = args.get(key, DEFAULTS[key])
        try:
            number: float = kind(raw)
        except ValueError:
            raise UsageError(f"`{key}`: must be {'an integer' if kind is int else 'a number'}, "
                             f"got {raw!r}") from None
        if not math.isfinite(number):
            raise UsageError(f"`{key}`: must be finite, got {raw}")
        args[key] = number
    if args["hours"] <= 0 or args["rate_hz"] <= 0:
        key = "hours" if args["hours"] <= 0 else "rate_hz"
        raise UsageError(f"`{key}`: must be positive, got {args[key]}")
    if args["seed"] < 0:
        raise UsageError(f"`seed`: must be non-negative, got {args['seed']}")
    if not -90 <= args["lat_deg"] <= 90:
        raise UsageError(f"`lat_deg`: must lie in [-90, 90] deg, got {args['lat_deg']}")
    if "preset" in args and args["hours"] * 3600 * args["rate_hz"] > MAX_SAMPLES:
        raise UsageError(f"`hours`: {args['hours']:g} h at {args['rate_hz']:g} Hz is more than "
                         f"{MAX_SAMPLES:.3g} samples; lower rate_hz (the fitted terms do not depend on it)")
    return args


def preset_file(name: str) -> Path:
    """A preset's file: a path, or the name of one of insim's ``conf/imu/*.yaml``."""
    path = Path(name)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise UsageError(f"{name}: no such preset file")
        return path
    path = allan.PRESET_DIR / f"{name}.yaml"
    if not path.is_file():
        names = sorted(p.stem for p in allan.PRESET_DIR.glob("*.yaml"))
        raise UsageError(f"`{name}`: no such IMU preset; one of {', '.join(names)} or a file")
    return path


def validate_preset(path: Path) -> None:
    """Compose and validate insim's default configuration with ``path`` as its IMU preset
    (``imu=<stem>`` from a temporary ``--config-dir``), as ``insim`` would; a
    :class:`~insim.experiments.config.ConfigError` names the key."""
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "imu").mkdir()
        (Path(tmp) / "imu" / "allan_fit_check.yaml").write_text(path.read_text())
        cli.compose_spec(["imu=allan_fit_check"], config_dir=tmp)


def _fmt(v: float) -> str:
    return "-" if np.isnan(v) else "inf" if np.isinf(v) else f"{v:.4g}"


def _interval(r: dict) -> str:
    return f"[{_fmt(r['lo95'])}, {_fmt(r['hi95'])}]" if r["identified"] else "not identified"


def fit_markdown(rows: list[dict], fit: allan.ImuFit, source: str, simulated: bool) -> str:
    """``fit.md``: the record, then per sensor the fitted parameters (and the truth when simulated)."""
    lines = [f"# IMU noise from a static record: {source}\n",
             f"{fit.n} samples at {fit.fs:g} Hz ({fit.duration_s / 3600:.4g} h); overlapping Allan "
             f"variance at {len(fit.gyro.curve.tau)} cluster times from {fit.gyro.curve.tau[0]:.4g} s to "
             f"{fit.gyro.curve.tau[-1]:.4g} s; 95 % intervals (insim.analysis.allan). `xyz`: the triad's "
             "value (RMS of the axes; the Gauss-Markov sd and time over the axes where the time is "
             "identified, the time their geometric mean), as in imu_fit.yaml.\n"]
    for kind in allan.KINDS:
        lines += [f"\n## {'Gyro' if kind == 'gyro' else 'Accelerometer'}\n",
                  "| parameter | axis | estimate | 95 % interval |" + (" truth |" if simulated else ""),
                  "|---|---|---|---|" + ("---|" if simulated else "")]
        lines += [f"| {r['parameter']} | {r['axis']} | {_fmt(r['estimate'])} | {_interval(r)} |"
                  + (f" {_fmt(r['truth'])} |" if simulated else "") for r in rows if r["sensor"] == kind]
    lines += ["", "Not identifiable from a static log (constants, removed with the mean): the turn-on "
                  "biases, scale factors and misalignments.", ""]
    lines += [f"- note: {n}" for n in fit.notes]
    return "\n".join(lines) + "\n"


def console_summary(rows: list[dict], fit: allan.ImuFit, out_dir: Path, simulated: bool) -> str:
    """The triads' fitted values and the notes, as printed."""
    lines = [f"allan: {fit.n} samples at {fit.fs:g} Hz ({fit.duration_s / 3600:.4g} h) -> {out_dir}"]
    lines += [f"  {r['sensor']:5s} {r['parameter']:24s} {_fmt(r['estimate']):>10s}  95 % {_interval(r)}"
              + (f"  truth {_fmt(r['truth'])}" if simulated else "") for r in rows if r["axis"] == "xyz"]
    lines += [f"  note: {n}" for n in fit.notes]
    return "\n".join(lines)


def run(args: dict) -> Path:
    """Read or simulate the record, fit it and write the run directory (module docstring)."""
    out_dir = Path(args.get("out") or Path("outputs") / "allan" / time.strftime("%Y-%m-%d_%H-%M-%S"))
    base_name = args.get("base")
    base = allan.read_preset(preset_file(base_name)) if base_name else None
    truth = None
    if "data.imu" in args:
        record = allan.read_static_log(args["data.imu"])
        source = str(args["data.imu"])
    else:
        path = preset_file(args["preset"])
        truth = allan.preset_spec(allan.read_preset(path))
        record = allan.simulate_static(truth, args["rate_hz"], args["hours"] * 3600,
                                       np.random.default_rng(args["seed"]), lat_deg=args["lat_deg"])
        source = (f"simulated at rest from {path.name}, {args['hours']:g} h at {args['rate_hz']:g} Hz, "
                  f"seed {args['seed']}")
    if out_dir.exists() and not out_dir.is_dir():
        raise RunDirError(f"`out`: {out_dir} is a file, not a directory")
    with RunDirLock(out_dir):
        fit = allan.fit_record(record)
        lo, hi = config_groups.IMU_RATE_HZ
        rate = fit.fs if lo <= fit.fs <= hi else None
        if rate is None:
            fit.notes.append(f"the record's rate ({fit.fs:g} Hz) is outside insim's IMU rates ({lo}-{hi} "
                             "Hz): imu_fit.yaml leaves rate_hz at the schema's default")
        rows = allan.fit_rows(fit, truth)
        pd.DataFrame(allan.curve_rows(fit)).to_csv(out_dir / "allan.csv", index=False, float_format="%.8g")
        pd.DataFrame(rows).to_csv(out_dir / "fit.csv", index=False, float_format="%.8g")
        (out_dir / "fit.md").write_text(fit_markdown(rows, fit, source, truth is not None))
        validate_preset(allan.write_preset(out_dir / "imu_fit.yaml", fit, base, rate, base_name))
        figures = out_dir / "figures"
        figures.mkdir(parents=True, exist_ok=True)
        for kind in allan.KINDS:
            allan.figure(fit.sensor(kind)).savefig(figures / f"allan_{kind}.png", dpi=150)
    print(console_summary(rows, fit, out_dir, truth is not None))
    return out_dir


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        run(parse(argv))
    except (ValueError, OSError) as e:  # UsageError, DataError, ConfigError, RunDirError, a bad record
        print(f"allan: error: {' '.join(str(e).split())}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
