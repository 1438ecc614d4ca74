"""Claim 3 of the paper tested: does smoothing halve the heading error?

Sun et al. (2008, ISPRS Archives XXXVII-B5) end by expecting that smoothing or backward
filtering would roughly halve the heading error, and never test it. This study runs the
default experiment (or any insim override) with the RTS smoother of the closed-loop filter
(``smoother=true``, :mod:`insim.navigation.smoother`) and compares each model's smoothed pass
with its forward pass on the same runs.

    python studies/smoother.py                          # 20 seeds x 1 h, m6, m12, m15
    python studies/smoother.py seeds=50 imu=navigation  # any insim override

Writes into its run directory (``outputs/smoother/<time>`` unless ``hydra.run.dir=...``)
everything ``insim smoother=true`` writes (runs.csv and nees.csv with a ``pass`` column,
compare.csv with smoothed against forward per model, solutions/ of both passes, figures/ and
figures/smoothed/, ``figures/passes_<model>``), plus

* ``claim3.csv`` / ``claim3.md``: per model and quantity (position, velocity, roll/pitch,
  heading RMS after ``metrics.skip_s``), the forward and smoothed means over the runs with
  95 % BCa intervals, and the ratio smoothed / forward: the geometric mean of the per-run
  ratios with its 95 % t interval on the logarithms, the paired t-test of "no gain"
  (ratio 1) and of "halves" (ratio 1/2), and the verdict; then the heading before and after
  the first turn (where heading becomes observable), the same way.
* ``figures/claim3_ratio``: the ratios with their intervals, with 1, 1/sqrt(2) (two equal
  independent estimates) and 1/2 (the paper's expectation) marked;
* ``figures/claim3_over_time``: the heading and position errors, RMS over the runs at each
  epoch, with the RMS filter sigma, forward and smoothed overlaid per model.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from insim.analysis import statistics
from insim.base import earth, units
from insim.experiments import cli, montecarlo, plots, report, storage, tabulate

QUANTITIES = [("position", "m", "pos_rms_m"), ("velocity", "m/s", "vel_rms_mps"),
              ("roll/pitch", "deg", "level_rms_deg"), ("heading", "deg", "heading_rms_deg")]
"""Quantities of the claim-3 table: name, unit, the runs.csv column (``level_rms_deg``: the RMS
of roll and pitch, ``sqrt((roll^2 + pitch^2) / 2)``)."""
HEADING, POSITION = 8, slice(0, 3)
"""Columns of a stored ``epoch_err``/``epoch_sd`` (see tasks._series)."""


def first_turn_s(track_t: np.ndarray, track_lla: np.ndarray, rate_deg_s: float = 1.0) -> float:
    """Time (s from the start) at which the flown course first turns faster than
    ``rate_deg_s`` (the track's 1 Hz positions; NaN if it never does)."""
    ned = earth.lla_difference_ned(track_lla, track_lla[0])
    course = np.unwrap(np.arctan2(np.diff(ned[:, 1]), np.diff(ned[:, 0])))
    rate = np.abs(np.diff(course)) / np.diff(track_t[1:])
    fast = np.flatnonzero(rate > np.radians(rate_deg_s))
    return float(track_t[fast[0] + 1]) if len(fast) else np.nan


def window_rms(series, column, start: float, end: float) -> float:
    """RMS of an epoch-record error column of a :class:`~insim.experiments.results.RunSeries`
    over ``[start, end)`` s (norm over columns)."""
    t = series.t_s
    e = np.asarray(series.epoch_err[:, column], float)
    e = np.linalg.norm(e, axis=1) if e.ndim == 2 else e
    w = (t >= start) & (t < end) & np.isfinite(e)
    return float(np.sqrt(np.mean(e[w] ** 2))) if w.any() else np.nan


def _kept_seeds(by: dict, model: str, seeds: int) -> list[int]:
    """The runs of ``model`` that did not diverge, in a pass's ``(model, run) -> RunResult``."""
    return [r for r in range(seeds) if not by[(model, r)].row["diverged"]]


def claim3_table(result) -> tuple[pd.DataFrame, float]:
    """The claim-3 rows (see the module docstring) of a study's
    :class:`~insim.experiments.results.StudyResult`, and the first turn's time."""
    spec, runs = result.spec, result.runs
    ok = runs[tabulate.run_status(runs) != "diverged"]
    ok = ok.assign(level_rms_deg=np.sqrt((ok["roll_rms_deg"] ** 2 + ok["pitch_rms_deg"] ** 2) / 2))
    rows = []
    for model in spec.models:
        both = ok[ok.model == model].pivot_table(index="seed", columns="pass", aggfunc="first",
                                                 values=[col for _, _, col in QUANTITIES])
        for q, unit, col in QUANTITIES:
            rows.append({"model": model, "quantity": q, "window": f"after {spec.skip_s:g} s", "unit": unit,
                         **statistics.paired_ratio(both[col, "forward"], both[col, "smoothed"])})
    passes = result.passes()
    track = plots.stored_track(passes["forward"])
    t_turn = first_turn_s(*track) if track is not None else np.nan
    if np.isfinite(t_turn):
        for model in spec.models:
            kept = _kept_seeds(passes["forward"], model, spec.seeds)
            for name, (a, b) in (("before the first turn", (0.0, t_turn)),
                                 ("after the first turn", (t_turn, np.inf))):
                fw, sm = ([window_rms(passes[p][(model, r)].series, HEADING, a, b) for r in kept]
                          for p in ("forward", "smoothed"))
                rows.append({"model": model, "quantity": "heading", "window": name, "unit": "deg",
                             **statistics.paired_ratio(np.degrees(fw), np.degrees(sm))})
    return pd.DataFrame(rows), t_turn


def _fmt(v, lo, hi) -> str:
    return f"{v:.3g} [{lo:.3g}, {hi:.3g}]"


def claim3_markdown(table: pd.DataFrame, spec, t_turn: float) -> str:
    show = pd.DataFrame({
        "model": table.model, "quantity": table.quantity, "window": table.window,
        "unit": table.unit,
        "forward": [_fmt(r.forward, r.forward_lo, r.forward_hi) for r in table.itertuples()],
        "smoothed": [_fmt(r.smoothed, r.smoothed_lo, r.smoothed_hi) for r in table.itertuples()],
        "smoothed / forward": [_fmt(r.ratio, r.ratio_lo, r.ratio_hi) for r in table.itertuples()],
        "p (no gain)": [f"{p:.2g}" for p in table.p_no_gain],
        "p (halved)": [f"{p:.2g}" for p in table.p_halved], "verdict": table.verdict})
    head = table[(table.quantity == "heading") & ~table.window.str.contains("turn")]
    verdicts = "; ".join(f"{r.model}: {r.ratio:.2f} [{r.ratio_lo:.2f}, {r.ratio_hi:.2f}], "
                         f"{r.verdict}" for r in head.itertuples())
    return "\n".join([
        f"# Claim 3: smoothed against forward, {spec.seeds} runs\n",
        "Means over runs [95 % BCa interval]; ratio = geometric mean of the per-run ratios "
        "smoothed / forward [95 % t interval on the logs]; p: paired t-tests on the logs of "
        "ratio 1 (no gain) and ratio 1/2 (halved). Two equal, independent estimates combined "
        "would give 1/sqrt(2) = 0.71 in sigma.\n",
        f"Heading RMS after {spec.skip_s:g} s, smoothed / forward: {verdicts}.\n",
        f"The first turn is at {t_turn:.0f} s: before it the heading is weakly observable "
        "forward (it is only seen through the accelerations of the turn), and the smoother "
        "carries the turn's information back.\n" if np.isfinite(t_turn) else "",
        report.markdown(show)])


def ratio_figure(table: pd.DataFrame, models) -> plots.Figure:
    """The ratios smoothed / forward with their 95 % intervals, per quantity and model."""
    t = table[~table.window.str.contains("turn")]
    quantities = list(dict.fromkeys(t.quantity))
    fig, ax = plots.figure_grid(1, 1, height=3.2, width=6.5)
    a = ax[0, 0]
    width = 0.8 / max(len(models), 1)
    for j, m in enumerate(models):
        g = t[t.model == m].set_index("quantity").loc[quantities]
        x = np.arange(len(quantities)) + (j - (len(models) - 1) / 2) * width
        a.errorbar(x, g.ratio, yerr=[g.ratio - g.ratio_lo, g.ratio_hi - g.ratio], fmt="o",
                   color=plots.MODEL_COLORS[j % len(plots.MODEL_COLORS)], label=m, capsize=3)
    for y, name, ls in ((1.0, "no gain", "-"), (2 ** -0.5, "1/sqrt(2)", "--"),
                        (0.5, "1/2 (paper)", ":")):
        a.axhline(y, color="k", lw=0.7, ls=ls, label=name)
    a.set_xticks(range(len(quantities)), quantities)
    a.set_ylabel("RMS error, smoothed / forward")
    a.set_ylim(0, 1.1)
    a.set_title("Claim 3: smoothed against forward (95 % intervals)")
    a.legend(fontsize=7, ncol=3)
    return fig


def over_time_figure(result, t_turn: float) -> plots.Figure:
    """Heading and position errors, RMS over the runs at each epoch record, with the RMS of
    the filter sigmas (dashed), forward (model colour) and smoothed (darker), per model."""
    spec, passes = result.spec, result.passes()
    fig, ax = plots.figure_grid(2, len(spec.models), height=2.4, width=3.2 * len(spec.models))
    for j, m in enumerate(spec.models):
        c = plots.MODEL_COLORS[j % len(plots.MODEL_COLORS)]
        for k, (col, scale, unit) in enumerate(((HEADING, 1 / units.DEG, "heading [deg]"),
                                                (POSITION, 1.0, "position [m]"))):
            a = ax[k, j]
            for pass_, colour in (("forward", c), ("smoothed", "k")):
                by = passes[pass_]
                series = [by[(m, r)].series for r in _kept_seeds(by, m, spec.seeds)]
                t = series[0].t_s
                e = np.array([np.asarray(s.epoch_err[:, col], float) for s in series])
                sd = np.array([np.asarray(s.epoch_sd[:, col], float) for s in series])
                if e.ndim == 3:
                    e, sd = np.linalg.norm(e, axis=2), np.linalg.norm(sd, axis=2)
                a.semilogy(t, np.sqrt(np.nanmean(e**2, axis=0)) * scale, lw=0.7, color=colour,
                           label=f"{report.label(m, pass_)} RMS error")
                a.semilogy(t, np.sqrt(np.nanmean(sd**2, axis=0)) * scale, lw=0.7, ls="--",
                           color=colour, label="RMS sigma")
            if np.isfinite(t_turn):
                a.axvline(t_turn, color="0.5", lw=0.7, ls=":")
            gaps = series[0].gaps
            if gaps is not None and len(gaps):
                plots.shade_gaps(a, gaps, label=False)
            a.set_ylabel(unit)
            if k == 0:
                a.set_title(m)
                a.legend(fontsize=6)
        ax[-1, j].set_xlabel("time [s] (dotted: first turn)")
    fig.suptitle(f"Errors over {spec.seeds} runs, forward against smoothed")
    return fig


def task(spec, cfg, out_dir: Path) -> None:
    spec.smoother = True  # main() sets smoother=true; a direct call gets it too
    spec.figure_runs = max(spec.figure_runs, 1)
    result = montecarlo.run_study(spec, out_dir, figures=spec.figures)
    table, t_turn = claim3_table(result)
    storage.write_csv(table, out_dir / "claim3.csv")
    text = claim3_markdown(table, spec, t_turn)
    (out_dir / "claim3.md").write_text(text)
    if spec.figures:
        plots.save(ratio_figure(table, list(spec.models)), out_dir / "figures" / "claim3_ratio")
        plots.save(over_time_figure(result, t_turn), out_dir / "figures" / "claim3_over_time")
    print(report.console_summary(result, out_dir))
    print()
    print(text)


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a.lstrip("+").partition("=")[0] == "smoother" and a.partition("=")[2].lower() == "false"
           for a in argv):
        cli.error("`smoother`: the study compares the smoothed pass with the forward one; "
                  "leave smoother out (it is true here)")
    cli.launch_study(task, argv, "smoother", defaults={"smoother": "true"})


if __name__ == "__main__":
    main()
