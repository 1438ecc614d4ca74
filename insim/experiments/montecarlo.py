"""Monte Carlo execution: seeds x models, parallel, resumable, with tidy result tables.

One task is one run index r: it realises the scenario once (``SeedSequence(seed,
spawn_key=(r,))``) and runs every requested model on the same measurements. Tasks go through
joblib with the configured backend (``loky`` processes, ``threading``, or ``dask`` via
``joblib.parallel_config(backend="dask")``; without an address a local cluster is started).
Results travel back to the main process, which writes each (model, run) atomically as
``runs/<model>_run<r>.npz`` (temporary file, then ``os.replace``). A rerun into the same
directory reuses every stored result whose fingerprint matches and computes only what is
missing, so an interrupted study resumes and the tables come out identical. Run 0's results
also carry the flown ground track, and the figure runs' the per-epoch figure series, so the
figures (:mod:`insim.experiments.plots`, drawn by the caller) need nothing but the stored
results. The runner imports neither the configuration nor the plots.

Storage safety: every result file carries the fingerprint of its configuration
(:func:`insim.experiments.study.fingerprint`) and the version of the result layout
(:data:`RESULTS_VERSION`). A run directory that holds results of another configuration is
refused (:func:`check_results`, a :class:`~insim.experiments.rundir.RunDirError`), never
overwritten; a damaged file (empty, truncated, not an insim result) or one of an older layout
is recomputed, with a note on stderr; the tables check every stored fingerprint again when
they are built. Files are written atomically and with the user's umask (like every other
file; ``tempfile.mkstemp`` alone would leave 0600). :func:`run_study` holds the run
directory's lock (:class:`~insim.experiments.rundir.RunDirLock`) while it writes.

Each run gets a verdict (:func:`insim.analysis.metrics.consistency_verdict`): ``status`` ok,
inconsistent (a chi-square consistency test failed) or diverged (a divergence test of the
filter tripped), with the ``reason``. Diverged runs stay out of every mean; inconsistent runs
are kept by default (``StudySpec.exclude_inconsistent`` leaves them out), counted, and
reported loudly on the console.

Tables (the output contract of the README): ``runs.csv``, ``summary.csv`` (counts; mean and 95 %
interval over the runs kept), ``compare.csv`` (paired differences by run: mean, t
interval, two-sided paired t-test p-value, and the Wilcoxon signed-rank p-value beside it)
and ``nees.csv`` (run-averaged NEES/9 and NIS/3 per epoch with their chi-square bands).

Intervals. ``summary.csv``'s ``<metric>_ci95_lo/_hi`` are bias-corrected and accelerated
(BCa) bootstrap intervals of the mean [1]_: :data:`BOOTSTRAP_RESAMPLES` resamples drawn with
a fixed seed (:data:`BOOTSTRAP_SEED`), so the tables are byte-identical on a rerun. Every
bound is a quantile of resampled means, so it lies between the smallest and the largest run
value: an RMS, a max, an sd or a NEES (positive and right-skewed) never gets a negative
bound, which the symmetric Student-t interval gives at small n (``7.82 [-0.671, 16.3]``
cm). BCa corrects the percentile interval for the skew of the mean's distribution
(the acceleration, from the jackknife) and for its median bias. Its coverage is approximate
and falls short of 95 % at very small n (at n = 2 it is the range of the two values); a
constant metric gets the degenerate interval [mean, mean]. ``compare.csv`` keeps the
Student-t interval for paired differences: a difference can be negative, the differences of
paired runs are close to symmetric, and the paired t-test beside it uses the same t
distribution (the Wilcoxon p-value is there for when they are not).

References
----------
.. [1] B. Efron, "Better bootstrap confidence intervals", *J. Am. Stat. Assoc.* 82 (1987),
       171-185; B. Efron, R. Tibshirani, *An Introduction to the Bootstrap* (1993), ch. 14.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import sys
import warnings
import zipfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from ..analysis import metrics
from ..base.records import nearest_index
from ..base.rotations import dcm_to_euler
from ..formats.solutions import write_solution
from ..navigation import ekf as nav_filter
from ..navigation.error_state import N_NAV, QUANTITIES
from ..simulation import scenario
from . import rundir
from .rundir import RunDirError, RunDirLock
from .study import StudySpec, fingerprint

RUN_COLUMNS = ["model", "seed", "pos_rms_m", "pos_max_m", "vel_rms_mps", "roll_rms_deg",
               "pitch_rms_deg", "heading_rms_deg", "nees_nav", "diverged"]
EXTRA_COLUMNS = ["nis", "nees_full", "pos_sd_m", "vel_sd_mps", "roll_sd_deg", "pitch_sd_deg",
                 "heading_sd_deg", "innov_rms_m", "resid_rms_m", "n_states", "base_seed"]
OUTAGE_COLUMNS = ["gnss_epochs", "outage_s", "aided_pos_rms_m", "outage_pos_rms_m",
                  "outage_pos_max_m", "outage_pos_end_m", "outage_vel_max_mps",
                  "outage_heading_max_deg"]
"""GNSS coverage and outage columns of ``runs.csv`` (:func:`insim.analysis.metrics.run_metrics`)."""
GAP_COLUMNS = ["start_s", "end_s", "duration_s", "pos_max_m", "pos_end_m", "vel_end_mps",
               "heading_end_deg"]
"""Columns of a stored run's ``outages`` series and of ``outages.csv`` (one row per gap,
:func:`insim.analysis.metrics.outage_table`)."""
STATUS_COLUMNS = ["status", "reason"]
"""The last columns of ``runs.csv``: the run's verdict, ok | inconsistent | diverged, and why
(:func:`insim.analysis.metrics.consistency_verdict`)."""
NON_METRICS = {"model", "seed", "diverged", "n_states", "base_seed", *STATUS_COLUMNS}
RESULTS_VERSION = 4
"""Layout of the stored results; a stored result of another version is recomputed (2: rows
carry ``status`` and ``reason``; 3: records at ``metrics.rate_hz`` with outages scored; 4:
the figure runs carry the navigation solution).
Bump it whenever ``run_task``'s rows or series change."""
BOOTSTRAP_RESAMPLES = 9999
"""Resamples of the BCa bootstrap intervals of ``summary.csv``."""
BOOTSTRAP_SEED = 20080101
"""Seed of the bootstrap resampling (fixed: the tables are byte-identical on a rerun)."""
Note = Callable[[str], None]


# --- one task -------------------------------------------------------------------------------
TRACK_RUN = 0
"""The run whose stored results carry the flown track (the truth is the same in every run)."""


def _series(sol, sc, row_series, full: bool, track: bool) -> dict:
    """The per-epoch series stored with one (model, run) result.

    Always, at the epoch records (the GNSS epochs and a 1 Hz grid,
    :func:`insim.base.records.record_indices`): ``t_s`` (e,) times from the start (s),
    ``nees_nav`` (e,) NEES / 9 and ``nis_epoch`` (e,) NIS / 3 (NaN at records without a
    GNSS epoch); at the GNSS epochs ``gnss_t_s`` (g,) and ``nis`` (g,) NIS / 3; the GNSS
    gaps ``gaps`` (k, 2) s from the start and one row per gap ``outages`` (k, 7), columns
    :data:`GAP_COLUMNS`. With ``track``: the flown ground track for the flight figure,
    ``track_t_s`` (k,) s and ``track_lla`` (k, 3) rad/rad/m at about 1 Hz
    (:func:`insim.analysis.metrics.flown_track`). With ``full`` (the figure runs), at every
    record (``rec_t_s`` (m,), ``metrics.rate_hz``; ``rec_epoch`` (m,) marks the epoch
    records; ``t0_s`` the start time): the solution ``sol_lla``, ``sol_vel_n``, ``sol_rph``,
    errors, sigmas, and per sensor quantity of the model its total estimate ``est_<q>``, sd
    ``sd_<q>`` and, when the truth is known, its total truth ``true_<q>``; at the GNSS epochs
    innovations and residuals (all (m, 3) or (g, 3), SI units).
    """
    rows = sol.epoch_rows
    nis_rec = np.full(len(sol.time), np.nan)
    if len(sol.gnss_time):
        at = np.searchsorted(sol.record_index, nearest_index(sc.time, sol.gnss_time))
        nis_rec[np.clip(at, 0, len(nis_rec) - 1)] = row_series["nis"]
    out = {"t_s": row_series["t_s"][rows], "nees_nav": row_series["nees_nav"][rows],
           "nis_epoch": nis_rec[rows], "gnss_t_s": sol.gnss_time - sc.time[0],
           "nis": row_series["nis"], "gaps": row_series["gaps"],
           "outages": np.array([[o[c] for c in GAP_COLUMNS] for o in row_series["outages"]],
                               float).reshape(-1, len(GAP_COLUMNS))}
    if track:
        out["track_t_s"], out["track_lla"] = metrics.flown_track(sc)
    if not full:
        return out
    err = row_series["err"]
    out.update(
        t0_s=np.float64(sc.time[0]), rec_epoch=sol.epoch, sol_lla=sol.lla, sol_vel_n=sol.vel_n,
        sol_rph=dcm_to_euler(np.nan_to_num(sol.C_bn)), rec_t_s=row_series["t_s"], nav_err=err.nav,
        rph_err=err.rph, sigma=sol.sigma,
        rph_sigma=metrics.euler_sigma(sol), innovation=sol.innovation,
        innovation_sd=np.sqrt(np.einsum("kii->ki", sol.S)), residual=sol.residual)
    truth = metrics.true_sensor_state(sol, sc, sol.record_index)
    for q in QUANTITIES:
        if not metrics.quantity_slices(sol.model, q):
            continue
        out[f"est_{q}"] = metrics.quantity_total(sol.model, sol.sensor, q)
        out[f"sd_{q}"] = metrics.quantity_sigma(sol.model, sol.var, q)
        true_q = metrics.quantity_total(sol.model, truth, q)
        if np.all(np.isfinite(true_q)):
            out[f"true_{q}"] = true_q
    return out


def run_task(spec: StudySpec, run: int, models: list[str], full: bool) -> dict:
    """Realise run ``run`` (or load the replayed log) and run the given models on it.

    The scenario keeps its truth at the records of ``spec.rate_hz`` and every model records
    there. Returns {model: {"row": runs.csv row, "series": per-epoch arrays}}; ``full``
    keeps the figure series (see :func:`_series`), and run :data:`TRACK_RUN` carries the
    flown track.
    """
    if spec.replay is not None:
        from ..simulation.replay import replay_scenario

        sc = replay_scenario(spec.replay, spec.rate_hz)
    else:
        sc = scenario.build(spec.scenario, spec.seed, run, rate_hz=spec.rate_hz)
    out = {}
    for name in models:
        model = spec.models[name]
        sol = nav_filter.run(model, sc.measurements, rate_hz=spec.rate_hz,
                             cov_every=spec.cov_every)
        row, ser = metrics.run_metrics(sol, sc, spec.skip_s)
        verdict = metrics.consistency_verdict(sol, ser, spec.skip_s)
        row.update(model=name, seed=run, n_states=model.n_states, base_seed=spec.seed,
                   status=verdict.status, reason=verdict.reason)
        out[name] = {"row": row, "series": _series(sol, sc, ser, full, track=run == TRACK_RUN)}
        del sol, ser
    return out


# --- storage ---------------------------------------------------------------------------------
RUN_FILE = re.compile(r"^(?P<model>.+)_run(?P<run>\d{5,})\.npz$")
"""Names of stored results, ``<model>_run<r>.npz`` (see :func:`run_path`)."""


def run_path(out_dir: Path, model: str, run: int) -> Path:
    return Path(out_dir) / "runs" / f"{model}_run{run:05d}.npz"


def _atomic(path: Path, write) -> None:
    """Write ``path`` atomically: ``write(tmp)`` into a new temporary file beside it, then
    ``os.replace``. The temporary file is created with mode 0666, which the kernel reduces by
    the umask as for any new file (``tempfile.mkstemp`` would leave 0600)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            break
        except FileExistsError:
            continue
    os.close(fd)
    try:
        write(tmp)  # opens the existing file by name: its mode stays
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def save_result(path: Path, result: dict, fp: str) -> None:
    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, _row=json.dumps(result["row"]), _fingerprint=fp,
                     _version=RESULTS_VERSION,
                     **{k: np.asarray(v) for k, v in result["series"].items()})
    _atomic(path, write)


_UNREADABLE = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)
"""What reading a damaged result raises (empty: EOFError; truncated: BadZipFile, ...)."""


def load_result(path: Path) -> dict | None:
    """A stored result: ``row``, ``fingerprint``, ``version`` and ``series``; None if the file
    cannot be read (missing, empty, truncated, not an insim result)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {"row": json.loads(str(z["_row"])), "fingerprint": str(z["_fingerprint"]),
                    "version": int(z["_version"]) if "_version" in z.files else 1,
                    "series": {k: z[k] for k in z.files if not k.startswith("_")}}
    except _UNREADABLE:
        return None


def stored_header(path: Path) -> tuple[str, int] | None:
    """``(fingerprint, version)`` of a stored result, reading nothing else (None if the file
    cannot be read; results written before versions existed are version 1)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            version = int(z["_version"]) if "_version" in z.files else 1
            return str(z["_fingerprint"]), version
    except _UNREADABLE:
        return None


def stored_fingerprint(path: Path) -> str | None:
    """The fingerprint of a stored result, reading nothing else (None if unreadable)."""
    header = stored_header(path)
    return None if header is None else header[0]


def write_csv(df: pd.DataFrame, path: Path) -> None:
    _atomic(Path(path), lambda tmp: df.to_csv(tmp, index=False, float_format="%.10g"))


def _stderr_note(message: str) -> None:
    print(f"insim: note: {message}", file=sys.stderr)


def _fingerprints(spec: StudySpec, names: Iterable[str]) -> dict[str, str | None]:
    """Fingerprints by model name; None for a name the configuration does not define."""
    known = spec.config.get("model", {}) if spec.config else {}
    return {m: fingerprint(spec, m) if m in known else None for m in names}


def scan_results(spec: StudySpec, out_dir: Path) -> dict[str, list[Path]]:
    """Classify every stored result ``runs/<model>_run<r>.npz`` of a run directory.

    Returns lists of paths under ``"current"`` (this configuration, this layout),
    ``"stale"`` (this configuration, an older layout: recompute), ``"damaged"`` (cannot be
    read: recompute) and ``"foreign"`` (another configuration: its fingerprint differs from
    this study's for that model, or the model is unknown to this configuration).
    Temporary files of an interrupted write are ignored.
    """
    out: dict[str, list[Path]] = {"current": [], "stale": [], "damaged": [], "foreign": []}
    runs_dir = Path(out_dir) / "runs"
    if not runs_dir.is_dir():
        return out
    files = {p: m["model"] for p in sorted(runs_dir.iterdir())
             if (m := RUN_FILE.match(p.name)) is not None}
    fps = _fingerprints(spec, set(files.values()))
    for p, model in files.items():
        header = stored_header(p)
        if header is None:
            out["damaged"].append(p)
        elif header[0] != fps[model]:
            out["foreign"].append(p)
        elif header[1] != RESULTS_VERSION:
            out["stale"].append(p)
        else:
            out["current"].append(p)
    return out


def _foreign_error(out_dir: Path, path: Path) -> RunDirError:
    return RunDirError(f"`hydra.run.dir`: {out_dir} holds results of another configuration "
                       f"(runs/{path.name}); choose another run directory, or delete runs/ to "
                       "start over")


def check_results(spec: StudySpec, out_dir: Path) -> dict[str, list[Path]]:
    """Refuse a run directory that holds another configuration's results.

    Returns :func:`scan_results`'s classification; raises
    :class:`~insim.experiments.rundir.RunDirError` (one line, naming the first foreign file)
    if any stored result is foreign. Results of the same configuration for models or runs
    this study does not use are accepted (a subset, or fewer seeds, of an earlier study).
    """
    scan = scan_results(spec, out_dir)
    if scan["foreign"]:
        raise _foreign_error(out_dir, scan["foreign"][0])
    return scan


# --- execution -------------------------------------------------------------------------------
@contextlib.contextmanager
def _backend(spec: StudySpec):
    import joblib

    if spec.backend != "dask":
        yield spec.backend
        return
    from dask.distributed import Client, LocalCluster

    if spec.dask_address:
        client = Client(spec.dask_address)
        cluster = None
    else:
        n = os.cpu_count() if spec.n_jobs == -1 else spec.n_jobs
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, dashboard_address=None)
        client = Client(cluster)
    try:
        with joblib.parallel_config(backend="dask"):
            yield "dask"
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _in_study(spec: StudySpec, path: Path) -> tuple[str, int] | None:
    """(model, run) of a stored result's name if the study uses it, else None."""
    m = RUN_FILE.match(path.name)
    if m is None or m["model"] not in spec.models or int(m["run"]) >= spec.seeds:
        return None
    return m["model"], int(m["run"])


def _note_files(note: Note, paths: list[Path], one: str, many: str) -> None:
    """One note for stored results that are recomputed (``one``/``many``: what is wrong with
    them, singular and plural)."""
    if not paths:
        return
    names = ", ".join(f"runs/{p.name}" for p in paths[:3]) + (", ..." if len(paths) > 3 else "")
    if len(paths) == 1:
        note(f"{names} {one}; recomputing it")
    else:
        note(f"{len(paths)} stored results {many}: {names}; recomputing them")


def missing(spec: StudySpec, out_dir: Path, note: Note | None = None,
            redo: Iterable[tuple[str, int]] = ()) -> dict[int, list[str]]:
    """Runs still to compute: {run: [models]}.

    A (model, run) is missing when no result of this configuration and layout is stored
    for it: none at all, a damaged file, a file of an older layout (each noted through
    ``note``), or one of ``redo``. Raises :class:`~insim.experiments.rundir.RunDirError` if
    a stored result belongs to another configuration (:func:`check_results`).
    """
    scan = check_results(spec, out_dir)
    if note is not None:
        _note_files(note, [p for p in scan["damaged"] if _in_study(spec, p)],
                    "is damaged (empty, truncated or not an insim result)",
                    "are damaged (empty, truncated or not insim results)")
        _note_files(note, [p for p in scan["stale"] if _in_study(spec, p)],
                    "was written by an older insim", "were written by an older insim")
    current = {_in_study(spec, p) for p in scan["current"]} - set(redo)
    todo: dict[int, list[str]] = {}
    for run in range(spec.seeds):
        for name in spec.models:
            if (name, run) not in current:
                todo.setdefault(run, []).append(name)
    return todo


def execute(spec: StudySpec, out_dir: Path, note: Note | None = _stderr_note,
            redo: Iterable[tuple[str, int]] = ()) -> int:
    """Compute every missing (model, run) of a study into ``out_dir/runs`` (see
    :func:`missing`; ``redo`` forces some); returns how many tasks ran.

    Raises :class:`~insim.experiments.rundir.RunDirError` before computing anything if the
    directory holds another configuration's results. An interruption (Ctrl-C) leaves every
    result written so far intact: each is written atomically.
    """
    from joblib import Parallel, delayed
    from tqdm.auto import tqdm

    todo = missing(spec, out_dir, note, redo)
    if not todo:
        return 0
    fps = {m: fingerprint(spec, m) for m in spec.models}
    tasks = [(run, models) for run, models in sorted(todo.items())]
    with _backend(spec) as backend:
        n_jobs = 1 if len(tasks) == 1 else spec.n_jobs
        par = Parallel(n_jobs=n_jobs, backend=None if backend == "dask" else backend,
                       return_as="generator")
        gen = par(delayed(run_task)(spec, run, models, run < spec.figure_runs)
                  for run, models in tasks)
        bar = tqdm(total=len(tasks), desc=f"{spec.name}: runs", unit="run",
                   disable=not spec.progress or None, leave=False)
        try:
            for (run, _), result in zip(tasks, gen, strict=True):
                for name, res in result.items():
                    save_result(run_path(out_dir, name, run), res, fps[name])
                bar.update(1)
        finally:
            bar.close()
    return len(tasks)


# --- tables ----------------------------------------------------------------------------------
class DamagedResults(RuntimeError):
    """Stored results that could not be read when the tables were built (``keys``: their
    (model, run))."""

    def __init__(self, keys: list[tuple[str, int]], paths: list[Path]):
        super().__init__(f"{len(paths)} stored results cannot be read: "
                         + ", ".join(str(p) for p in paths[:3]))
        self.keys, self.paths = keys, paths


def load_all(spec: StudySpec, out_dir: Path) -> dict[tuple[str, int], dict]:
    """Every stored result of the study, each checked against this configuration.

    Raises :class:`~insim.experiments.rundir.RunDirError` if a result's fingerprint is
    another configuration's, and :class:`DamagedResults` if some are missing, cannot be read
    or are of another layout (:func:`run_study` recomputes those).
    """
    out_dir = Path(out_dir)
    fps = {m: fingerprint(spec, m) for m in spec.models}
    out, bad, bad_paths = {}, [], []
    for name in spec.models:
        for run in range(spec.seeds):
            p = run_path(out_dir, name, run)
            r = load_result(p)
            if r is not None and r["fingerprint"] != fps[name]:
                raise _foreign_error(out_dir, p)
            if r is None or r["version"] != RESULTS_VERSION:
                bad.append((name, run))
                bad_paths.append(p)
                continue
            out[(name, run)] = r
    if bad:
        raise DamagedResults(bad, bad_paths)
    return out


def runs_table(results: dict, model_order) -> pd.DataFrame:
    rows = [r["row"] for r in results.values()]
    df = pd.DataFrame(rows)
    df["model"] = pd.Categorical(df["model"], categories=list(model_order), ordered=True)
    df = df.sort_values(["model", "seed"]).reset_index(drop=True)
    df["model"] = df["model"].astype(str)
    first = RUN_COLUMNS + [c for c in EXTRA_COLUMNS + OUTAGE_COLUMNS if c in df]
    last = [c for c in STATUS_COLUMNS if c in df]
    return df[first + [c for c in df.columns if c not in first + last] + last]


def bootstrap_ci(x: np.ndarray, level: float = 0.95, resamples: int = BOOTSTRAP_RESAMPLES,
                 seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """BCa bootstrap interval of the mean of ``x`` (finite, at least 2 values).

    Efron's bias-corrected and accelerated percentile interval (see the module docstring):
    ``resamples`` means of resamples drawn with ``numpy.random.default_rng(seed)``, the
    bias correction ``z0`` from the fraction of them below the sample mean (ties count
    half), the acceleration from the jackknife of the mean. Every bound is a quantile of
    resampled means, hence within ``[min(x), max(x)]``. Deterministic for a given ``x``.
    """
    x = np.asarray(x, float)
    n = len(x)
    m = float(np.mean(x))
    if np.all(x == x[0]):
        return m, m
    rng = np.random.default_rng(seed)
    means = np.empty(resamples)
    chunk = max(1, 2**20 // n)  # bounded memory at any number of runs
    for s in range(0, resamples, chunk):
        k = min(chunk, resamples - s)
        means[s:s + k] = x[rng.integers(0, n, size=(k, n))].mean(axis=1)
    below = (np.sum(means < m) + 0.5 * np.sum(means == m)) / resamples
    z0 = stats.norm.ppf(np.clip(below, 0.5 / resamples, 1 - 0.5 / resamples))
    jack = (n * m - x) / (n - 1)
    d = jack.mean() - jack
    ss = np.sum(d**2)
    acc = np.sum(d**3) / (6.0 * ss**1.5) if ss > 0 else 0.0
    z = stats.norm.ppf([(1 - level) / 2, (1 + level) / 2])
    q = stats.norm.cdf(z0 + (z0 + z) / (1 - acc * (z0 + z)))
    lo, hi = np.quantile(means, q)
    return float(lo), float(hi)


def _student_t(x: np.ndarray) -> tuple[float, float]:
    """Student-t 95 % interval of the mean of x (two or more values)."""
    m = float(np.mean(x))
    h = stats.t.ppf(0.975, len(x) - 1) * np.std(x, ddof=1) / np.sqrt(len(x))
    return m - h, m + h


def _mean_ci(x: np.ndarray, interval=bootstrap_ci):
    """Mean of the finite values and their 95 % interval by ``interval`` (BCa bootstrap for
    ``summary.csv``; :func:`_student_t` for the paired differences of ``compare.csv``, which
    may be negative); NaN bounds below two values."""
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return np.nan, np.nan, np.nan
    m = float(np.mean(x))
    if len(x) < 2:
        return m, np.nan, np.nan
    lo, hi = interval(x)
    return m, float(lo), float(hi)


def metric_columns(runs: pd.DataFrame) -> list[str]:
    return [c for c in runs.columns if c not in NON_METRICS]


def run_status(runs: pd.DataFrame) -> pd.Series:
    """Each run's status, ok | inconsistent | diverged (from ``diverged`` alone for tables
    without a ``status`` column)."""
    diverged = runs["diverged"].astype(bool)
    if "status" not in runs:
        return pd.Series(np.where(diverged, "diverged", "ok"), index=runs.index)
    return runs["status"].where(~diverged, "diverged").astype(str)


def _kept(runs: pd.DataFrame, exclude_inconsistent: bool) -> pd.Series:
    status = run_status(runs)
    return (status == "ok") | ((status == "inconsistent") & (not exclude_inconsistent))


def summary_table(runs: pd.DataFrame, exclude_inconsistent: bool = False) -> pd.DataFrame:
    """Per model: counts ``n_runs, n_diverged, n_inconsistent, n_ok``, then per metric the
    mean and BCa bootstrap 95 % interval over the runs kept (never the diverged ones; the
    inconsistent ones unless ``exclude_inconsistent``)."""
    out = []
    status = run_status(runs)
    kept = _kept(runs, exclude_inconsistent)
    for name, g in runs.groupby("model", sort=False):
        st = status[g.index]
        row = {"model": name, "n_runs": len(g), "n_diverged": int((st == "diverged").sum()),
               "n_inconsistent": int((st == "inconsistent").sum()), "n_ok": int((st == "ok").sum())}
        ok = g[kept[g.index]]
        for c in metric_columns(runs):
            row[f"{c}_mean"], row[f"{c}_ci95_lo"], row[f"{c}_ci95_hi"] = _mean_ci(ok[c].to_numpy(float))
        out.append(row)
    return pd.DataFrame(out)


def compare_table(runs: pd.DataFrame, pairs, exclude_inconsistent: bool = False) -> pd.DataFrame:
    """Paired differences a - b per run: mean, Student-t interval, paired t-test and Wilcoxon
    p, over the runs kept in both models (as in :func:`summary_table`). Differences can be
    negative and are close to normal, so the t interval is the right one here."""
    out = []
    kept = _kept(runs, exclude_inconsistent)
    for a, b in pairs:
        A = runs[runs.model == a].set_index("seed")
        B = runs[runs.model == b].set_index("seed")
        kA = kept[runs.model == a].set_axis(A.index)
        kB = kept[runs.model == b].set_axis(B.index)
        both = A.index.intersection(B.index)
        ok = both[(kA.loc[both] & kB.loc[both]).to_numpy()]
        for c in metric_columns(runs):
            d = (A.loc[ok, c] - B.loc[ok, c]).to_numpy(float)
            d = d[np.isfinite(d)]
            mean, lo, hi = _mean_ci(d, _student_t)
            p = p_w = np.nan
            if len(d) >= 2 and np.any(d != 0):
                p = float(stats.ttest_1samp(d, 0.0).pvalue)
                p_w = float(stats.wilcoxon(d).pvalue) if len(d) >= 6 else np.nan
            with warnings.catch_warnings():  # a metric without finite values (no truth)
                warnings.simplefilter("ignore", RuntimeWarning)
                base = float(np.nanmean(B.loc[ok, c])) if len(ok) else np.nan
            out.append({"model_a": a, "model_b": b, "metric": c, "mean_diff": mean,
                        "ci95_lo": lo, "ci95_hi": hi, "p_value": p, "n_pairs": len(d),
                        "rel_diff": mean / base if base else np.nan, "p_wilcoxon": p_w})
    return pd.DataFrame(out, columns=["model_a", "model_b", "metric", "mean_diff", "ci95_lo",
                                      "ci95_hi", "p_value", "n_pairs", "rel_diff", "p_wilcoxon"])


def _kept_result(row: dict, exclude_inconsistent: bool) -> bool:
    status = "diverged" if row["diverged"] else row.get("status", "ok")
    return status == "ok" or (status == "inconsistent" and not exclude_inconsistent)


def nees_table(results: dict, spec: StudySpec) -> pd.DataFrame:
    frames = []
    for name in spec.models:
        ok = [results[(name, r)] for r in range(spec.seeds)
              if _kept_result(results[(name, r)]["row"], spec.exclude_inconsistent)]
        if not ok:
            continue
        t = ok[0]["series"]["t_s"]
        ne = np.array([r["series"]["nees_nav"] for r in ok])
        n = len(ok)
        lo, hi = metrics.chi2_band(n, N_NAV)
        with warnings.catch_warnings():  # an epoch without any NEES (no truth) is NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            anees = np.nanmean(ne, axis=0)
        df = pd.DataFrame({"model": name, "t_s": t, "anees_nav": anees,
                           "lo95": lo, "hi95": hi, "n_runs": n})
        nis = np.array([r["series"]["nis_epoch"] for r in ok])
        nlo, nhi = metrics.chi2_band(n, 3)
        with warnings.catch_warnings():  # an epoch record inside a GNSS gap has no NIS
            warnings.simplefilter("ignore", RuntimeWarning)
            df["anis"] = np.nanmean(nis, axis=0)
        df["nis_lo95"], df["nis_hi95"] = nlo, nhi
        frames.append(df)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(
        columns=["model", "t_s", "anees_nav", "lo95", "hi95"])


def outages_table(results: dict, model_order) -> pd.DataFrame:
    """One row per (model, run, GNSS gap): ``model``, ``seed``, ``outage`` (its number in
    the run) and :data:`GAP_COLUMNS` (times from the start, s; errors at the gap's last
    record and its worst inside it). Empty, with these columns, when no run had a gap."""
    frames = []
    for name in model_order:
        for (m, r), res in sorted(results.items(), key=lambda kv: kv[0][1]):
            if m != name or not len(res["series"]["outages"]):
                continue
            df = pd.DataFrame(res["series"]["outages"], columns=GAP_COLUMNS)
            df.insert(0, "outage", np.arange(len(df)))
            df.insert(0, "seed", r)
            df.insert(0, "model", name)
            frames.append(df)
    if not frames:
        return pd.DataFrame(columns=["model", "seed", "outage", *GAP_COLUMNS])
    return pd.concat(frames, ignore_index=True)


def tables(spec: StudySpec, out_dir: Path) -> dict[str, pd.DataFrame]:
    """Build and write runs, summary, compare and nees tables from the stored results.

    Every stored result is checked against this configuration first (:func:`load_all`).
    """
    out_dir = Path(out_dir)
    results = load_all(spec, out_dir)
    runs = runs_table(results, spec.models)
    ex = spec.exclude_inconsistent
    t = {"runs": runs, "summary": summary_table(runs, ex),
         "compare": compare_table(runs, spec.compare, ex), "nees": nees_table(results, spec),
         "outages": outages_table(results, spec.models)}
    for name, df in t.items():
        write_csv(df, out_dir / f"{name}.csv")
    t["results"] = results
    return t


SOLUTION_PASS = "forward"
"""The pass in the names of the solution files (a smoother will add ``smoothed``)."""


def write_solutions(spec: StudySpec, results: dict, out_dir: Path) -> list[Path]:
    """Write ``solutions/<model>_<pass>_<run>.nav`` and ``.csv``
    (:func:`insim.formats.solutions.write_solution`) for every stored result that carries
    the solution (the figure runs; a replay's one run). A replay writes every record
    (``metrics.rate_hz``); a simulated study its epoch records (the GNSS epochs, 1 Hz inside
    gaps), which keeps the files of a long study small. Times are the run's own (a log's
    GPS seconds). Diverged records are left out. Returns the paths written."""
    written: list[Path] = []
    for (model, run), res in sorted(results.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        s = res["series"]
        if "sol_lla" not in s:
            continue
        keep = np.isfinite(s["sol_lla"][:, 0])
        if spec.replay is None:
            keep &= s["rec_epoch"].astype(bool)
        sensors = {q: (s[f"est_{q}"][keep], s[f"sd_{q}"][keep]) for q in QUANTITIES
                   if f"est_{q}" in s}
        stem = Path(out_dir) / "solutions" / f"{model}_{SOLUTION_PASS}_{run:05d}"
        written += write_solution(
            stem, s["rec_t_s"][keep] + float(s["t0_s"]), s["sol_lla"][keep], s["sol_vel_n"][keep],
            s["sol_rph"][keep], s["sigma"][keep][:, :3], s["sigma"][keep][:, 3:6],
            s["rph_sigma"][keep], sensors)
    return written


def run_study(spec: StudySpec, out_dir: Path, note: Note | None = _stderr_note) -> dict:
    """Execute what is missing, write the tables and the solution files
    (:func:`write_solutions`); returns the tables (see :func:`tables`) with ``"solutions"``,
    the solution paths.

    Holds the run directory's lock throughout (:class:`~insim.experiments.rundir.RunDirLock`,
    re-entrant: the ``insim`` command already holds it). A stored result found unreadable
    only when the tables are built is recomputed, with a note. Figures are the caller's:
    ``insim.experiments.plots.study_figures(spec, tables, out_dir / "figures")`` draws them
    from the stored results alone.
    """
    out_dir = Path(out_dir)
    check_results(spec, out_dir)  # refuse before writing anything, the lock file included
    with RunDirLock(out_dir):
        execute(spec, out_dir, note)  # checks again, now under the lock
        try:
            t = tables(spec, out_dir)
        except DamagedResults as e:
            if note is not None:
                _note_files(note, e.paths, "cannot be read", "cannot be read")
            execute(spec, out_dir, note, redo=e.keys)
            t = tables(spec, out_dir)
        t["solutions"] = write_solutions(spec, t["results"], out_dir)
        return t


# --- the run directory around a study -------------------------------------------------------
def _draws_figures(spec) -> bool:
    return bool(spec.figures) and spec.kind != "export"


def _check(out_dir: Path, spec) -> None:
    if spec.kind != "export":
        check_results(spec, out_dir)


def claim_run_dir(argv: list[str], spec) -> None:
    """Before Hydra writes anything: check, lock (until the process ends) and check the
    stored results of the run directory named on the command line, if any."""
    out_dir = rundir.run_dir_from_argv(argv)
    if out_dir is None:
        return
    rundir.check_run_dir(out_dir, _draws_figures(spec))
    _check(out_dir, spec)  # refuse before writing anything, the lock file included
    rundir.RunDirLock(out_dir).acquire()
    _check(out_dir, spec)  # again under the lock: nobody else writes from now on


@contextlib.contextmanager
def guard_run_dir(out_dir: Path, spec) -> Iterator[None]:
    """Around a task: check the run directory, hold its lock, refuse foreign results."""
    rundir.check_run_dir(out_dir, _draws_figures(spec))
    _check(out_dir, spec)
    with rundir.RunDirLock(out_dir):
        _check(out_dir, spec)
        yield
