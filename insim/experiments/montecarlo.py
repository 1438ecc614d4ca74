"""Monte Carlo execution: seeds x models, parallel, resumable (:func:`execute`), and a whole
study (:func:`run_study`: the runs, then its tables, solutions and figures).

A task is one run index r (:func:`insim.experiments.tasks.run_task`): the scenario realised
once (``SeedSequence(seed, spawn_key=(r,))``), every requested model run on its measurements.
Tasks go through joblib (``loky`` processes, ``threading``, or ``dask`` via
``joblib.parallel_config(backend="dask")``, on a local cluster without an address), and their
results back to the main process. In a run directory each (model, run) is written there
atomically as ``runs/<model>_run<r>.npz`` (:mod:`insim.experiments.storage`); a rerun into it
reuses every stored result of this configuration and code and computes only the rest, so an
interrupted study resumes with identical tables (:mod:`insim.experiments.tabulate`). Run 0's
results carry the flown track and the figure runs' their figure series: the figures
(:mod:`insim.experiments.plots`) need nothing else.
"""

from __future__ import annotations

import contextlib
import os
import signal
import warnings
from collections.abc import Iterator
from pathlib import Path

from . import progress, rundir
from .results import RunResult, StudyResult
from .storage import Note, check_results, in_study, run_path, save_result, stderr_note
from .study import StudyError, StudySpec, fingerprint
from .tasks import run_task

# --- execution -------------------------------------------------------------------------------
DASK_TIMEOUT_S = 5.0
"""How long a study waits for the dask scheduler at ``dask_address`` to answer, s."""


def connect(address: str):
    """A dask client of the scheduler at ``address``; a :class:`StudyError` naming
    ``dask_address`` when none answers within :data:`DASK_TIMEOUT_S` (the command asks before
    Hydra makes the run directory, so nothing is written)."""
    from dask.distributed import Client

    try:
        return Client(address, timeout=DASK_TIMEOUT_S)
    except (OSError, TimeoutError) as e:
        raise StudyError(f"`dask_address`: no dask scheduler answers at {address} within "
                         f"{DASK_TIMEOUT_S:g} s ({type(e).__name__}: {' '.join(str(e).split())[:160]})"
                         ) from None


@contextlib.contextmanager
def _backend(spec: StudySpec):
    import joblib

    if spec.backend != "dask":
        yield spec.backend
        return
    import logging

    from dask.distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.WARNING)  # not its INFO lines on the console
    if spec.dask_address:
        client = connect(spec.dask_address)
        cluster = None
    else:
        n = os.cpu_count() if spec.n_jobs == -1 else spec.n_jobs
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, dashboard_address=None,
                               silence_logs=logging.WARNING)
        client = Client(cluster)
    try:
        with joblib.parallel_config(backend="dask"):
            yield "dask"
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@contextlib.contextmanager
def _sigint_blocked(block: bool = True) -> Iterator[None]:
    """SIGINT blocked in this thread while worker processes start: they inherit the mask across
    fork and exec, as do loky's threads started meanwhile (which start any later worker), so a
    terminal's Ctrl-C, sent to the whole process group, no longer makes a worker still
    importing its modules print a traceback beside the command's one line. The command still
    gets it, through another thread or when the block ends. POSIX only."""
    if not (block and hasattr(signal, "pthread_sigmask")):
        yield
        return
    from multiprocessing import resource_tracker

    # loky starts multiprocessing's resource tracker with the first workers, and its start
    # unblocks SIGINT and SIGTERM in the calling thread (SIG_UNBLOCK, not the previous mask)
    resource_tracker.ensure_running()
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


RECOMPUTED = {
    "damaged": ("is damaged (empty, truncated or not an insim result)",
                "are damaged (empty, truncated or not insim results)"),
    "stale": ("was written by an older insim", "were written by an older insim"),
    "other_code": ("was computed by other insim code (an edit or another release)",
                   "were computed by other insim code (an edit or another release)"),
    "unsmoothed": ("has no smoothed pass", "have no smoothed pass"),
}
"""What :func:`stored` notes of the stored results it recomputes, by kind
(:func:`~insim.experiments.storage.scan_results`): singular, plural."""


def stored(spec: StudySpec, out_dir: Path, note: Note | None = None) -> dict[tuple[str, int], RunResult]:
    """The results of this study stored in ``out_dir`` that can be used (this configuration,
    layout and code; read whole); those it recomputes are noted through ``note``
    (:data:`RECOMPUTED`). Raises :class:`~insim.experiments.rundir.RunDirError` if a stored
    result belongs to another configuration."""
    scan = check_results(spec, out_dir, load=True)
    for kind, (one, many) in RECOMPUTED.items():
        paths = [p for p in scan[kind] if in_study(spec, p)]
        if note is None or not paths:
            continue
        names = ", ".join(f"runs/{p.name}" for p in paths[:3]) + (", ..." if len(paths) > 3 else "")
        if len(paths) == 1:
            note(f"{names} {one}; recomputing it")
        else:
            note(f"{len(paths)} stored results {many}: {names}; recomputing them")
    return scan["loaded"]


def missing(spec: StudySpec, have) -> dict[int, list[str]]:
    """The runs still to compute, {run: [models]}: those of the study not in ``have``."""
    return {run: names for run in range(spec.seeds)
            if (names := [name for name in spec.models if (name, run) not in have])}


def _in_order(spec: StudySpec, results: dict) -> dict[tuple[str, int], RunResult]:
    """The study's results, by model, then run."""
    return {(m, r): results[(m, r)] for m in spec.models for r in range(spec.seeds)}


def compute(spec: StudySpec, todo: dict[int, list[str]]) -> Iterator[tuple[int, dict[str, RunResult]]]:
    """The results of the runs ``todo`` ({run: [models]}), in run order as they finish, in
    parallel (``spec.n_jobs`` workers of ``spec.backend``), with a progress bar. A Ctrl-C
    or an error cancels the tasks still running."""
    from joblib import Parallel, delayed

    tasks = sorted(todo.items())
    if not tasks:
        return
    progress.compile_note(spec.progress)
    n_jobs = 1 if len(tasks) == 1 else spec.n_jobs
    with _backend(spec) as backend:
        par = Parallel(n_jobs=n_jobs, backend=None if backend == "dask" else backend,
                       return_as="generator")
        with _sigint_blocked(n_jobs != 1):  # joblib starts the workers before it returns
            gen = par(delayed(run_task)(spec, run, models, run < spec.figure_runs)
                      for run, models in tasks)
        try:
            with progress.Progress(len(tasks), spec.name, "run", spec.progress) as bar:
                for (run, _), result in zip(tasks, gen, strict=True):
                    yield run, result
                    bar.update(1)
        finally:
            with warnings.catch_warnings():  # cancelled tasks: the console has said why
                warnings.simplefilter("ignore", UserWarning)
                gen.close()  # type: ignore[attr-defined]


def execute(spec: StudySpec, out_dir: Path, note: Note | None = stderr_note
            ) -> dict[tuple[str, int], RunResult]:
    """Every result of a study in ``out_dir``: those stored (:func:`stored`), and the missing
    ones computed and written into ``out_dir/runs`` (each atomically, as it comes).

    Raises :class:`~insim.experiments.rundir.RunDirError` before computing anything if the
    directory holds another configuration's results. An interruption (Ctrl-C) leaves every
    result written so far intact.
    """
    results = stored(spec, out_dir, note)
    fps = {m: fingerprint(spec, m) for m in spec.models}
    for run, result in compute(spec, missing(spec, results)):
        for name, res in result.items():
            save_result(run_path(out_dir, name, run), res, fps[name])
            results[(name, run)] = res
    return _in_order(spec, results)


def run_study(spec: StudySpec, out_dir: str | Path | None = None, note: Note | None = stderr_note,
              figures: bool = False) -> StudyResult:
    """Run a study and return its :class:`~insim.experiments.results.StudyResult` (the tables
    as DataFrames, every run's results).

    Without ``out_dir`` everything stays in memory. With it, the run directory gets what the
    ``insim`` command writes: the stored results (a rerun computes only what is missing),
    the tables as CSV files, the solution files of the figure runs and, with ``figures``,
    the figures into ``out_dir/figures``. The run directory's lock is held throughout
    (:class:`~insim.experiments.rundir.RunDirLock`, re-entrant: the command already holds it).
    """
    from . import tabulate

    if not isinstance(spec, StudySpec):
        raise TypeError(f"`spec` must be a StudySpec (insim.study(...)), got {type(spec).__name__}")
    if out_dir is not None and not isinstance(out_dir, str | os.PathLike):
        raise TypeError(f"`out_dir` must be a path or None, got {out_dir!r}")
    if out_dir is None:
        results = {(name, run): res for run, result in compute(spec, missing(spec, {}))
                   for name, res in result.items()}
        return tabulate.study_result(spec, _in_order(spec, results))
    out_dir = Path(out_dir)
    rundir.check_run_dir(out_dir, figures and spec.kind != "export")  # refuse before writing anything,
    check_results(spec, out_dir)                                       # the lock file included
    with rundir.RunDirLock(out_dir):
        results = execute(spec, out_dir, note)  # checks again, now under the lock
        result = tabulate.study_result(spec, results, out_dir)
        result.solutions = tabulate.write_solutions(result, out_dir)
        if figures and spec.kind != "export":
            from . import plots

            directory = out_dir / "figures"
            n = plots.figure_workers(spec)
            progress.phase(f"drawing the figures into {directory} ({n} process{'es' if n > 1 else ''})",
                           spec.progress)
            result.figures = plots.study_figures(result, directory, n)
    return result


# --- the run directory around a study -------------------------------------------------------
def check_out_dir(out_dir: Path, spec, run_dir: bool = False) -> None:
    """Check the stored results of ``out_dir`` (an export stores none) and, with ``run_dir``,
    the directory itself first (:func:`insim.experiments.rundir.check_run_dir`)."""
    if run_dir:
        rundir.check_run_dir(out_dir, bool(spec.figures) and spec.kind != "export")
    if spec.kind != "export":
        check_results(spec, out_dir)


def claim_run_dir(out_dir: Path, spec) -> None:
    """Before Hydra writes anything: check, lock (until the process ends) and check the
    stored results of the run directory ``out_dir``."""
    check_out_dir(out_dir, spec, run_dir=True)  # refuse before writing anything, the lock file included
    rundir.RunDirLock(out_dir).acquire()
    check_out_dir(out_dir, spec)  # again under the lock: nobody else writes from now on


@contextlib.contextmanager
def guard_run_dir(out_dir: Path, spec) -> Iterator[None]:
    """Around a task: check the run directory, hold its lock, refuse foreign results."""
    check_out_dir(out_dir, spec, run_dir=True)
    with rundir.RunDirLock(out_dir):
        check_out_dir(out_dir, spec)
        yield
