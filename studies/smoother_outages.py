"""GNSS outages bridged by the smoother: error against outage length, in a strip and in a turn.

Outages are where smoothing matters most: forward, the error grows from the last fix to the
end of the gap; smoothed, the fixes on both sides hold it, and it peaks inside the gap. This
study places outages of 10, 30, 60 and 120 s (``lengths=...``) centred on straight strips
and on turns of the default flight (one outage per strip or turn, at least 60 s of GNSS
between them, all after ``metrics.skip_s``; the default flight's strips last 88 s and its
teardrop turns 107 s, so the longest outages run into the neighbouring phase), runs every
model with the smoother (``smoother=true``) and reads each outage's errors from ``outages.csv``.

    python studies/smoother_outages.py                        # 20 seeds x 1 h
    python studies/smoother_outages.py seeds=5 lengths=10,60  # study keys, then insim overrides

Writes into its run directory (``outputs/smoother_outages/<time>``) everything ``insim
smoother=true`` writes, plus ``outage_study.csv`` / ``.md``: per model, pass, placement and
length, the mean over runs [95 % BCa interval] of the worst position, velocity, roll/pitch
and heading errors inside the outage, and the paired ratio smoothed / forward of the worst
position error (geometric mean, 95 % t interval on the logs, paired t-test p); and
``figures/outage_length``: worst position error against outage length, forward and
smoothed, strip and turn.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from insim.analysis import statistics
from insim.experiments import cli, montecarlo, plots, report, storage
from insim.simulation import scenario
from insim.simulation.phases import phases_from_roll

LENGTHS_S = (10.0, 30.0, 60.0, 120.0)
"""Outage lengths (s) unless ``lengths=`` is given."""
SPACING_S = 60.0
"""GNSS time kept between two outages (s): the filter reconverges in between."""
ERRORS = [("pos_max_m", "worst position error", "m"), ("vel_max_mps", "worst velocity error", "m/s"),
          ("level_max_deg", "worst roll/pitch error", "deg"),
          ("heading_max_deg", "worst heading error", "deg")]


def phases(spec) -> list[tuple[str, float, float]]:
    """``(kind, start_s, end_s)`` of the flight's straight spans (``strip``) and turns, from the
    truth of run 0 by the package's one turn detector
    (:func:`insim.simulation.phases.phases_from_roll`); times from the start."""
    sc = scenario.build(spec.scenario, spec.seed, 0, rate_hz=1.0)
    truth = sc.reference.truth
    t = truth.time - truth.time[0]
    return [("strip" if p.kind == "straight" else "turn", p.t0, p.t1)
            for p in phases_from_roll(t, truth.rph[:, 0])]


def place_outages(spans, lengths, skip_s: float, spacing_s: float = SPACING_S) -> list[dict]:
    """One outage of each length centred on a strip and one centred on a turn (an outage
    longer than its strip or turn runs into the neighbouring ones), in flight order after
    ``skip_s``, each at least ``spacing_s`` after the previous one. Raises ValueError naming
    what does not fit."""
    todo = [("strip", L) for L in lengths] + [("turn", L) for L in lengths]
    placed, last_end = [], skip_s
    for kind, a, b in spans:
        k = next((k for k, (place, _) in enumerate(todo) if place == kind), None)   # the next one here
        if k is None:
            continue
        L, mid = todo[k][1], 0.5 * (a + b)
        start, end = mid - L / 2, mid + L / 2
        if start >= last_end + spacing_s:
            placed.append({"place": kind, "length_s": L, "start_s": start, "end_s": end})
            last_end = end
            todo.pop(k)
    if todo:
        raise ValueError(f"the flight has no room for outages {todo}: fly longer "
                         "(trajectory.duration_s) or ask for fewer lengths")
    return placed


def _lengths(text: str) -> tuple[float, ...]:
    """The outage lengths of ``lengths=10,30`` (positive seconds); a bad list is one line."""
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        values = ()
    if not values or not all(np.isfinite(v) and 0 < v <= 3600 for v in values):
        cli.error(f"`lengths`: must be a comma-separated list of outage lengths in (0, 3600] s, got {text!r}")
    return values


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    given = [a.partition("=")[2] for a in argv if a.startswith("lengths=")]
    argv = [a for a in argv if not a.startswith("lengths=")]
    lengths = _lengths(given[-1]) if given else LENGTHS_S
    with cli.one_line_errors():  # a bad key, or lengths the flight cannot hold: one line
        base = cli.compose_spec([a for a in argv if not a.startswith("hydra.")])
        spans = phases(base)
        try:
            placed = place_outages(spans, lengths, base.skip_s)
        except ValueError as e:
            cli.error(f"`lengths`: {e}")
    windows = ",".join(f"[{p['start_s']:.1f},{p['end_s']:.1f}]" for p in placed)
    argv += [f"gnss.outages=[{windows}]", "smoother=true"]

    def task(spec, cfg, out_dir: Path) -> None:
        spec.figure_runs = max(spec.figure_runs, 1)
        result = montecarlo.run_study(spec, out_dir, figures=spec.figures)
        table = summarise(result.outages, placed)
        storage.write_csv(table, out_dir / "outage_study.csv")
        text = markdown(table, spec)
        (out_dir / "outage_study.md").write_text(text)
        if spec.figures:
            plots.save(length_figure(table, list(spec.models)), out_dir / "figures" / "outage_length")
        print(report.console_summary(result, out_dir))
        print()
        print(text)

    cli.launch_study(task, argv, "smoother_outages")


def summarise(outages: pd.DataFrame, placed: list[dict]) -> pd.DataFrame:
    """Per model, pass, placement and length: the mean over runs [95 % BCa] of each error of
    :data:`ERRORS`, and on the smoothed rows the paired ratio smoothed / forward of the worst
    position error (:func:`insim.analysis.statistics.paired_ratio`)."""
    mids = np.array([0.5 * (p["start_s"] + p["end_s"]) for p in placed])
    gap_mid = 0.5 * (outages.start_s + outages.end_s).to_numpy(float)
    nearest = np.abs(gap_mid[:, None] - mids[None, :]).argmin(axis=1)
    # a gap runs from the last GNSS epoch before the outage to the first after it
    match = np.abs(gap_mid - mids[nearest]) < 2.0
    o = outages.assign(start_key=nearest)[match]
    rows = []
    for (model, key), g in o.groupby(["model", "start_key"], sort=False):
        p = placed[key]
        fw = g[g["pass"] == "forward"].set_index("seed")
        sm = g[g["pass"] == "smoothed"].set_index("seed")
        seeds = fw.index.intersection(sm.index)
        r = statistics.paired_ratio(fw.loc[seeds, "pos_max_m"], sm.loc[seeds, "pos_max_m"])
        for pass_, d in (("forward", fw), ("smoothed", sm)):
            row = {"model": model, "pass": pass_, "place": p["place"], "length_s": p["length_s"],
                   "start_s": p["start_s"], "n_runs": len(d)}
            for col, _, _ in ERRORS:   # the mean of the finite values, its interval
                row[col], row[f"{col}_lo"], row[f"{col}_hi"] = statistics.mean_interval(d[col])
            if pass_ == "smoothed":
                row.update(pos_ratio=r["ratio"], pos_ratio_lo=r["ratio_lo"],
                           pos_ratio_hi=r["ratio_hi"], pos_ratio_p=r["p_no_gain"])
            rows.append(row)
    order = {m: i for i, m in enumerate(dict.fromkeys(outages.model))}   # the models in their order
    return pd.DataFrame(rows).sort_values(["model", "place", "length_s", "pass"], ignore_index=True,
                                          key=lambda c: c.map(order) if c.name == "model" else c)


def markdown(table: pd.DataFrame, spec) -> str:
    cols = {"model": table.model, "pass": table["pass"], "place": table.place,
            "outage [s]": table.length_s.map(lambda v: f"{v:g}")}
    for col, name, unit in ERRORS:
        cols[f"{name} [{unit}]"] = [f"{v:.3g} [{lo:.3g}, {hi:.3g}]" for v, lo, hi in
                                    zip(table[col], table[f"{col}_lo"], table[f"{col}_hi"],
                                        strict=True)]
    cols["position smoothed / forward"] = [
        "" if not np.isfinite(r) else f"{r:.2f} [{lo:.2f}, {hi:.2f}], p = {p:.1g}"
        for r, lo, hi, p in zip(table.pos_ratio, table.pos_ratio_lo, table.pos_ratio_hi, table.pos_ratio_p,
                                strict=True)]
    return (f"# GNSS outages, forward against smoothed ({spec.seeds} runs)\n\n"
            "Worst error inside each outage: mean over runs [95 % BCa interval]; the ratio is "
            "the geometric mean of the paired per-run ratios [95 % t interval on the logs] "
            "with the paired t-test p.\n\n" + report.markdown(pd.DataFrame(cols)))


def length_figure(table: pd.DataFrame, models) -> plots.Figure:
    """Worst position error in the outage against its length: forward (solid), smoothed
    (dashed), strip (circles) and turn (squares), one colour per model, 95 % intervals."""
    fig, ax = plots.figure_grid(1, 1, height=3.6, width=6.5)
    a = ax[0, 0]
    for j, m in enumerate(models):
        c = plots.MODEL_COLORS[j % len(plots.MODEL_COLORS)]
        for place, marker in (("strip", "o"), ("turn", "s")):
            for pass_, ls in (("forward", "-"), ("smoothed", "--")):
                g = table[(table.model == m) & (table.place == place) & (table["pass"] == pass_)]
                g = g.sort_values("length_s")
                a.errorbar(g.length_s * (1 + 0.03 * (j - 1)), g.pos_max_m,
                           yerr=[g.pos_max_m - g.pos_max_m_lo, g.pos_max_m_hi - g.pos_max_m],
                           color=c, ls=ls, marker=marker, ms=4, capsize=2, lw=0.9,
                           label=f"{report.label(m, pass_)}, {place}")
    a.set_xscale("log")
    a.set_yscale("log")
    lengths = sorted(set(table.length_s))
    a.set_xticks(lengths, [f"{v:g}" for v in lengths])
    a.minorticks_off()
    a.set_xlabel("outage length [s]")
    a.set_ylabel("worst position error in the outage [m]")
    a.set_title("GNSS outages: forward against smoothed (95 % intervals)")
    a.legend(fontsize=6, ncol=2)
    return fig


if __name__ == "__main__":
    main()
