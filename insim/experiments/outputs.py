"""What a study writes after its runs: the tables, the solution files and the figures
(:func:`run`), with the figures of the figure runs drawn while the tables are built.

:func:`insim.experiments.montecarlo.run_study` computes the runs and then calls
:func:`tables_and_figures`, under the run directory's lock. With more than one figure
process, those processes (the study's loky workers, warm) draw the figures of the figure runs
from those runs' stored results while this process builds the tables, and take the figures
of the tables as soon as the tables are built: the workers are not left idle while the
tables are built (about 1.5 s of the default experiment). The figures come from the stored results
alone, so they are the same as :func:`insim.experiments.plots.study_figures` draws after
the tables (tested, byte for byte).

The runner knows neither the figures nor the configuration; the figures know neither the
runner nor the tables' pandas: this module is where the three meet.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

from . import montecarlo, progress
from .storage import Note, stderr_note
from .study import StudySpec


def run(spec: StudySpec, out_dir: Path, figures: Path | None = None,
        note: Note | None = stderr_note) -> dict:
    """Run a study (:func:`insim.experiments.montecarlo.run_study`: what is missing) and
    write its tables and solution files, and with ``figures`` its figures into that
    directory (:func:`tables_and_figures`; their PNG paths in ``"figures"``). Returns the
    tables as :func:`insim.experiments.montecarlo.study_tables` does."""
    if figures is None:
        return montecarlo.run_study(spec, out_dir, note)
    return montecarlo.run_study(spec, out_dir, note,
                                partial(tables_and_figures, figures=Path(figures)),
                                prefetch=("tabulate", "plots"))


def tables_and_figures(spec: StudySpec, out_dir: Path, note: Note | None, figures: Path) -> dict:
    """The tables and solution files of a study whose runs are all stored, and its figures
    (:func:`insim.experiments.plots.study_figures`) into ``figures``: drawn while the
    tables are built when there is more than one figure process
    (:func:`_draw_while_tabulating`), else after them. The tables (pandas, ``scipy.stats``)
    and the figures (matplotlib) are imported only here: the runs start without them
    (:func:`run` has them imported in the background meanwhile)."""
    from . import plots

    t = _draw_while_tabulating(spec, Path(out_dir), figures, note)
    if t is None:
        t = montecarlo.study_tables(spec, out_dir, note)
        jobs = plots.study_figure_jobs(spec, t, figures)
        n = plots.figure_workers(spec)
        _drawing_note(spec, figures, n, f"{len(jobs)} figures")
        t["figures"] = plots.draw(jobs, n)
    return t


def _drawing_note(spec: StudySpec, figures: Path, n: int, what: str) -> None:
    progress.phase(f"drawing {what} into {figures} ({n} process{'es' if n > 1 else ''})",
                   spec.progress)


def _draw_while_tabulating(spec: StudySpec, out_dir: Path, figures: Path,
                           note: Note | None) -> dict | None:
    """The tables built here while the figure processes draw the figures of the figure runs
    (:func:`insim.experiments.plots.run_figure_jobs`, from those runs' stored results); the
    figures of the tables go to the processes as soon as the tables are built, or after the
    others if those are all handed out by then. Returns the tables, as :func:`run` does, or
    None (nothing drawn) when there is one figure process or a figure run's stored result
    cannot be read: then the tables come first, recomputing what needs it.

    The processes take their jobs as they become free (joblib dispatches from its own
    threads), from a list that never waits for the tables, and the tables are built in this
    thread: a Ctrl-C stops both at once. A failure of the tables is raised once the figures
    handed out are drawn; a stored result the tables find unreadable is recomputed
    (:func:`insim.experiments.montecarlo.study_tables`) and every figure drawn again."""
    from joblib import Parallel, delayed

    from . import plots, tabulate

    n = plots.figure_workers(spec)
    if n <= 1:
        return None
    try:
        shown = tabulate.load_all(spec, out_dir, runs=range(max(spec.figure_runs, 1)))
    except tabulate.DamagedResults:
        return None
    smoothed = tabulate.passes_of(shown, True)["smoothed"] if spec.smoother else None
    pending = plots.run_figure_jobs(spec, shown, figures, smoothed)
    later: list = []  # the figures of the tables, once built; taken from here while runs last

    def jobs():
        while pending:
            if later:
                yield later.pop(0)
            else:
                yield pending.pop(0)

    _drawing_note(spec, figures, n, "the figures")
    drawing = Parallel(n_jobs=min(n, len(pending) + 2), backend="loky",
                       return_as="generator")(delayed(job)() for job in jobs())
    try:
        try:
            t = tabulate.build(spec, out_dir, loaded=shown)
            t["solutions"] = tabulate.write_solutions(spec, t["results"], out_dir)
        except Exception:
            drawn = [p for paths in drawing for p in paths]  # the figures handed out first
            raise
        later += plots.table_figure_jobs(spec, t, figures)
        drawn = [p for paths in drawing for p in paths]
    except tabulate.DamagedResults:  # recomputed by study_tables; the figures drawn again
        t = montecarlo.study_tables(spec, out_dir, note)
        drawn = plots.draw(plots.study_figure_jobs(spec, t, figures), n)
        later.clear()
    finally:
        montecarlo.close_quietly(drawing)  # a Ctrl-C: the processes stop the figures at once
    t["figures"] = drawn + plots.draw(later, n)  # those not taken while the others were drawn
    return t
