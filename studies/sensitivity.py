"""Sensitivity of the m15 - m12 gain to the stochastic parameters (issue 10, part 2).

Sun et al. (2008, ISPRS Archives XXXVII-B5) find the 15-state model no better than the
12-state one and suspect badly chosen Gauss-Markov parameters. This study sweeps the
filter's tuning against a fixed truth, and the truth's Markov share with a matched tuning:

``gm_sd``, ``gm_tau``
    m15 tuned with the gyro Gauss-Markov sigma (``tuning.gyro.gm_sd_deg_per_h``), or
    correlation time (``tuning.gyro.gm_tau_s``), ``factor`` x the truth's, against the matched m12;
``rw``
    m12 tuned with ``factor`` x its gyro random-walk strength, against the matched m15.
    m12 has no Markov state, so its random walk carries the truth's random walk and its
    Markov drift lumped together, root PSD ``sqrt(q_rw + 2 sigma^2 / tau)``
    (:func:`insim.navigation.error_state.build_model`); the point scales that whole root
    PSD by ``factor`` with ``tuning.gyro.rw_deg_per_h_per_sqrt_h = factor * rw`` and
    ``tuning.gyro.gm_tau_s = tau / factor^2`` (tau enters m12 only there; its initial sd
    is unchanged). Scaling the ``rw`` key alone would hardly move m12 (0.01 of its
    0.17 deg/h/sqrt(h) by default);
``truth_gm``
    the truth's gyro Gauss-Markov sigma ``factor`` x the configured one
    (``imu.gyro.gm_sd_deg_per_h``, from no Markov drift to a Markov-dominated one), both
    models tuned to the truth (matched: the ``tuning`` group left as configured).

Default: tuning factors 0.1 to 10 (5 log-spaced points), truth factors 0, 0.25, 0.5, 1, 4.
Every point is a plain insim run directory under ``points/`` (its ``overrides.txt`` is the
``insim`` command line that reproduces it); factor 1 of every sweep is the point
``matched`` (``insim models=[m12,m15]``). A tuning point runs only the swept model and is
paired with the other model of ``matched``. Common random numbers: a run's truth and
measurements depend only on the scenario and the run index
(:func:`insim.simulation.scenario.build`), never on the tuning, so run r of every point of a
tuning sweep sees the same realisation; along ``truth_gm`` every stream but the gyro
Gauss-Markov one is the same, and that one scales with sigma.

    python studies/sensitivity.py                                   # 4 sweeps x 5 points x 20 seeds
    python studies/sensitivity.py seeds=5 factors=0.1,1,10 sweeps=gm_sd,rw   # study keys, insim overrides

Writes into its run directory (``outputs/sensitivity/<time>`` unless ``hydra.run.dir=...``):

* ``sensitivity.csv``: per sweep, factor and quantity (position, velocity, roll/pitch,
  heading RMS after ``metrics.skip_s``): the means of m12 and m15 [95 % BCa], the paired
  ratio m15 / m12 (geometric mean of the per-run ratios, 95 % t interval on the logs,
  :func:`insim.analysis.statistics.paired_ratio`) as the gain in % with its p, and the
  relative mean difference with the paired t and Wilcoxon p of
  :func:`insim.experiments.tabulate.compare_table` (what ``compare.csv`` gives);
* ``sensitivity_nees.csv``: per sweep, factor and model, ANEES (mean NEES / 9 over runs and
  epochs after ``metrics.skip_s``), the 10 % and 90 % quantiles over epochs of the
  run-averaged NEES, the two-sided 95 % chi-square band of the run average at one epoch,
  the fraction of epochs inside it, the mean NIS / 3 and the run counts;
* ``sensitivity.md``: both as tables, the answer, and the wall time;
* ``figures/markov_answer``: "would better Markov parameters have helped m15?" at a
  glance: the gain of m15 tuned with sigma or tau x 0.1 .. 10 over matched m12;
* ``figures/sweep_<name>``: per sweep, the gain per quantity and the ANEES per model.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from insim.analysis import consistency, statistics
from insim.experiments import cli, compose, montecarlo, plots, report, storage, tabulate
from insim.navigation.error_state import N_NAV

TUNING_FACTORS = tuple(float(f) for f in np.logspace(-1, 1, 5))
TRUTH_FACTORS = (0.0, 0.25, 0.5, 1.0, 4.0)
SWEEPS = {
    "gm_sd": ("tuning", ("m15",), "m15 tuned with the gyro Gauss-Markov sigma x factor"),
    "gm_tau": ("tuning", ("m15",), "m15 tuned with the gyro Gauss-Markov tau x factor"),
    "rw": ("tuning", ("m12",), "m12 tuned with its gyro random-walk root PSD x factor"),
    "truth_gm": ("truth", ("m12", "m15"), "truth gyro Gauss-Markov sigma x factor, matched tuning"),
}
"""Sweep name: (what it varies, the models a point computes, its title)."""
MODELS = ("m12", "m15")
MATCHED = "matched"
QUANTITIES = [("position", "pos_rms_m"), ("velocity", "vel_rms_mps"),
              ("roll/pitch", "rollpitch_rms_deg"), ("heading", "heading_rms_deg")]
"""Quantity and its runs.csv column (roll/pitch: sqrt((roll^2 + pitch^2) / 2), added here)."""
SWEEP_COLORS = {"gm_sd": "#1f77b4", "gm_tau": "#d62728", "rw": "#2ca02c", "truth_gm": "#9467bd"}


# -- the points --------------------------------------------------------------------------------
def _digits(x: float) -> float:
    """``x`` to the 6 digits the reproducing command prints."""
    return float(f"{x:.6g}")


def point_keys(sweep: str, factor: float, gyro: dict) -> dict:
    """The keys of point ``factor`` of ``sweep`` (see the module docstring; dotted, as
    :func:`insim.study` takes them); ``gyro`` is the truth's gyro datasheet (``imu.gyro``,
    datasheet units)."""
    sd, tau, rw = gyro["gm_sd_deg_per_h"], gyro["gm_tau_s"], gyro["rw_deg_per_h_per_sqrt_h"]
    if sweep == "gm_sd":
        return {"tuning.gyro.gm_sd_deg_per_h": _digits(factor * sd)}
    if sweep == "gm_tau":
        return {"tuning.gyro.gm_tau_s": _digits(factor * tau)}
    if sweep == "rw":
        return {"tuning.gyro.rw_deg_per_h_per_sqrt_h": _digits(factor * rw),
                "tuning.gyro.gm_tau_s": _digits(tau / factor**2)}
    if sweep == "truth_gm":
        return {"imu.gyro.gm_sd_deg_per_h": _digits(factor * sd)}
    raise ValueError(f"`sweeps`: unknown sweep {sweep!r}; one of {', '.join(SWEEPS)}")


def point_value(sweep: str, factor: float, gyro: dict, duration_s: float) -> tuple[float, str, float]:
    """The swept quantity at ``factor`` in datasheet units, its unit, and the truth's Markov
    share of the time-varying gyro drift at the end of the flight,
    ``sigma^2 / (sigma^2 + q_rw T)`` (the truth of ``truth_gm`` points, else the configured one)."""
    sd, tau, rw = gyro["gm_sd_deg_per_h"], gyro["gm_tau_s"], gyro["rw_deg_per_h_per_sqrt_h"]
    truth_sd = factor * sd if sweep == "truth_gm" else sd
    var = truth_sd**2 + rw**2 * duration_s / 3600.0
    share = truth_sd**2 / var if var > 0 else np.nan
    value, unit = {"gm_sd": (factor * sd, "deg/h"), "gm_tau": (factor * tau, "s"),
                   "rw": (factor * np.sqrt(rw**2 + 2 * sd**2 / tau * 3600.0), "deg/h/sqrt(h)"),
                   "truth_gm": (factor * sd, "deg/h")}[sweep]
    return float(value), unit, float(share)


def point_label(sweep: str, factor: float) -> str:
    return MATCHED if factor == 1.0 else f"{sweep}_x{factor:.3g}"


def _key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def merged(base: list[str], extra: list[str]) -> list[str]:
    """``base`` overrides without those of the keys ``extra`` sets, then ``extra``."""
    keys = {_key(o) for o in extra}
    return [o for o in base if _key(o) not in keys] + list(extra)


def plan(spec, sweeps, factors, truth_factors) -> dict[str, dict]:
    """The points to run: label -> ``keys`` (beyond the base), ``models``, and the
    ``(sweep, factor)`` pairs it serves (``matched`` serves factor 1 of every sweep)."""
    for m in MODELS:
        if m not in spec.config["model"]:
            raise ValueError(f"`model.{m}`: the study compares m12 and m15; define them")
    gyro = spec.config["imu"]["gyro"]
    if not gyro["gm_sd_deg_per_h"] > 0:
        raise ValueError("`imu.gyro.gm_sd_deg_per_h`: the sweeps scale the truth's gyro "
                         f"Gauss-Markov drift, which must be positive, got {gyro['gm_sd_deg_per_h']}")
    points: dict[str, dict] = {MATCHED: {"keys": {}, "models": MODELS, "serves": []}}
    for sweep in sweeps:
        kind, models, _ = SWEEPS[sweep]
        for f in (truth_factors if kind == "truth" else factors):
            label = point_label(sweep, f)
            if label != MATCHED:
                points[label] = {"keys": point_keys(sweep, f, gyro), "models": models,
                                 "serves": []}
            points[label]["serves"].append((sweep, f))
    return points


def run_points(base, command: list[str], points: dict, out_dir: Path, progress=print) -> dict:
    """Run every point, the study ``base`` with the point's keys (:func:`insim.experiments.
    compose.derive`), into the resumable insim run directory ``out_dir/points/<label>``, with
    the ``insim`` command that reproduces it from the study's ``command`` in ``overrides.txt``;
    returns label -> ``runs``, ``nees``, ``spec``, ``computed`` (runs not stored yet), ``seconds``."""
    out = {}
    for label, p in points.items():
        t0 = time.perf_counter()
        keys = {**p["keys"], "models": list(p["models"]), "figures": False, "figure_runs": 0}
        spec = compose.derive(base, keys)
        where = Path(out_dir) / "points" / label
        todo = len(montecarlo.missing(spec, montecarlo.stored(spec, where)))
        t = montecarlo.run_study(spec, where)
        args = merged(command, compose.overrides(keys))
        (where / "overrides.txt").write_text("insim " + " ".join(args) + "\n")
        out[label] = {"runs": t.runs, "nees": t.nees, "spec": spec, "computed": todo,
                      "seconds": time.perf_counter() - t0}
        progress(f"sensitivity: {label} ({', '.join(p['models'])}): {todo} of {spec.seeds} runs "
                 f"computed, {out[label]['seconds']:.1f} s")
    return out


# -- tables ------------------------------------------------------------------------------------
def _with_rollpitch(runs: pd.DataFrame) -> pd.DataFrame:
    return runs.assign(rollpitch_rms_deg=np.sqrt((runs.roll_rms_deg**2 + runs.pitch_rms_deg**2) / 2))


def _kept(runs: pd.DataFrame, exclude_inconsistent: bool) -> pd.DataFrame:
    status = tabulate.run_status(runs)
    keep = (status == "ok") | ((status == "inconsistent") & (not exclude_inconsistent))
    return runs[keep.to_numpy()]


def _sources(points: dict, label: str) -> dict[str, str]:
    """Model -> the point its runs come from at point ``label``: the point, or ``matched``
    for the model it does not run."""
    return {m: label if m in points[label]["models"] else MATCHED for m in MODELS}


def _forward(runs: pd.DataFrame, model: str) -> pd.DataFrame:
    return runs[(runs.model == model) & (runs["pass"] == "forward")]


def model_runs(done: dict, points: dict, sweep: str, factor: float) -> pd.DataFrame:
    """runs.csv rows (forward pass) of m12 and m15 at a sweep point: the swept model's from
    its point, the other's from ``matched``."""
    src = _sources(points, point_label(sweep, factor))
    return _with_rollpitch(pd.concat([_forward(done[src[m]]["runs"], m) for m in MODELS], ignore_index=True))


def _paired(a: pd.DataFrame, b: pd.DataFrame, col: str) -> dict:
    """:func:`insim.analysis.statistics.paired_ratio` of ``col``, ``b`` over ``a``, on
    the seeds kept in both."""
    a, b = a.set_index("seed"), b.set_index("seed")
    seeds = a.index.intersection(b.index)
    return statistics.paired_ratio(a.loc[seeds, col].to_numpy(float), b.loc[seeds, col].to_numpy(float))


def _pct(r: dict, prefix: str) -> dict:
    """A ratio of :func:`_paired` as a gain in % (``<prefix>_pct``, ``_lo_pct``, ``_hi_pct``)."""
    return {f"{prefix}{end}_pct": 100 * (r[f"ratio{end}"] - 1) for end in ("", "_lo", "_hi")}


def gain_rows(runs: pd.DataFrame, exclude_inconsistent: bool = False,
              matched: pd.DataFrame | None = None) -> list[dict]:
    """Per quantity, m15 against m12 on the runs kept in both (paired by seed): the means,
    ratio and gain of :func:`insim.analysis.statistics.paired_ratio` and the relative
    difference and p-values of :func:`insim.experiments.tabulate.compare_table`. With
    ``matched`` (the swept model's runs at the matched tuning): ``self_pct`` and its
    interval, the swept model at this point over itself matched, minus 1."""
    cmp = tabulate.compare_table(runs, [("m15", "m12")], exclude_inconsistent).set_index("metric")
    kept = _kept(runs, exclude_inconsistent)
    a, b = kept[kept.model == "m12"], kept[kept.model == "m15"]
    rows = []
    for q, col in QUANTITIES:
        r = _paired(a, b, col)
        c = cmp.loc[col]
        row = {"quantity": q, "n_pairs": r["n_runs"],
               "m12": r["forward"], "m12_lo": r["forward_lo"], "m12_hi": r["forward_hi"],
               "m15": r["smoothed"], "m15_lo": r["smoothed_lo"], "m15_hi": r["smoothed_hi"],
               "ratio": r["ratio"], "ratio_lo": r["ratio_lo"], "ratio_hi": r["ratio_hi"],
               **_pct(r, "gain"), "p_no_gain": r["p_no_gain"], "rel_diff_pct": 100 * c.rel_diff,
               "p_value": c.p_value, "p_wilcoxon": c.p_wilcoxon,
               "self_pct": np.nan, "self_lo_pct": np.nan, "self_hi_pct": np.nan}
        if matched is not None:
            swept = kept[kept.model == matched.model.iloc[0]]
            row.update(_pct(_paired(_kept(_with_rollpitch(matched), exclude_inconsistent), swept,
                                    col), "self"))
        rows.append(row)
    return rows


def nees_rows(runs: pd.DataFrame, nees: pd.DataFrame, skip_s: float,
              exclude_inconsistent: bool = False) -> list[dict]:
    """Per model: ANEES over the kept runs and the epochs after ``skip_s`` (the mean of the
    runs' ``nees_nav``), the 10 %/90 % quantiles over epochs of the run-averaged NEES / 9 and
    the fraction of epochs inside its 95 % chi-square band (:func:`consistency.chi2_band` of the
    runs kept: the band of one epoch; the time mean of a consistent filter lies well inside
    it), the mean NIS / 3, and the run counts."""
    rows = []
    status = tabulate.run_status(runs)
    for m in MODELS:
        r = runs[runs.model == m]
        k = _kept(r, exclude_inconsistent)
        lo, hi = consistency.chi2_band(max(len(k), 1), N_NAV)
        e = nees[(nees.model == m) & (nees["pass"] == "forward") & (nees.t_s >= skip_s)]
        an = e.anees_nav.to_numpy(float)
        an = an[np.isfinite(an)]
        p10, p90 = np.quantile(an, [0.1, 0.9]) if len(an) else (np.nan, np.nan)
        rows.append({"model": m, "n_runs": len(r),
                     "n_diverged": int((status[r.index] == "diverged").sum()),
                     "n_inconsistent": int((status[r.index] == "inconsistent").sum()),
                     "anees": float(k.nees_nav.mean()), "band_lo": lo, "band_hi": hi,
                     "epoch_p10": float(p10), "epoch_p90": float(p90),
                     "in_band": float(np.mean((an >= lo) & (an <= hi))) if len(an) else np.nan,
                     "anis": float(k.nis.mean())})
    return rows


def tables(done: dict, points: dict, sweeps, base) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``sensitivity.csv`` and ``sensitivity_nees.csv`` (see the module docstring)."""
    gyro = base.config["imu"]["gyro"]
    duration = float(base.config["trajectory"].get("duration_s", np.nan))
    ex = base.exclude_inconsistent
    gains, nees = [], []
    for sweep in sweeps:
        kind, swept, _ = SWEEPS[sweep]
        matched = _forward(done[MATCHED]["runs"], swept[0]) if kind == "tuning" else None
        for f in sorted(f for p in points.values() for s, f in p["serves"] if s == sweep):
            label = point_label(sweep, f)
            value, unit, share = point_value(sweep, f, gyro, duration)
            head = {"sweep": sweep, "factor": f, "value": value, "unit": unit,
                    "markov_share": share, "point": label}
            runs = model_runs(done, points, sweep, f)
            gains += [{**head, **r} for r in gain_rows(runs, ex, matched)]
            src = _sources(points, label)
            ne = pd.concat([done[src[m]]["nees"].query("model == @m") for m in MODELS])
            nees += [{**head, **r, "point": src[r["model"]]}
                     for r in nees_rows(runs, ne, base.skip_s, ex)]
    return pd.DataFrame(gains), pd.DataFrame(nees)


# -- the answer and the report ----------------------------------------------------------------
def best_tuning(gains: pd.DataFrame, quantity: str, matched: bool = True) -> pd.Series | None:
    """The m15 tuning (``gm_sd`` or ``gm_tau`` point; with ``matched=False`` not the matched
    one) with the lowest gain of ``quantity``; None if there is none."""
    g = gains[gains.sweep.isin(["gm_sd", "gm_tau"]) & (gains.quantity == quantity)]
    if not matched:
        g = g[g.point != MATCHED]
    return None if g.empty else g.loc[g.gain_pct.idxmin()]


def answer(gains: pd.DataFrame) -> str:
    """"Would better Markov parameters have helped m15?", from the ``gm_sd``/``gm_tau`` points:
    per quantity the matched gain, whether the matched tuning is the best of the sweeps, and
    the best other tuning's gain and its m15 against the matched m15 (paired; "helped" when
    that whole interval is below 0)."""
    lines = []
    for q, _ in QUANTITIES:
        best, other = best_tuning(gains, q), best_tuning(gains, q, matched=False)
        if best is None:
            return "The gm_sd and gm_tau sweeps were not run: no answer."
        m = gains[(gains.point == MATCHED) & (gains.quantity == q)]
        text = f"{q}: "
        if len(m):
            m = m.iloc[0]
            text += (f"matched {_ci(m.gain_pct, m.gain_lo_pct, m.gain_hi_pct)} %"
                     f"{' (the best of the sweeps)' if best.point == MATCHED else ''}, ")
        if other is not None:
            verdict = "helped" if other.self_hi_pct < 0 else "no significant help"
            text += (f"best other {other.sweep} x {other.factor:.3g} "
                     f"{_ci(other.gain_pct, other.gain_lo_pct, other.gain_hi_pct)} %, against the "
                     f"matched m15 {_ci(other.self_pct, other.self_lo_pct, other.self_hi_pct)} % "
                     f"({verdict})")
        lines.append(text.rstrip(", "))
    return "; ".join(lines) + "."


def _ci(v, lo, hi, fmt="+.2f") -> str:
    return f"{v:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]"


def markdown(gains: pd.DataFrame, nees: pd.DataFrame, base, seconds: float, done: dict) -> str:
    """``sensitivity.md``: the answer, the wall time, and per sweep its gains and ANEES."""
    computed = sum(d["computed"] for d in done.values())
    per_point = ", ".join(f"{k} {d['seconds']:.1f} s" for k, d in done.items())
    lines = [f"# Sensitivity of the m15 - m12 gain to the stochastic parameters ({base.seeds} runs "
             "per point)\n",
             "Gain = m15 / m12 - 1 of the RMS error after "
             f"{base.skip_s:g} s: geometric mean of the paired per-run ratios [95 % t interval on "
             "the logs], in %; negative: m15 better. ANEES: mean NEES / 9 over runs and epochs; "
             "band: two-sided 95 % chi-square band of the run-averaged NEES / 9 at one epoch "
             "(in band: fraction of epochs inside it).\n",
             f"Would better Markov parameters have helped m15? {answer(gains)}\n",
             f"Wall time: {seconds:.0f} s for {len(done)} points on {os.cpu_count()} cores, "
             f"{computed} runs computed, the others reused from the run directory "
             f"({per_point}).\n"]
    for sweep in dict.fromkeys(gains.sweep):
        g, n = gains[gains.sweep == sweep], nees[nees.sweep == sweep]
        lines.append(f"## {sweep}: {SWEEPS[sweep][2]}\n")
        rows = []
        for f in dict.fromkeys(g.factor):
            gf, nf = g[g.factor == f].set_index("quantity"), n[n.factor == f].set_index("model")
            first = gf.iloc[0]
            row = {"factor": f"{f:.3g}", f"value [{first.unit}]": f"{first.value:.4g}",
                   "Markov share": f"{first.markov_share:.3f}"}
            for q, _ in QUANTITIES:
                r = gf.loc[q]
                row[f"{q} gain %"] = _ci(r.gain_pct, r.gain_lo_pct, r.gain_hi_pct)
            row["p (position)"] = f"{gf.loc['position'].p_no_gain:.2g}"
            for m in MODELS:
                r = nf.loc[m]
                row[f"ANEES {m}"] = f"{r.anees:.2f} ({100 * r.in_band:.0f} % in band)"
            rows.append(row)
        band = n.iloc[0]
        lines += [report.markdown(pd.DataFrame(rows)),
                  f"ANEES band [{band.band_lo:.2f}, {band.band_hi:.2f}].\n"]
    return "\n".join(lines)


# -- figures -----------------------------------------------------------------------------------
def _x_axis(ax, sweep: str, factors) -> None:
    f = sorted(set(factors))
    if SWEEPS[sweep][0] == "truth" and min(f) <= 0:
        ax.set_xscale("symlog", linthresh=min(v for v in f if v > 0), linscale=0.5)
    else:
        ax.set_xscale("log")
    ax.set_xticks(f, [f"{v:.2g}" for v in f])
    ax.minorticks_off()
    ax.axvline(1.0, color="0.4", lw=0.8, ls="--")


def _gain_panel(ax, g: pd.DataFrame, color: str, label: str, shift: float = 0.0) -> None:
    g = g.sort_values("factor")
    x = g.factor.to_numpy(float) * (1 + shift)
    ax.errorbar(x, g.gain_pct, yerr=[g.gain_pct - g.gain_lo_pct, g.gain_hi_pct - g.gain_pct],
                fmt="o-", ms=4, lw=0.9, capsize=3, color=color, label=label)
    ax.axhline(0.0, color="k", lw=0.7)


def sweep_figure(gains: pd.DataFrame, nees: pd.DataFrame, sweep: str) -> plots.Figure:
    """One sweep: the gain per quantity with 95 % intervals, and the ANEES of m12 and m15
    (markers: time mean; bars: 10 %-90 % over epochs; grey: the 95 % band of one epoch)."""
    g, n = gains[gains.sweep == sweep], nees[nees.sweep == sweep]
    fig, ax = plots.figure_grid(1, 5, height=2.9, width=15.0, sharex=False)
    xlabel = "truth / configured" if SWEEPS[sweep][0] == "truth" else "tuning / truth"
    for a, (q, _) in zip(ax[0, :4], QUANTITIES, strict=True):
        _gain_panel(a, g[g.quantity == q], SWEEP_COLORS[sweep], sweep)
        _x_axis(a, sweep, g.factor)
        a.set_title(f"{q} RMS")
        a.set_xlabel(xlabel + " (dashed: truth)")
    ax[0, 0].set_ylabel("m15 / m12 - 1 [%]")
    a = ax[0, 4]
    for j, m in enumerate(MODELS):
        r = n[n.model == m].sort_values("factor")
        a.errorbar(r.factor * (1 + 0.04 * (2 * j - 1)), r.anees,
                   yerr=[r.anees - r.epoch_p10, r.epoch_p90 - r.anees], fmt="o-", ms=4, lw=0.9,
                   capsize=2, color=plots.MODEL_COLORS[j + 1], label=m)
    r = n.sort_values("factor")
    a.fill_between(r.factor, r.band_lo, r.band_hi, color="0.85", label="95 % band, one epoch")
    _x_axis(a, sweep, n.factor)
    a.axhline(1.0, color="k", lw=0.7)
    a.set_title("ANEES (NEES / 9)")
    a.set_xlabel(xlabel)
    a.legend(fontsize=7)
    fig.suptitle(f"{sweep}: {SWEEPS[sweep][2]} (95 % intervals; negative gain: m15 better)")
    return fig


def answer_figure(gains: pd.DataFrame) -> plots.Figure:
    """Would better Markov parameters have helped m15? The gain of m15 tuned with the gyro
    Gauss-Markov sigma (or tau) x factor over the matched m12, per quantity."""
    fig, ax = plots.figure_grid(1, 4, height=3.2, width=13.0, sharex=False)
    for a, (q, _) in zip(ax[0], QUANTITIES, strict=True):
        m = gains[(gains.point == MATCHED) & (gains.quantity == q)]
        if len(m):
            a.axhspan(m.gain_lo_pct.iloc[0], m.gain_hi_pct.iloc[0], color="0.85",
                      label="matched m15 (95 %)")
        for k, sweep in enumerate(("gm_sd", "gm_tau")):
            g = gains[(gains.sweep == sweep) & (gains.quantity == q)]
            if not g.empty:
                name = "sigma" if sweep == "gm_sd" else "tau"
                _gain_panel(a, g, SWEEP_COLORS[sweep], f"m15 tuned with {name} x factor",
                            shift=0.04 * (2 * k - 1))
                _x_axis(a, sweep, g.factor)
        a.set_title(f"{q} RMS")
        a.set_xlabel("Gauss-Markov tuning / truth (dashed: truth)")
    ax[0, 0].set_ylabel("m15 / m12 - 1 [%] (below 0: m15 better)")
    ax[0, 0].legend(fontsize=7)
    b = best_tuning(gains, "position")
    best = "" if b is None else (f"; best position gain {b.gain_pct:+.2f} % [{b.gain_lo_pct:+.2f}, "
                                 f"{b.gain_hi_pct:+.2f}] at {b.sweep} x {b.factor:.2g}"
                                 + (" (matched)" if b.point == MATCHED else ""))
    fig.suptitle("Would better Markov parameters have helped m15?\n"
                 f"m15 / m12 - 1 with 95 % intervals{best}")
    return fig


# -- the study ---------------------------------------------------------------------------------
def run(base, out_dir: Path, sweeps=tuple(SWEEPS), factors=TUNING_FACTORS,
        truth_factors=TRUTH_FACTORS, figures: bool | None = None, progress=print,
        command: list[str] = ()) -> dict:
    """Run the study around the study ``base`` (a StudySpec; ``command``: the insim keys it
    was made from, for the reproducing commands) into ``out_dir`` and write its tables and
    figures (``figures``: None follows the configuration's ``figures``). Returns ``gains``,
    ``nees`` (the two tables), ``points`` (label -> runs, nees, spec, seconds), ``seconds``."""
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    points = plan(base, sweeps, factors, truth_factors)
    done = run_points(base, list(command), points, out_dir, progress)
    gains, nees = tables(done, points, list(sweeps), base)
    storage.write_csv(gains, out_dir / "sensitivity.csv")
    storage.write_csv(nees, out_dir / "sensitivity_nees.csv")
    if base.figures if figures is None else figures:
        if {"gm_sd", "gm_tau"} & set(sweeps):
            plots.save(answer_figure(gains), out_dir / "figures" / "markov_answer")
        for sweep in sweeps:
            plots.save(sweep_figure(gains, nees, sweep), out_dir / "figures" / f"sweep_{sweep}")
    seconds = time.perf_counter() - t0
    text = markdown(gains, nees, base, seconds, done)
    (out_dir / "sensitivity.md").write_text(text)
    progress(text)
    return {"gains": gains, "nees": nees, "points": done, "seconds": seconds}


def _numbers(key: str, text: str, positive: bool) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"`{key}`: must be a comma-separated list of numbers, got {text!r}") from None
    if not values or not all(np.isfinite(v) and (v > 0 if positive else v >= 0) for v in values):
        raise ValueError(f"`{key}`: must be {'positive' if positive else 'non-negative'} finite "
                         f"numbers, got {text!r}")
    return tuple(sorted(set(values)))


def parse(argv: list[str]) -> tuple[dict, list[str]]:
    """The study keys (``factors=0.1,1,10``, ``truth_factors=0,1,4``, ``sweeps=gm_sd,rw``) and
    the remaining arguments (insim's)."""
    options: dict = {}
    rest = []
    for a in argv:
        key, _, value = a.partition("=")
        if key == "factors":
            options["factors"] = _numbers(key, value, positive=True)
        elif key == "truth_factors":
            options["truth_factors"] = _numbers(key, value, positive=False)
        elif key == "sweeps":
            names = tuple(dict.fromkeys(v.strip() for v in value.split(",")))
            bad = [n for n in names if n not in SWEEPS]
            if bad or not names:
                raise ValueError(f"`sweeps`: unknown sweep {bad[0] if bad else value!r}; one or "
                                 f"more of {', '.join(SWEEPS)}")
            options["sweeps"] = names
        elif a in ("-m", "--multirun") or a.startswith("hydra/sweeper"):
            raise ValueError(f"`{a}`: the study sweeps by itself; run it without a Hydra multirun")
        else:
            rest.append(a)
    return options, rest


def main(argv=None):
    options, argv = cli.study_options("sensitivity", parse, list(sys.argv[1:] if argv is None else argv))
    overrides = [a for a in argv if not a.startswith(("hydra.", "-"))]

    def task(spec, cfg, out_dir: Path) -> None:
        try:
            run(spec, out_dir, command=overrides, **options)
        except ValueError as e:  # ConfigError included: one line, exit 2
            cli.error(str(e))

    cli.launch_study(task, argv, "sensitivity")


if __name__ == "__main__":
    main()
