"""Error budget of every model by covariance analysis and Monte Carlo ablation (issue 10, part 3).

    python studies/error_budget.py                          # default flight, 30 runs per source
    python studies/error_budget.py seeds=100                # tighter Monte Carlo intervals
    python studies/error_budget.py trajectory.duration_s=1200 models=[m12,m15]

What does each error source of the truth contribute to each model's navigation errors? With
:mod:`insim.analysis.budget`, for every model of the configuration against the configured
truth (trajectory, IMU, GNSS, initial and lever-arm errors):

* the linear covariance analysis: the true error covariance of the (possibly mis-modelled)
  filter, propagated with its own gains, split by source (each IMU error process per
  sensor, the GNSS white and correlated noise, the initial navigation errors, the lever arm);
  the contributions add up to the total;
* the Monte Carlo ablation: ``seeds`` runs of the truth with one source on at a time (and
  all on), common random numbers, every model on each, the mean squared error per quantity
  with a 95 % BCa interval;
* their agreement: the discrepancy of the covariance MSE from the Monte Carlo mean in units
  of the interval (``|d| <= 1``: inside).

Quantities: 3-D position and velocity, roll/pitch (per level axis), heading; at the end of
the flight and RMS over the records after ``metrics.skip_s``.

Writes into its run directory (``outputs/error_budget/<time>`` unless ``hydra.run.dir=...``):

* ``budget.csv``: a row per model, source (and ``all``), statistic (``end``, ``mean``) and
  quantity: covariance and Monte Carlo MSE with the interval, both as RMS, the share of the
  source in the covariance total, the discrepancy; ``claims.csv``: per model and quantity
  the RMS the filter's own covariance claims beside the true one;
* ``budget.md``: per model and statistic a table (rows sources, columns quantities) of the
  covariance RMS, the Monte Carlo RMS with its interval and the share, and the agreement;
* ``figures/budget_end``, ``figures/budget_rms``: stacked bars of the MSE by source per model
  and quantity, covariance analysis beside Monte Carlo (with the full-truth mean and
  interval).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from insim.analysis import budget
from insim.analysis.budget import quantities
from insim.experiments import cli, plots, report, storage

DEFAULT_SEEDS = 30
"""Runs per source when ``seeds`` is not given."""
STAT_TITLES = {"end": "at the end of the flight", "mean": "RMS over the flight"}
SOURCE_COLORS = ["#1f77b4", "#aec7e8", "#ff7f0e", "#ffbb78", "#2ca02c", "#98df8a", "#d62728",
                 "#ff9896", "#9467bd", "#c5b0d5", "#8c564b", "#c49c94", "#e377c2", "#7f7f7f"]


# -- computation ---------------------------------------------------------------------------
def analyse(spec, progress=None) -> dict:
    """The covariance budgets, the ablation and their agreement, with timings."""
    from joblib import Parallel, delayed

    say = progress or (lambda s: None)
    ss = spec.scenario
    sources = budget.active_sources(ss)
    t0 = time.perf_counter()
    names = list(spec.models)
    jobs = min(len(names), max(1, spec.n_jobs if spec.n_jobs > 0 else len(names)))
    got = Parallel(n_jobs=jobs)(delayed(budget.covariance_budget)(
        spec.models[n], ss, sources, rate_hz=spec.rate_hz, cov_every=spec.cov_every) for n in names)
    budgets = dict(zip(names, got, strict=True))
    t_cov = time.perf_counter() - t0
    say(f"error budget: covariance analysis of {', '.join(names)} in {t_cov:.1f} s")
    t0 = time.perf_counter()
    step = max(1, (len(sources) + 1) * spec.seeds // 20)

    def tick(done, total):
        if done % step == 0 or done == total:
            say(f"error budget: ablation {done}/{total} runs, {time.perf_counter() - t0:.0f} s")

    mc = budget.ablate(ss, spec.models, sources + [budget.ALL], spec.seeds, spec.seed,
                         spec.rate_hz, spec.cov_every, spec.skip_s, n_jobs=spec.n_jobs,
                         progress=tick)
    t_mc = time.perf_counter() - t0
    table = budget.agreement(budgets, mc, spec.skip_s)
    total = {(r.model, r.stat, r.quantity): r.cov_mse for r in table.itertuples() if r.source == budget.ALL}
    table.insert(table.columns.get_loc("cov_mse") + 1, "cov_share", [
        r.cov_mse / total[(r.model, r.stat, r.quantity)] for r in table.itertuples()])
    return dict(budgets=budgets, mc=mc, table=table, sources=sources,
                timing=dict(covariance=t_cov, ablation=t_mc))


def claims_table(res: dict, skip_s: float) -> pd.DataFrame:
    """Per model, statistic and quantity: the RMS the filter claims and the true one."""
    rows = []
    for name, b in res["budgets"].items():
        s = b.summary(skip_s)
        for stat in budget.STATS:
            true, claim = quantities.rms(s[f"total_{stat}"]), quantities.rms(s[f"filter_{stat}"])
            for q, qn in enumerate(quantities.QUANTITIES):
                rows.append(dict(model=name, stat=stat, quantity=qn, unit=quantities.UNITS[qn],
                                 true_rms=true[q], filter_rms=claim[q],
                                 claimed_over_true=claim[q] / true[q]))
    return pd.DataFrame(rows)


# -- tables --------------------------------------------------------------------------------
def _cell(r) -> str:
    return (f"{r.cov_rms:.3g} / {r.mc_rms:.3g} [{r.mc_rms_lo:.3g}, {r.mc_rms_hi:.3g}]"
            f" ({100 * r.cov_share:.0f} %)")


def _agreement(t: pd.DataFrame) -> tuple[int, pd.Series]:
    """How many comparisons lie outside their 95 % interval, and the row of the largest discrepancy."""
    return int((~t.inside).sum()), t.loc[t.discrepancy.abs().idxmax()]


def markdown(res: dict, spec) -> str:
    """``budget.md``: the agreement, then per model and statistic the sources' table."""
    t = res["table"]
    n_out, worst = _agreement(t)
    lines = ["# Error budget\n",
             f"Covariance analysis / Monte Carlo ablation ({res['mc'].n_runs} runs per source, "
             "one source on at a time, common random numbers) [95 % BCa interval] (share of the "
             "source in the covariance total). RMS in m (position, 3-D), m/s (velocity, 3-D), "
             "deg (roll/pitch per axis, heading); 'mean' is the RMS over the records after "
             f"{spec.skip_s:g} s.\n",
             f"Agreement: {n_out} of {len(t)} comparisons outside their 95 % interval "
             f"(about {0.05 * len(t):.0f} expected by chance); largest discrepancy "
             f"{worst.discrepancy:+.2f} interval half-widths ({worst.model}, {worst.source}, "
             f"{worst.stat}, {worst.quantity}).\n"]
    claims = claims_table(res, spec.skip_s)
    qs = quantities.QUANTITIES
    for name in res["budgets"]:
        for stat in ("end", "mean"):
            cells = {(r.source, r.quantity): r for r in t[(t.model == name) & (t.stat == stat)].itertuples()}
            claim = {r.quantity: r.filter_rms for r in
                     claims[(claims.model == name) & (claims.stat == stat)].itertuples()}
            rows = [{"source": cells[s, qs[0]].label, **{q: _cell(cells[s, q]) for q in qs}}
                    for s in [*res["sources"], budget.ALL]]
            rows.append({"source": "filter's own claim", **{q: f"{claim[q]:.3g}" for q in qs}})
            lines.append(f"## {name}, {STAT_TITLES[stat]}\n")
            lines.append(report.markdown(pd.DataFrame(rows)))
    return "\n".join(lines)


# -- figures -------------------------------------------------------------------------------
def budget_figure(res: dict, stat: str):
    """Stacked bars of the MSE by source, a row per model and a column per quantity: the
    covariance analysis (plain) beside the Monte Carlo ablation (hatched), with the
    full-truth Monte Carlo mean and its 95 % interval; the sources' legend on the right."""
    from matplotlib.patches import Patch

    t = res["table"]
    t = t[t.stat == stat]
    names, sources = list(res["budgets"]), list(res["sources"])
    nq = len(quantities.QUANTITIES)
    colors = [SOURCE_COLORS[i % len(SOURCE_COLORS)] for i in range(len(sources))]
    fig, axes = plots.figure_grid(len(names), nq + 1, height=1.9, width=12.0, sharex=False)
    for mi, name in enumerate(names):
        for qi, qn in enumerate(quantities.QUANTITIES):
            ax = axes[mi, qi]
            f2 = quantities.SCALE[qn] ** 2
            by = {r.source: r for r in t[(t.model == name) & (t.quantity == qn)].itertuples()}
            for k, col in enumerate(("cov_mse", "mc_mse")):   # one bar of the sources stacked
                v = np.array([getattr(by[s], col) for s in sources]) * f2
                ax.bar([k] * len(v), v, 0.7, bottom=np.r_[0.0, np.cumsum(v)[:-1]], color=colors,
                       hatch="//" if k else None, edgecolor="white", lw=0.3)
            a = by[budget.ALL]
            ax.errorbar(1, a.mc_mse * f2, yerr=[[(a.mc_mse - a.mc_lo) * f2], [(a.mc_hi - a.mc_mse) * f2]],
                        fmt="k_", ms=12, capsize=3)
            ax.set_xticks([0, 1], ["cov", "MC"])
            ax.set_xlim(-0.6, 1.6)
            if mi == 0:
                ax.set_title(f"{qn} [{quantities.UNITS[qn]}^2]", fontsize=9)
            if qi == 0:
                ax.set_ylabel(f"{name}: MSE")
        axes[mi, nq].axis("off")
    handles = [Patch(color=c, label=budget.SOURCE_LABELS[s]) for c, s in zip(colors, sources, strict=True)]
    handles.append(Patch(facecolor="white", edgecolor="black", hatch="//", label="Monte Carlo ablation"))
    axes[0, nq].legend(handles=handles, loc="upper left", fontsize=7, frameon=False)
    axes[-1, nq].text(0, 0.5, "bar: black, Monte Carlo\nwith all sources on,\n95 % interval", fontsize=7,
                      transform=axes[-1, nq].transAxes)
    fig.suptitle(f"Error budget {STAT_TITLES[stat]}: covariance analysis and Monte Carlo ablation "
                 f"({res['mc'].n_runs} runs per source), MSE by source", fontsize=10)
    return fig


# -- command -------------------------------------------------------------------------------
def summary(res: dict, out_dir: Path) -> str:
    """The console summary: the agreement and every model's total at the end."""
    t = res["table"]
    n_out, worst = _agreement(t)
    tim = res["timing"]
    lines = [f"error budget: {len(res['sources'])} sources, {res['mc'].n_runs} runs each (and all on)",
             f"agreement: {n_out} of {len(t)} outside the 95 % interval; largest "
             f"discrepancy {worst.discrepancy:+.2f} ({worst.model}, {worst.source}, {worst.stat}, "
             f"{worst.quantity})"]
    end = t[(t.stat == "end") & (t.source == budget.ALL)]
    for r in end.itertuples():
        lines.append(f"  {r.model} {r.quantity:10s} end: cov {r.cov_rms:.3g} {r.unit}, MC {r.mc_rms:.3g} "
                     f"[{r.mc_rms_lo:.3g}, {r.mc_rms_hi:.3g}]")
    lines.append(f"time: covariance {tim['covariance']:.0f} s, ablation {tim['ablation']:.0f} s, "
                 f"total {tim['total']:.0f} s; results in {out_dir}")
    return "\n".join(lines)


def task(spec, cfg, out_dir: Path) -> None:
    """The study's Hydra task: analyse, write the tables, report and figures, print the summary."""
    if spec.kind != "montecarlo":
        cli.error("error_budget: `kind` must be montecarlo (a simulated truth)")
    t0 = time.perf_counter()
    try:
        res = analyse(spec, progress=lambda s: print(s, file=sys.stderr) if spec.progress else None)
    except ValueError as e:
        cli.error(f"error_budget: {e}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    storage.write_csv(res["table"], out_dir / "budget.csv")
    storage.write_csv(claims_table(res, spec.skip_s), out_dir / "claims.csv")
    (out_dir / "budget.md").write_text(markdown(res, spec))
    if spec.figures:
        for stat, name in (("end", "budget_end"), ("mean", "budget_rms")):
            plots.save(budget_figure(res, stat), out_dir / "figures" / name)
    res["timing"]["total"] = time.perf_counter() - t0
    print(summary(res, out_dir))


def main(argv=None):
    cli.launch_study(task, sys.argv[1:] if argv is None else argv, "error_budget",
                     defaults={"seeds": DEFAULT_SEEDS})


if __name__ == "__main__":
    main()
