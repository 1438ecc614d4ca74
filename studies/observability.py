"""Observability of the IMU error states along the survey flight (issue 10, part 1).

    python studies/observability.py                        # default flight, one run
    python studies/observability.py imu=navigation         # any insim override
    python studies/observability.py trajectory.duration_s=1200 models=[m12,m15]

Why is m15 no better than m12? This study looks at what the GNSS position updates can tell
apart, for every model of the configuration, on run 0 of the configured flight (``seeds``
other than 1 is accepted and ignored: the covariances hardly depend on the draw). With
:mod:`insim.analysis.observability`:

* the degree of observability of every state over time, ``sigma_aided / sigma_unaided``
  (the same model propagated from the same P0 without GNSS), and the posterior/prior ratio;
* the observability matrix of three segments of the flight, chosen from the filter's own
  attitude (a turn banks beyond 5 deg): the last :data:`STRIP_S` s of the first strip that
  starts after ``metrics.skip_s``, the turn that follows it, and the two together; its rank
  at the information threshold :data:`insim.analysis.observability.RANK_TOL`, its singular
  values and its least observable directions named in state terms;
* correlation coefficients between the random-walk and Gauss-Markov gyro drifts (m15) and
  between each scale factor and its bias, with the degree of observability of the total
  gyro drift (random walk plus Gauss-Markov).

Writes into its run directory (``outputs/observability/<time>`` unless ``hydra.run.dir=...``):

* ``segment_rank.csv`` / ``segment_rank.md``: segment, its span, model, rank, number of
  states, deficiency, the rank of the stripped observability matrix (SOM) for comparison,
  the smallest singular values and the least observable directions;
* ``observability.csv``: per model and state, final and mean (after ``metrics.skip_s``)
  degree of observability and posterior/prior sd ratio, with the sds;
* ``correlations.csv``: per model and pair, the correlation at the end, its mean and extreme;
* ``figures/``: ``doo_<model>`` (degree of observability per block and axis, turns shaded),
  ``doo_gyro`` (the gyro drift states of every model side by side), ``gyro_rw_gm_<model>``
  (why the Gauss-Markov gyro states are not separable from the random-walk ones),
  ``scale_bias`` (scale factor versus bias correlations), ``singular_values`` (per segment).

It runs each model twice (aided, unaided) and builds one transition per second of the
segments: under a minute for the default one-hour flight at 250 Hz on 2 cores.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from insim.analysis import observability as obs
from insim.base import units
from insim.experiments import cli, plots, report, storage
from insim.navigation import ekf
from insim.simulation import scenario

STRIP_S = 60.0
"""Length (s) of the strip segment: the last part of the strip, just before its turn."""
N_SMALLEST = 4
"""Singular values and directions listed per segment and model in ``segment_rank.md``."""
AXIS_COLORS = ("#1f77b4", "#d62728", "#2ca02c")


# -- computation ---------------------------------------------------------------------------
def _scenario(spec):
    if spec.replay is not None:
        from insim.simulation.replay import replay_scenario

        return replay_scenario(spec.replay, spec.rate_hz)
    return scenario.build(spec.scenario, spec.seed, 0, rate_hz=spec.rate_hz)


def choose_segments(phases, after_s: float, strip_s: float = STRIP_S) -> dict[str, tuple[float, float]]:
    """``{"strip": ..., "turn": ..., "strip+turn": ...}`` spans (s): the last ``strip_s`` of
    the first straight phase of at least ``strip_s`` that starts at or after ``after_s`` and
    is followed by a turn, that turn, and both (the longest straight phase and the turn
    after it when none qualifies)."""
    candidates = [(i, p) for i, p in enumerate(phases[:-1])
                  if p.kind == "straight" and phases[i + 1].kind == "turn"]
    if not candidates:
        raise ValueError("the flight has no straight span followed by a turn")
    good = [(i, p) for i, p in candidates if p.t0 >= after_s and p.duration >= strip_s]
    i, p = good[0] if good else max(candidates, key=lambda ip: ip[1].duration)
    turn = phases[i + 1]
    a = max(p.t0, p.t1 - strip_s)
    return {"strip": (a, p.t1), "turn": (turn.t0, turn.t1), "strip+turn": (a, turn.t1)}


def analyse(spec, progress=print) -> dict:
    """Everything the study writes, as data."""
    sc = _scenario(spec)
    m = sc.measurements
    out: dict = {"models": {}, "timing": {}}
    for name, model in spec.models.items():
        t0 = time.perf_counter()
        sol = ekf.run(model, m, rate_hz=spec.rate_hz, cov_every=spec.cov_every)
        una = obs.unaided_run(sol, m, cov_every=spec.cov_every)
        doo = obs.degree_of_observability(sol, una)
        cor = obs.correlations(sol)
        sums = {}
        if model.has("gyro_bias", "random_walk") and model.has("gyro_bias", "gauss_markov"):
            sums = {a: obs.combination_observability(sol, una, {f"gyro RW {a}": 1.0, f"gyro GM {a}": 1.0})
                    for a in obs.AXES}
        out["models"][name] = dict(solution=sol, doo=doo, correlations=cor, gyro_sum=sums)
        out["timing"][name] = time.perf_counter() - t0
        progress(f"observability: {name}: aided and unaided runs in {out['timing'][name]:.1f} s"
                 + (f" ({sol.message})" if sol.diverged else ""))
    first = next(iter(out["models"].values()))["solution"]
    phases = obs.flight_phases(first)
    segments = choose_segments(phases, first.time[0] + spec.skip_s)
    out["phases"], out["segments"] = phases, segments
    t0 = time.perf_counter()
    for d in out["models"].values():
        d["segments"] = {label: tuple(obs.segment_observability(d["solution"], m, s0, s1, label, kind,
                                                                cov_every=spec.cov_every)
                                      for kind in ("tv", "som"))
                         for label, (s0, s1) in segments.items()}
    out["timing"]["segments"] = time.perf_counter() - t0
    return out


# -- tables --------------------------------------------------------------------------------
def segment_table(res: dict) -> pd.DataFrame:
    rows = []
    for label in res["segments"]:
        for name, d in res["models"].items():
            tv, som = d["segments"][label]
            least = tv.least_observable(max(tv.deficiency, N_SMALLEST))
            rows.append(dict(
                segment=label, t0_s=round(tv.t0, 1), t1_s=round(tv.t1, 1), model=name,
                rank=tv.rank, n_states=tv.n_states, deficiency=tv.deficiency,
                rank_som=som.rank, numerical_rank=tv.numerical_rank,
                smallest_singular_values="; ".join(f"{s:.2g}" for s, _ in least),
                least_observable="; ".join(nm for _, nm in least[:max(tv.deficiency, 1)]),
                unobservable_states="; ".join(f"{nm} ({f:.2f})" for nm, f in tv.unobservable_states())))
    return pd.DataFrame(rows)


def segment_markdown(res: dict, df: pd.DataFrame) -> str:
    lines = ["# Observability of flight segments\n",
             "Time-varying observability matrix O = [H_0; H_1 Phi_0; H_2 Phi_1 Phi_0; ...] of the "
             "filter's own linearisation at the GNSS epochs of each segment, rows over the "
             "measurement sds, columns times the prior sds; rank = number of singular values "
             f"above {obs.RANK_TOL:g} (a direction the segment's measurements shrink by less "
             "than 0.5 % in sd counts as unobservable there). rank_som: the stripped "
             "observability matrix (Goshen-Meskin & Bar-Itzhack 1992) at the same threshold; "
             "numerical_rank: the exact-arithmetic rank (numpy tolerance).\n"]
    lines.append(report.markdown(df[["segment", "t0_s", "t1_s", "model", "rank", "n_states", "deficiency",
                                     "rank_som", "numerical_rank"]]))
    lines.append(f"\n## Least observable directions (the {N_SMALLEST} smallest singular values, "
                 "or all below the threshold; weights in prior-sd units)\n")
    for label in res["segments"]:
        for name, d in res["models"].items():
            tv = d["segments"][label][0]
            lines.append(f"\n**{label}** ({tv.t0:.0f}-{tv.t1:.0f} s), {name}: rank {tv.rank} of "
                         f"{tv.n_states}\n")
            states = tv.unobservable_states()
            if states:
                lines.append("unobservable states (their fraction in the unobservable subspace): "
                             + ", ".join(f"{nm} {f:.2f}" for nm, f in states) + "\n")
            for s, nm in tv.least_observable(max(tv.deficiency, N_SMALLEST), weights=True):
                lines.append(f"- {s:.2g}: {nm}")
    return "\n".join(lines) + "\n"


def observability_table(res: dict, skip_s: float) -> pd.DataFrame:
    rows = []
    for name, d in res["models"].items():
        doo = d["doo"]
        rows += doo.table(skip_s)
        for a, (t, r) in d["gyro_sum"].items():
            k = t >= doo.time[0] + skip_s
            rows.append(dict(model=name, state=f"gyro RW+GM {a}", group="gyro RW+GM", axis=a,
                             doo_final=float(r[-1]), doo_mean=float(np.nanmean(r[k]))))
    return pd.DataFrame(rows)


def correlation_table(res: dict, skip_s: float) -> pd.DataFrame:
    rows = []
    for name, d in res["models"].items():
        c = d["correlations"]
        keep = c.time >= c.time[0] + skip_s
        for j, (a, b) in enumerate(c.pairs):
            rho = c.rho[:, j]
            i_ext = int(np.nanargmax(np.abs(rho)))
            rows.append(dict(model=name, state_a=a, state_b=b, rho_final=float(rho[-1]),
                             rho_mean=float(np.nanmean(rho[keep])), rho_extreme=float(rho[i_ext]),
                             t_extreme_s=float(c.time[i_ext])))
    return pd.DataFrame(rows)


# -- figures -------------------------------------------------------------------------------
def _shade(ax, turns, label=False):
    for i, (a, b) in enumerate(turns):
        ax.axvspan(a, b, color="0.9", zorder=0, lw=0, label="turn" if label and i == 0 else None)


def _color(i: int) -> str:
    """The palette colour of the ``i``-th model."""
    return plots.MODEL_COLORS[i % len(plots.MODEL_COLORS)]


def doo_figure(d: dict, turns, model: str):
    doo = d["doo"]
    groups = doo.groups
    fig, axes = plots.figure_grid(int(np.ceil(len(groups) / 3)), 3, height=1.9, width=10.0)
    sel = d["solution"].epoch  # the 1 Hz epoch records: enough for a figure, and fast
    t, r = doo.time[sel], doo.ratio[sel]
    for k, (label, sl) in enumerate(groups):
        ax = axes.ravel()[k]
        _shade(ax, turns, label=k == 0)
        axis_names = ("N", "E", "D") if sl.start < 9 else obs.AXES
        for j, i in enumerate(range(sl.start, sl.stop)):
            ax.plot(t, r[:, i], lw=0.8, color=AXIS_COLORS[j], label=axis_names[j])
        if sl.start < 6:
            ax.set_yscale("log")
        else:
            ax.set_ylim(0, 1.05)
        ax.set_title(label, fontsize=9)
        ax.legend(fontsize=6, loc="best", ncol=4)
    for ax in axes.ravel()[len(groups):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    for ax in axes[:, 0]:
        ax.set_ylabel("sigma / sigma unaided")
    fig.suptitle(f"{model}: degree of observability (near 1: unobservable; turns shaded)", fontsize=10)
    return fig


def gyro_doo_figure(res: dict, turns):
    fig, axes = plots.figure_grid(3, 1, height=2.0, width=8.0)
    for j, a in enumerate(obs.AXES):
        ax = axes[j, 0]
        _shade(ax, turns, label=j == 0)
        for mi, (name, d) in enumerate(res["models"].items()):
            doo = d["doo"]
            sel = d["solution"].epoch
            for label, sl in doo.groups:
                if not label.startswith("gyro ") or "scale" in label:
                    continue
                ax.plot(doo.time[sel], doo.ratio[sel, sl.start + j], lw=0.8, color=_color(mi),
                        ls="-" if "RW" in label else "--", label=f"{name} {label}")
            if a in d["gyro_sum"]:
                t, r = d["gyro_sum"][a]
                ax.plot(t, r, lw=1.0, color=_color(mi), ls=":", label=f"{name} gyro RW+GM")
        ax.set_ylim(0, 1.05)
        ax.set_ylabel(f"{a}: sigma / unaided")
        ax.legend(fontsize=6, ncol=3, loc="lower left")
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle("Gyro drift states: degree of observability", fontsize=10)
    return fig


def gyro_rw_gm_figure(d: dict, turns, model: str, segments: dict):
    c = d["correlations"]
    sol = d["solution"]
    doo = d["doo"]
    names = doo.names
    pair = [c.pairs.index((f"gyro RW {a}", f"gyro GM {a}")) for a in obs.AXES]
    fig, axes = plots.figure_grid(3, 1, height=2.2, width=8.0)
    ax = axes[0, 0]
    _shade(ax, turns, label=True)
    for j, a in enumerate(obs.AXES):
        ax.plot(c.time, c.rho[:, pair[j]], lw=0.8, color=AXIS_COLORS[j], label=f"{a}")
    ax.set_ylim(-1.05, 1.05)
    ax.set_ylabel("corr(RW, GM)")
    ax.legend(fontsize=7, ncol=4)
    ax.set_title("correlation of the random-walk and Gauss-Markov gyro drift states", fontsize=9)
    sd_ax, ax = axes[1, 0], axes[2, 0]
    _shade(sd_ax, turns)
    _shade(ax, turns)
    rows, sel = sol.epoch_rows[:len(c.time)], sol.epoch
    for j, a in enumerate(obs.AXES):
        irw, igm, color = names.index(f"gyro RW {a}"), names.index(f"gyro GM {a}"), AXIS_COLORS[j]
        sd_ax.plot(c.time, np.sqrt(sol.var[rows, irw]) / units.DEG_PER_H, lw=0.8, color=color,
                   label=f"RW {a}")
        sd_ax.plot(c.time, np.sqrt(sol.var[rows, igm]) / units.DEG_PER_H, lw=0.8, ls="--", color=color,
                   label=f"GM {a}")
        sd_ax.plot(c.time, c.sigma_sum[:, pair[j]] / units.DEG_PER_H, lw=1.0, ls=":", color=color,
                   label=f"RW+GM {a}")
        ax.plot(doo.time[sel], doo.ratio[sel, igm], lw=0.8, ls="--", color=color, label=f"GM {a}")
        ax.plot(doo.time[sel], doo.ratio[sel, irw], lw=0.8, color=color, label=f"RW {a}")
        ax.plot(*d["gyro_sum"][a], lw=1.0, ls=":", color=color, label=f"RW+GM {a}")
    sd_ax.set_ylabel("sd [deg/h]")
    sd_ax.legend(fontsize=6, ncol=3)
    sd_ax.set_title("filter sd of each state and of their sum (the drift the measurements see)",
                    fontsize=9)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("sigma / unaided")
    ax.set_xlabel("time [s]")
    ax.legend(fontsize=6, ncol=3)
    seg_txt = "; ".join(f"{lab}: {_gm_direction(d['segments'][lab][0])}" for lab in segments)
    ax.set_title("degree of observability; smallest singular value with a GM - RW direction: "
                 + seg_txt, fontsize=7)
    fig.suptitle(f"{model}: the Gauss-Markov gyro states are not separable from the random-walk ones",
                 fontsize=10)
    return fig


def _gm_direction(seg) -> str:
    """The smallest singular value whose direction names a GM and a RW gyro state."""
    for s, nm in seg.least_observable(seg.n_states):
        if "gyro GM" in nm and "gyro RW" in nm:
            return f"{s:.1g}"
    return "none"


def scale_bias_figure(res: dict, turns):
    models = [(n, d) for n, d in res["models"].items()
              if any("scale" in a for a, _ in d["correlations"].pairs)]
    if not models:
        return None
    fig, axes = plots.figure_grid(2, len(models), height=2.2, width=4.0 * len(models))
    for col, (name, d) in enumerate(models):
        c = d["correlations"]
        for row, sensor in enumerate(("gyro", "accel")):
            ax = axes[row, col]
            _shade(ax, turns, label=row == 0 and col == 0)
            for j, a in enumerate(obs.AXES):
                for k, (sa, sb) in enumerate(c.pairs):
                    if sa == f"{sensor} scale {a}":
                        ax.plot(c.time, c.rho[:, k], lw=0.8, color=AXIS_COLORS[j], label=f"{a}: {sb}")
            ax.set_ylim(-1.05, 1.05)
            ax.set_title(f"{name}: corr({sensor} scale, {sensor} bias)", fontsize=9)
            ax.legend(fontsize=6)
        axes[-1, col].set_xlabel("time [s]")
    return fig


def singular_value_figure(res: dict):
    labels = list(res["segments"])
    fig, axes = plots.figure_grid(1, len(labels), height=3.2, width=4.0 * len(labels), sharex=False)
    for k, label in enumerate(labels):
        ax = axes[0, k]
        for mi, (name, d) in enumerate(res["models"].items()):
            tv = d["segments"][label][0]
            s = np.where(tv.singular_values > 0, tv.singular_values, np.nan)
            ax.semilogy(np.arange(1, len(s) + 1), s, "o-", ms=3, lw=0.8, color=_color(mi),
                        label=f"{name}: rank {tv.rank}/{tv.n_states}")
        ax.axhline(obs.RANK_TOL, color="k", lw=0.8, ls="--", label=f"threshold {obs.RANK_TOL:g}")
        tv = next(iter(res["models"].values()))["segments"][label][0]
        ax.set_title(f"{label} ({tv.t0:.0f}-{tv.t1:.0f} s)", fontsize=9)
        ax.set_xlabel("index")
        ax.legend(fontsize=7)
    axes[0, 0].set_ylabel("scaled singular value")
    fig.suptitle("Singular values of the scaled observability matrix per segment", fontsize=10)
    return fig


def write_figures(res: dict, fig_dir: Path) -> None:
    """Every figure of the study into ``fig_dir`` (``scale_bias`` only with scale factors)."""
    turns = obs.turn_intervals(res["phases"])
    for name, d in res["models"].items():
        plots.save(doo_figure(d, turns, name), fig_dir / f"doo_{name}")
        if d["gyro_sum"]:
            plots.save(gyro_rw_gm_figure(d, turns, name, res["segments"]), fig_dir / f"gyro_rw_gm_{name}")
    plots.save(gyro_doo_figure(res, turns), fig_dir / "doo_gyro")
    if (fig := scale_bias_figure(res, turns)) is not None:
        plots.save(fig, fig_dir / "scale_bias")
    plots.save(singular_value_figure(res), fig_dir / "singular_values")


# -- the task ------------------------------------------------------------------------------
def _finals(doo: pd.DataFrame, group: str) -> str:
    """``axis final`` of every state of ``group`` in ``doo``, comma-separated."""
    return ", ".join(f"{r.axis} {r.doo_final:.2f}" for r in doo[doo.group == group].itertuples())


def summary(res: dict, cor: pd.DataFrame, doo: pd.DataFrame, out_dir: Path) -> str:
    """The console summary: segments, their ranks, and the gyro drift states of every model."""
    lines = [f"observability: run 0, {len(res['models'])} models, segments "
             + ", ".join(f"{k} {a:.0f}-{b:.0f} s" for k, (a, b) in res["segments"].items())]
    lines.append(f"segment ranks (threshold {obs.RANK_TOL:g}):")
    for label in res["segments"]:
        parts = []
        for name, d in res["models"].items():
            tv = d["segments"][label][0]
            least = tv.least_observable(1)
            parts.append(f"{name} {tv.rank}/{tv.n_states}"
                         + (f" [least: {least[0][1]}, {least[0][0]:.1g}]" if least else ""))
        lines.append(f"  {label:10s} " + "; ".join(parts))
    for name in doo.model[doo.group == "gyro GM"].unique():
        d = doo[doo.model == name]
        lines.append(f"{name}: degree of observability of the GM gyro states (final): "
                     + _finals(d, "gyro GM"))
        lines.append(f"{name}: of the RW gyro states: {_finals(d, 'gyro RW')}; "
                     f"of RW+GM: {_finals(d, 'gyro RW+GM')}")
        c = cor[(cor.model == name) & cor.state_b.str.startswith("gyro GM")]
        lines.append(f"{name}: corr(RW, GM) at the end: "
                     + ", ".join(f"{r.state_a[-1]} {r.rho_final:+.2f}" for r in c.itertuples())
                     + "; extreme: " + ", ".join(f"{r.rho_extreme:+.2f}" for r in c.itertuples()))
    t = res["timing"]
    lines.append(f"time: {t['total']:.1f} s (segments {t['segments']:.1f} s); results in {out_dir}")
    return "\n".join(lines)


def task(spec, cfg, out_dir: Path) -> None:
    if spec.kind == "export":
        cli.error("observability: `kind` must be montecarlo or replay, got export")
    t0 = time.perf_counter()
    res = analyse(spec, progress=lambda s: print(s, file=sys.stderr) if spec.progress else None)
    seg = segment_table(res)
    storage.write_csv(seg, out_dir / "segment_rank.csv")
    (out_dir / "segment_rank.md").write_text(segment_markdown(res, seg))
    doo = observability_table(res, spec.skip_s)
    storage.write_csv(doo, out_dir / "observability.csv")
    cor = correlation_table(res, spec.skip_s)
    storage.write_csv(cor, out_dir / "correlations.csv")
    if spec.figures:
        write_figures(res, out_dir / "figures")
    res["timing"]["total"] = time.perf_counter() - t0
    print(summary(res, cor, doo, out_dir))


def main(argv=None):
    cli.launch_study(task, sys.argv[1:] if argv is None else argv, "observability", defaults={"seeds": 1})


if __name__ == "__main__":
    main()
