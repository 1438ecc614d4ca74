"""Monte Carlo execution: seeds x models, parallel, resumable, with tidy result tables.

One task is one run index r (:func:`insim.experiments.tasks.run_task`): it realises the
scenario once (``SeedSequence(seed, spawn_key=(r,))``) and runs every requested model on the
same measurements. Tasks go through
joblib with the configured backend (``loky`` processes, ``threading``, or ``dask`` via
``joblib.parallel_config(backend="dask")``; without an address a local cluster is started).
Results travel back to the main process, which writes each (model, run) atomically as
``runs/<model>_run<r>.npz`` (temporary file, then ``os.replace``). A rerun into the same
directory reuses every stored result whose fingerprint matches and computes only what is
missing, so an interrupted study resumes and the tables come out identical. Run 0's results
also carry the flown ground track, and the figure runs' the per-epoch figure series, so the
figures (:mod:`insim.experiments.plots`, drawn by the caller) need nothing but the stored
results. The runner imports neither the configuration nor the plots, and pandas and
``scipy.stats`` only for the tables (in a background thread while the workers compute),
so a command that stops at a bad value, or computes no table, does not load them.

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
import threading
import warnings
import zipfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..analysis import metrics
from ..formats.solutions import write_solution
from ..navigation.error_state import N_NAV, QUANTITIES
from . import progress, rundir
from .rundir import RunDirError, RunDirLock
from .study import StudySpec, fingerprint
from .tasks import GAP_COLUMNS, run_task

if TYPE_CHECKING:
    import pandas as pd

RUN_COLUMNS = ["model", "pass", "seed", "pos_rms_m", "pos_max_m", "vel_rms_mps", "roll_rms_deg",
               "pitch_rms_deg", "heading_rms_deg", "nees_nav", "diverged"]
EXTRA_COLUMNS = ["nis", "nis_vel", "nees_full", "pos_sd_m", "vel_sd_mps", "roll_sd_deg", "pitch_sd_deg",
                 "heading_sd_deg", "innov_rms_m", "resid_rms_m", "n_states", "base_seed"]
OUTAGE_COLUMNS = ["gnss_epochs", "outage_s", "aided_pos_rms_m", "outage_pos_rms_m",
                  "outage_pos_max_m", "outage_pos_end_m", "outage_vel_max_mps",
                  "outage_heading_max_deg"]
"""GNSS coverage and outage columns of ``runs.csv`` (:func:`insim.analysis.metrics.run_metrics`)."""
STATUS_COLUMNS = ["status", "reason"]
"""The last columns of ``runs.csv``: the run's verdict, ok | inconsistent | diverged, and why
(:func:`insim.analysis.metrics.consistency_verdict`)."""
NON_METRICS = {"model", "pass", "seed", "diverged", "n_states", "base_seed", *STATUS_COLUMNS}
PASSES = ("forward", "smoothed")
"""The passes of a model: the filter, and with ``StudySpec.smoother`` the RTS smoother over it
(:mod:`insim.navigation.smoother`). Both are stored in the model's result file."""
RESULTS_VERSION = 6
"""Layout of the stored results; a stored result of another version is recomputed (2: rows
carry ``status`` and ``reason``; 3: records at ``metrics.rate_hz`` with outages scored; 4:
the figure runs carry the navigation solution; 5: rows carry their ``pass``, and a smoothed
pass may be stored beside the forward one; 6: rows carry ``nis_vel``, the verdict tests the
velocity innovations).
Bump it whenever ``run_task``'s rows or series change."""
BOOTSTRAP_RESAMPLES = 9999
"""Resamples of the BCa bootstrap intervals of ``summary.csv``."""
BOOTSTRAP_SEED = 20080101
"""Seed of the bootstrap resampling (fixed: the tables are byte-identical on a rerun)."""
Note = Callable[[str], None]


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


SMOOTHED_PREFIX = "smoothed."
"""Prefix of the smoothed pass's series in a result file (its row is ``_row_smoothed``)."""


def save_result(path: Path, result: dict, fp: str) -> None:
    """Write one (model, run) result: its forward row and series and, if present, its
    smoothed pass (``result["smoothed"]``), with the fingerprint, the layout version and the
    passes it holds (``_passes``)."""
    arrays = {k: np.asarray(v) for k, v in result["series"].items()}
    passes = ["forward"]
    if "smoothed" in result:
        arrays["_row_smoothed"] = np.asarray(json.dumps(result["smoothed"]["row"]))
        arrays.update({SMOOTHED_PREFIX + k: np.asarray(v)
                       for k, v in result["smoothed"]["series"].items()})
        passes.append("smoothed")

    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, _row=json.dumps(result["row"]), _fingerprint=fp,
                     _version=RESULTS_VERSION, _passes=",".join(passes), **arrays)
    _atomic(path, write)


_UNREADABLE = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)
"""What reading a damaged result raises (empty: EOFError; truncated: BadZipFile, ...)."""


def load_result(path: Path) -> dict | None:
    """A stored result: ``row``, ``fingerprint``, ``version`` and ``series`` (the forward
    pass), and ``"smoothed"`` (its ``row`` and ``series``) when the file holds that pass; None
    if the file cannot be read (missing, empty, truncated, not an insim result)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {"row": json.loads(str(z["_row"])), "fingerprint": str(z["_fingerprint"]),
                   "version": int(z["_version"]) if "_version" in z.files else 1,
                   "series": {k: z[k] for k in z.files
                              if not k.startswith("_") and not k.startswith(SMOOTHED_PREFIX)}}
            if "_row_smoothed" in z.files:
                n = len(SMOOTHED_PREFIX)
                out["smoothed"] = {"row": json.loads(str(z["_row_smoothed"])),
                                   "series": {k[n:]: z[k] for k in z.files
                                              if k.startswith(SMOOTHED_PREFIX)}}
            return out
    except _UNREADABLE:
        return None


def stored_header(path: Path) -> tuple[str, int, tuple[str, ...]] | None:
    """``(fingerprint, version, passes)`` of a stored result, reading nothing else (None if
    the file cannot be read; results written before versions existed are version 1, and
    before passes were stored hold the forward pass)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            version = int(z["_version"]) if "_version" in z.files else 1
            passes = tuple(str(z["_passes"]).split(",")) if "_passes" in z.files else ("forward",)
            return str(z["_fingerprint"]), version, passes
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
    ``"stale"`` (this configuration, an older layout: recompute), ``"unsmoothed"`` (this
    configuration without the smoothed pass a study with the smoother needs: recompute),
    ``"damaged"`` (cannot be read: recompute) and ``"foreign"`` (another configuration: its
    fingerprint differs from this study's for that model, or the model is unknown to this
    configuration). The smoother is not part of the fingerprint: the forward pass does not
    depend on it, and a study without the smoother uses the forward pass of any result.
    Temporary files of an interrupted write are ignored.
    """
    out: dict[str, list[Path]] = {"current": [], "stale": [], "unsmoothed": [], "damaged": [],
                                  "foreign": []}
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
        elif spec.smoother and "smoothed" not in header[2]:
            out["unsmoothed"].append(p)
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


def _prefetch_tables_imports() -> None:
    """Import what the tables need (pandas, ``scipy.stats``) in a background thread while
    the workers compute, rather than after them."""
    def imports():
        with contextlib.suppress(Exception):
            import pandas  # noqa: F401
            import scipy.stats  # noqa: F401

    threading.Thread(target=imports, name="insim-table-imports", daemon=True).start()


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
        _note_files(note, [p for p in scan["unsmoothed"] if _in_study(spec, p)],
                    "has no smoothed pass", "have no smoothed pass")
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

    todo = missing(spec, out_dir, note, redo)
    if not todo:
        return 0
    progress.compile_note(spec.progress)
    fps = {m: fingerprint(spec, m) for m in spec.models}
    tasks = [(run, models) for run, models in sorted(todo.items())]
    if len(tasks) > 1 and spec.backend != "threading":
        _prefetch_tables_imports()
    with _backend(spec) as backend:
        n_jobs = 1 if len(tasks) == 1 else spec.n_jobs
        par = Parallel(n_jobs=n_jobs, backend=None if backend == "dask" else backend,
                       return_as="generator")
        gen = par(delayed(run_task)(spec, run, models, run < spec.figure_runs)
                  for run, models in tasks)
        with progress.Progress(len(tasks), spec.name, "run", spec.progress) as bar:
            for (run, _), result in zip(tasks, gen, strict=True):
                for name, res in result.items():
                    save_result(run_path(out_dir, name, run), res, fps[name])
                bar.update(1)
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
            if r is None or r["version"] != RESULTS_VERSION or (
                    spec.smoother and "smoothed" not in r):
                bad.append((name, run))
                bad_paths.append(p)
                continue
            out[(name, run)] = r
    if bad:
        raise DamagedResults(bad, bad_paths)
    return out


def passes_of(results: dict, smoothed: bool) -> dict[str, dict]:
    """The results by pass: ``{"forward": {(model, run): result}, "smoothed": {...}}``, the
    smoothed pass only when ``smoothed`` (a study with the smoother)."""
    out = {"forward": results}
    if smoothed:
        out["smoothed"] = {k: r["smoothed"] for k, r in results.items() if "smoothed" in r}
    return out


def runs_table(results: dict, model_order, smoothed: bool = False) -> pd.DataFrame:
    """One row per (model, pass, run), sorted by model (in ``model_order``), pass, run."""
    import pandas as pd

    rows = [{"pass": "forward", **r["row"]} for by_pass in passes_of(results, smoothed).values()
            for r in by_pass.values()]
    df = pd.DataFrame(rows)
    df["model"] = pd.Categorical(df["model"], categories=list(model_order), ordered=True)
    df["pass"] = pd.Categorical(df["pass"], categories=list(PASSES), ordered=True)
    df = df.sort_values(["model", "pass", "seed"]).reset_index(drop=True)
    df["model"] = df["model"].astype(str)
    df["pass"] = df["pass"].astype(str)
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
    from scipy import stats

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


def paired_ratio(fw: np.ndarray, sm: np.ndarray) -> dict:
    """Paired runs of a positive metric, ``fw`` before and ``sm`` after (forward and smoothed
    passes): their means with 95 % BCa intervals (``forward``, ``smoothed``, ``_lo``/``_hi``),
    the ratio ``sm / fw`` as the geometric mean of the per-run ratios with a 95 % Student-t
    interval on their logarithms (``ratio``, ``ratio_lo``, ``ratio_hi``; a ratio of positive,
    right-skewed errors is close to log-normal, and the interval stays positive), the paired
    t-tests on the logs of "ratio 1" (``p_no_gain``) and of "ratio 1/2" (``p_halved``), and
    a ``verdict`` on "halves" (claim 3 of Sun et al. 2008). Pairs with a non-finite or
    non-positive value are left out."""
    from scipy import stats

    ok = np.isfinite(fw) & np.isfinite(sm) & (fw > 0) & (sm > 0)
    fw, sm = fw[ok], sm[ok]
    lr = np.log(sm / fw)
    n = len(lr)
    m = float(np.mean(lr))
    h = float(stats.t.ppf(0.975, n - 1) * np.std(lr, ddof=1) / np.sqrt(n)) if n > 1 else np.nan
    p1 = float(stats.ttest_1samp(lr, 0.0).pvalue) if n > 1 else np.nan
    p_half = float(stats.ttest_1samp(lr, np.log(0.5)).pvalue) if n > 1 else np.nan
    lo, hi = np.exp(m - h), np.exp(m + h)
    if not np.isfinite(lo):
        verdict = "one run: no test"
    elif hi < 0.5:
        verdict = "more than halved"
    elif lo > 0.5:
        verdict = "not halved" if hi < 1 else "no gain shown"
    elif hi >= 1:
        verdict = "undecided (the interval holds 1/2 and 1)"
    else:
        verdict = "halved (1/2 inside the interval)"
    fw_lo, fw_hi = bootstrap_ci(fw) if n > 1 else (np.nan, np.nan)
    sm_lo, sm_hi = bootstrap_ci(sm) if n > 1 else (np.nan, np.nan)
    return {"n_runs": n, "forward": float(np.mean(fw)), "forward_lo": fw_lo, "forward_hi": fw_hi,
            "smoothed": float(np.mean(sm)), "smoothed_lo": sm_lo, "smoothed_hi": sm_hi,
            "ratio": float(np.exp(m)), "ratio_lo": lo, "ratio_hi": hi, "p_no_gain": p1,
            "p_halved": p_half, "verdict": verdict}


def _student_t(x: np.ndarray) -> tuple[float, float]:
    """Student-t 95 % interval of the mean of x (two or more values)."""
    from scipy import stats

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
    import pandas as pd

    diverged = runs["diverged"].astype(bool)
    if "status" not in runs:
        return pd.Series(np.where(diverged, "diverged", "ok"), index=runs.index)
    return runs["status"].where(~diverged, "diverged").astype(str)


def _kept(runs: pd.DataFrame, exclude_inconsistent: bool) -> pd.Series:
    status = run_status(runs)
    return (status == "ok") | ((status == "inconsistent") & (not exclude_inconsistent))


def _with_pass(runs: pd.DataFrame) -> pd.DataFrame:
    """``runs`` with a ``pass`` column (forward, for tables written before passes)."""
    return runs if "pass" in runs else runs.assign(**{"pass": "forward"})


def summary_table(runs: pd.DataFrame, exclude_inconsistent: bool = False) -> pd.DataFrame:
    """Per model and pass: counts ``n_runs, n_diverged, n_inconsistent, n_ok``, then per
    metric the mean and BCa bootstrap 95 % interval over the runs kept (never the diverged
    ones; the inconsistent ones unless ``exclude_inconsistent``)."""
    import pandas as pd

    out = []
    runs = _with_pass(runs)
    status = run_status(runs)
    kept = _kept(runs, exclude_inconsistent)
    for (name, pass_), g in runs.groupby(["model", "pass"], sort=False):
        st = status[g.index]
        row = {"model": name, "pass": pass_, "n_runs": len(g),
               "n_diverged": int((st == "diverged").sum()),
               "n_inconsistent": int((st == "inconsistent").sum()), "n_ok": int((st == "ok").sum())}
        ok = g[kept[g.index]]
        for c in metric_columns(runs):
            row[f"{c}_mean"], row[f"{c}_ci95_lo"], row[f"{c}_ci95_hi"] = _mean_ci(ok[c].to_numpy(float))
        out.append(row)
    return pd.DataFrame(out)


COMPARE_COLUMNS = ["model_a", "pass_a", "model_b", "pass_b", "metric", "mean_diff", "ci95_lo",
                   "ci95_hi", "p_value", "n_pairs", "rel_diff", "p_wilcoxon"]


def compared_pairs(pairs, passes, models) -> list[tuple[str, str, str, str]]:
    """``(model_a, pass_a, model_b, pass_b)`` of compare.csv: each configured model pair
    within each pass, then, with the smoothed pass, each model smoothed against forward."""
    out = [(a, p, b, p) for p in passes for a, b in pairs]
    if "smoothed" in passes:
        out += [(m, "smoothed", m, "forward") for m in models]
    return out


def compare_table(runs: pd.DataFrame, pairs, exclude_inconsistent: bool = False) -> pd.DataFrame:
    """Paired differences a - b per run: mean, Student-t interval, paired t-test and Wilcoxon
    p, over the runs kept in both (as in :func:`summary_table`). Differences can be negative
    and are close to normal, so the t interval is the right one here. ``pairs`` are model
    pairs, compared in every pass of ``runs``, and each model's smoothed pass is compared
    with its forward pass (:func:`compared_pairs`)."""
    import pandas as pd
    from scipy import stats

    out = []
    runs = _with_pass(runs)
    kept = _kept(runs, exclude_inconsistent)
    passes = [p for p in PASSES if (runs["pass"] == p).any()]
    for a, pa, b, pb in compared_pairs(pairs, passes, runs["model"].unique()):
        sa = (runs.model == a) & (runs["pass"] == pa)
        sb = (runs.model == b) & (runs["pass"] == pb)
        A = runs[sa].set_index("seed")
        B = runs[sb].set_index("seed")
        kA = kept[sa].set_axis(A.index)
        kB = kept[sb].set_axis(B.index)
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
            out.append({"model_a": a, "pass_a": pa, "model_b": b, "pass_b": pb, "metric": c,
                        "mean_diff": mean, "ci95_lo": lo, "ci95_hi": hi, "p_value": p,
                        "n_pairs": len(d), "rel_diff": mean / base if base else np.nan,
                        "p_wilcoxon": p_w})
    return pd.DataFrame(out, columns=COMPARE_COLUMNS)


def _kept_result(row: dict, exclude_inconsistent: bool) -> bool:
    status = "diverged" if row["diverged"] else row.get("status", "ok")
    return status == "ok" or (status == "inconsistent" and not exclude_inconsistent)


def nees_table(results: dict, spec: StudySpec) -> pd.DataFrame:
    """Per model, pass and epoch record: the run-averaged NEES / 9 and NIS / 3 over the runs
    kept, with their two-sided 95 % chi-square bands for that many runs."""
    import pandas as pd

    frames = []
    for pass_, by_pass in passes_of(results, spec.smoother).items():
        for name in spec.models:
            frame = _nees_frame(by_pass, spec, name)
            if frame is not None:
                frame.insert(1, "pass", pass_)
                frames.append(frame)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(
        columns=["model", "pass", "t_s", "anees_nav", "lo95", "hi95"])


def _nees_frame(results: dict, spec: StudySpec, name: str) -> pd.DataFrame | None:
    """One model's and pass's rows of :func:`nees_table` (None: no run kept)."""
    import pandas as pd

    ok = [results[(name, r)] for r in range(spec.seeds)
          if _kept_result(results[(name, r)]["row"], spec.exclude_inconsistent)]
    if not ok:
        return None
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
    return df


def outages_table(results: dict, model_order, smoothed: bool = False) -> pd.DataFrame:
    """One row per (model, pass, run, GNSS gap): ``model``, ``pass``, ``seed``, ``outage``
    (its number in the run) and :data:`GAP_COLUMNS` (times from the start, s; errors at the
    gap's last record and its worst inside it). Empty, with these columns, when no run had a
    gap."""
    import pandas as pd

    frames = []
    by_pass = passes_of(results, smoothed)
    for name in model_order:
        for pass_, res_of in by_pass.items():
            for (m, r), res in sorted(res_of.items(), key=lambda kv: kv[0][1]):
                if m != name or not len(res["series"]["outages"]):
                    continue
                df = pd.DataFrame(res["series"]["outages"], columns=GAP_COLUMNS)
                df.insert(0, "outage", np.arange(len(df)))
                df.insert(0, "seed", r)
                df.insert(0, "pass", pass_)
                df.insert(0, "model", name)
                frames.append(df)
    if not frames:
        return pd.DataFrame(columns=["model", "pass", "seed", "outage", *GAP_COLUMNS])
    return pd.concat(frames, ignore_index=True)


def tables(spec: StudySpec, out_dir: Path) -> dict[str, pd.DataFrame]:
    """Build and write runs, summary, compare and nees tables from the stored results.

    Every stored result is checked against this configuration first (:func:`load_all`).
    """
    out_dir = Path(out_dir)
    results = load_all(spec, out_dir)
    runs = runs_table(results, spec.models, spec.smoother)
    ex = spec.exclude_inconsistent
    t = {"runs": runs, "summary": summary_table(runs, ex),
         "compare": compare_table(runs, spec.compare, ex), "nees": nees_table(results, spec),
         "outages": outages_table(results, spec.models, spec.smoother)}
    for name, df in t.items():
        write_csv(df, out_dir / f"{name}.csv")
    t["results"] = results
    if spec.smoother:
        t["smoothed"] = passes_of(results, True)["smoothed"]
    return t


def write_solutions(spec: StudySpec, results: dict, out_dir: Path) -> list[Path]:
    """Write ``solutions/<model>_<pass>_<run>.nav`` and ``.csv``
    (:func:`insim.formats.solutions.write_solution`) for every stored result that carries
    the solution (the figure runs; a replay's one run), for each pass of the study. A replay
    writes every record (``metrics.rate_hz``); a simulated study its epoch records (the GNSS
    epochs, 1 Hz inside gaps), which keeps the files of a long study small. Times are the
    run's own (a log's GPS seconds). Diverged records are left out. Returns the paths
    written."""
    written: list[Path] = []
    for pass_, by_pass in passes_of(results, spec.smoother).items():
        for (model, run), res in sorted(by_pass.items(), key=lambda kv: (kv[0][1], kv[0][0])):
            written += _write_solution(spec, res["series"], Path(out_dir) / "solutions"
                                       / f"{model}_{pass_}_{run:05d}")
    return written


def _write_solution(spec: StudySpec, s: dict, stem: Path) -> list[Path]:
    """One result's solution files (none if it does not carry the solution)."""
    if "sol_lla" not in s:
        return []
    keep = np.isfinite(s["sol_lla"][:, 0])
    if spec.replay is None:
        keep &= s["rec_epoch"].astype(bool)
    sensors = {q: (s[f"est_{q}"][keep], s[f"sd_{q}"][keep]) for q in QUANTITIES
               if f"est_{q}" in s}
    return list(write_solution(
        stem, s["rec_t_s"][keep] + float(s["t0_s"]), s["sol_lla"][keep], s["sol_vel_n"][keep],
        s["sol_rph"][keep], s["sigma"][keep][:, :3], s["sigma"][keep][:, 3:6],
        s["rph_sigma"][keep], sensors))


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
