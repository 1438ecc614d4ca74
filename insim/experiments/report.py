"""Human-readable tables: the console summary, the paper's accuracy table and Table 1.

Reads the study tables (pandas DataFrames from :mod:`insim.experiments.tabulate`); writes Markdown and
CSV. Units are converted only here (cm, cm/s, deg).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..navigation.error_state import QUANTITIES

ACCURACY_ROWS = [
    # label, runs.csv column, scale, unit
    ("position RMS error", "pos_rms_m", 100.0, "cm"),
    ("position filter sd", "pos_sd_m", 100.0, "cm"),
    ("velocity RMS error", "vel_rms_mps", 100.0, "cm/s"),
    ("velocity filter sd", "vel_sd_mps", 100.0, "cm/s"),
    ("roll RMS error", "roll_rms_deg", 1.0, "deg"),
    ("pitch RMS error", "pitch_rms_deg", 1.0, "deg"),
    ("roll filter sd", "roll_sd_deg", 1.0, "deg"),
    ("heading RMS error", "heading_rms_deg", 1.0, "deg"),
    ("heading filter sd", "heading_sd_deg", 1.0, "deg"),
    ("mean NEES / 9", "nees_nav", 1.0, "-"),
    ("mean NIS / 3", "nis", 1.0, "-"),
    ("mean velocity NIS / 3", "nis_vel", 1.0, "-"),   # left out without GNSS velocities
]
OUTAGE_ROWS = [
    ("position RMS error, GNSS aided", "aided_pos_rms_m", 100.0, "cm"),
    ("position RMS error in outages", "outage_pos_rms_m", 100.0, "cm"),
    ("worst position error in outages", "outage_pos_max_m", 100.0, "cm"),
    ("worst position error at an outage's end", "outage_pos_end_m", 100.0, "cm"),
    ("worst velocity error in outages", "outage_vel_max_mps", 100.0, "cm/s"),
    ("worst heading error in outages", "outage_heading_max_deg", 1.0, "deg"),
]
"""Rows the accuracy table adds when the scored window has GNSS outages."""
GROUND_ROWS = [
    ("ground error, mono-plotting RMSE_r", "ground_rmse_r_m", 100.0, "cm"),
    ("ground error, mono-plotting RMSE_r", "ground_rmse_r_px", 1.0, "GSD"),
    ("ground error, stereo RMSE_z", "ground_rmse_z_m", 100.0, "cm"),
    ("predicted mono-plotting RMSE_r", "ground_pred_r_m", 100.0, "cm"),
    ("predicted stereo RMSE_z", "ground_pred_z_m", 100.0, "cm"),
]
"""Rows the accuracy table adds with a camera (direct georeferencing of its images)."""


def _fmt(v: float, unit: str) -> str:
    if not np.isfinite(v):
        return "n/a"
    if unit == "deg":
        return f"{v:.4f}"
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"


def label(model: str, pass_: str | None = "forward") -> str:
    """How the console and the figures name a model's pass: the model for the forward pass
    (or none given), ``"<model> smoothed"`` for the smoothed one."""
    return model if pass_ is None or pass_ == "forward" or pd.isna(pass_) else f"{model} {pass_}"


def labels(df: pd.DataFrame, model: str = "model", pass_: str = "pass") -> pd.Series:
    """:func:`label` of every row of a table with a model and (maybe) a pass column."""
    if pass_ not in df:
        return df[model].astype(str)
    return pd.Series([label(m, p) for m, p in zip(df[model], df[pass_], strict=True)],
                     index=df.index, dtype=object)


def accuracy_table(summary: pd.DataFrame) -> pd.DataFrame:
    """Per model: mean over runs with its 95 % interval, in the paper's units (the value
    alone where there is no interval, e.g. a single replayed log; quantities no model has a
    value of, e.g. errors of a log without reference, are left out)."""
    rows = []
    gaps = "outage_s_mean" in summary and bool(np.nanmax(summary["outage_s_mean"].to_numpy(float),
                                                         initial=0.0) > 0)
    extra = (OUTAGE_ROWS if gaps else []) + (GROUND_ROWS if "ground_rmse_r_m_mean" in summary else [])
    for name, col, scale, unit in ACCURACY_ROWS + extra:
        if f"{col}_mean" not in summary or not np.isfinite(summary[f"{col}_mean"].to_numpy(float)).any():
            continue
        row = {"quantity": name, "unit": unit}
        for (_, s), lab in zip(summary.iterrows(), labels(summary), strict=True):
            m, lo, hi = (s[f"{col}_{k}"] * scale for k in ("mean", "ci95_lo", "ci95_hi"))
            interval = f" [{_fmt(lo, unit)}, {_fmt(hi, unit)}]" if np.isfinite(lo) else ""
            row[lab] = f"{_fmt(m, unit)}{interval}"
        rows.append(row)
    return pd.DataFrame(rows)


def table1(models: dict) -> pd.DataFrame:
    """The paper's Table 1 for the configured models: which error blocks each one has."""
    keys = sorted({b.key for m in models.values() for b in m.blocks},
                  key=lambda k: (QUANTITIES.index(k.split("/")[0]), k))
    rows = [{"error block (3 states)": k,
             **{name: ("yes" if any(b.key == k for b in m.blocks) else "") for name, m in models.items()}}
            for k in keys]
    rows.append({"error block (3 states)": "total states (incl. 9 navigation)",
                 **{name: str(m.n_states) for name, m in models.items()}})
    return pd.DataFrame(rows)


def compare_lines(compare: pd.DataFrame, metrics=("pos_rms_m", "heading_rms_deg")) -> list[str]:
    """The console's paired differences of ``metrics``, with interval and test."""
    out = []
    for _, r in compare[compare.metric.isin(metrics)].iterrows():
        if not np.isfinite(r.mean_diff):
            continue
        a, b = label(r.model_a, r.get("pass_a")), label(r.model_b, r.get("pass_b"))
        line = f"  {a} - {b} {r.metric}: {r.mean_diff:+.4g} "
        if r.n_pairs < 2:  # one run (a replayed log): the difference, no statistics
            out.append(line + f"({100 * r.rel_diff:+.1f} %), one run: no interval or test")
        else:
            out.append(line + f"[{r.ci95_lo:+.4g}, {r.ci95_hi:+.4g}] ({100 * r.rel_diff:+.1f} %), "
                       f"p = {r.p_value:.2g} (paired t), n = {r.n_pairs}")
    return out


def status_lines(runs: pd.DataFrame, summary: pd.DataFrame, excluded: bool = False,
                 max_listed: int = 3) -> list[str]:
    """The console's account of the runs' verdicts: counts per model, then a loud warning
    for inconsistent runs kept in the means (which tests failed, and the worst case) and one
    line per diverged run (which test tripped, when), at most ``max_listed`` per model.
    ``excluded``: the means leave the inconsistent runs out (``exclude_inconsistent``)."""
    counts = ", ".join(f"{lab} {r.n_ok}/{r.n_inconsistent}/{r.n_diverged}"
                       for r, lab in zip(summary.itertuples(), labels(summary), strict=True))
    lines = [f"runs ok/inconsistent/diverged: {counts} (of {int(summary.n_runs.max())} each)"]
    if "status" not in runs:
        return lines
    reason = runs["reason"].fillna("").astype(str)
    runs = runs.assign(_label=labels(runs))
    bad = runs[runs["status"] == "inconsistent"]
    if len(bad):
        kept = "left out of" if excluded else "KEPT in"
        lines.append(f"WARNING: {len(bad)} of {len(runs)} runs are INCONSISTENT (a chi-square "
                     f"test of their NIS or NEES failed) and are {kept} the means and "
                     "intervals below:")
        for model, g in bad.groupby("_label", sort=False):
            n = int((runs["_label"] == model).sum())
            r = reason[g.index]
            n_nis = int(r.str.contains("NIS:").sum())
            n_nees = int(r.str.contains("NEES:").sum())
            worst = g.loc[g["nis"].idxmax()] if g["nis"].notna().any() else g.iloc[0]
            lines.append(f"  {model}: {len(g)}/{n} runs inconsistent (NIS test failed in "
                         f"{n_nis}, NEES test in {n_nees}); e.g. run {int(worst.seed)}: "
                         f"{reason[worst.name]}")
        lines.append("  (runs.csv: columns status, reason)")
    div = runs[runs["status"] == "diverged"]
    for model, g in div.groupby("_label", sort=False):
        for row in g.head(max_listed).itertuples():
            lines.append(f"diverged: {model} run {int(row.seed)}: {reason[row.Index]} "
                         "(left out of the means)")
        if len(g) > max_listed:
            lines.append(f"diverged: {model}: {len(g) - max_listed} more (runs.csv)")
    return lines


def coverage_lines(runs: pd.DataFrame, outages: pd.DataFrame, skip_s: float,
                   max_listed: int = 6) -> list[str]:
    """The console's account of GNSS coverage: epochs used and, when the scored window has
    gaps, the free-inertial spans with the worst position error at their ends. The spans are
    those of one run that did not diverge (the first model's forward pass; a simulated
    outage is the same in every run), since a diverged run stops where it diverged; when
    every run diverged, that is said instead."""
    if "gnss_epochs" not in runs:
        return []
    ok = runs[~runs["diverged"].astype(bool)]
    if "pass" in ok:
        ok = ok[ok["pass"] == "forward"]
    if not len(ok):
        return ["GNSS: every run DIVERGED (above): no coverage to report"]
    epochs = ok["gnss_epochs"].to_numpy(float)
    used = (f"{int(epochs.min())}" if epochs.min() == epochs.max()
            else f"{int(epochs.min())}-{int(epochs.max())}")
    line = f"GNSS: {used} epochs used per run, scored from {skip_s:g} s"
    first = ok.iloc[0]
    mine = outages[(outages.model == first.model) & (outages.seed == first.seed)] if len(outages) else outages
    if "pass" in mine:
        mine = mine[mine["pass"] == "forward"]
    if not len(mine):
        return [line + ", no outage in the scored window"]
    spans = mine.drop_duplicates(["start_s", "end_s"])
    total = float(spans["duration_s"].sum())
    listed = ", ".join(f"{r.start_s:.1f}-{r.end_s:.1f} s" for r in spans.head(max_listed).itertuples())
    more = f" and {len(spans) - max_listed} more" if len(spans) > max_listed else ""
    lines = [line + f"; FREE-INERTIAL (no GNSS) for {total:.1f} s: {listed}{more} "
             "(outages.csv; scored in the outage rows below)"]
    kept = outages.merge(ok[["model", "seed"]], on=["model", "seed"])
    worst = kept.assign(_label=labels(kept)).groupby("_label", sort=False)["pos_end_m"].max()
    lines.append("  worst position error at an outage's end: "
                 + ", ".join(f"{m} {v:.3g} m" for m, v in worst.items()))
    return lines


def smoother_lines(summary: pd.DataFrame) -> list[str]:
    """A warning for every model whose smoothed pass is worse than its forward pass in
    position RMS (a smoother adds information; worse means the filter's process noise is
    wrong for the truth, for example zero)."""
    if "pass" not in summary or "pos_rms_m_mean" not in summary:
        return []
    lines = []
    by = summary.set_index(["model", "pass"])["pos_rms_m_mean"]
    for model in dict.fromkeys(summary["model"]):
        fw, sm = (float(by.get((model, p), np.nan)) for p in ("forward", "smoothed"))
        if np.isfinite(fw) and np.isfinite(sm) and sm > fw:
            lines.append(f"WARNING: {model}'s smoothed pass is WORSE than its forward pass (position "
                         f"RMS {_fmt(100 * sm, 'cm')} cm against {_fmt(100 * fw, 'cm')} cm): the smoother "
                         "trusts the filter's process noise, which looks too small for this truth "
                         "(check imu.* and tuning.*)")
    return lines


def camera_line(result) -> str:
    """The console's account of a camera study: its exposures, GSD and map grid."""
    runs, spec = result.runs, result.spec
    epsg = next((r.forward.series.photo_epsg for r in result.results.values()
                 if r.forward.series.has_photos), None)
    grid = f", EO in EPSG:{int(epsg)}" if epsg is not None else ""
    gsd = float(np.nanmedian(runs["ground_gsd_m"].to_numpy(float)))
    n = int(np.nanmax(runs["ground_photos"].to_numpy(float)))
    return (f"camera: {n} exposures per run scored (after {spec.skip_s:g} s), GSD {100 * gsd:.3g} cm; "
            f"ground errors on a {spec.camera.grid[0]} x {spec.camera.grid[1]} image grid{grid} "
            "(photos.csv, eo/)")


def console_summary(result, out_dir: Path | None = None) -> str:
    """What the ``insim`` command prints of a :class:`~insim.experiments.results.StudyResult`:
    the verdicts, the GNSS coverage, the accuracy table, the paired comparisons and the share
    of epochs with ANEES inside its band."""
    spec, s = result.spec, result.summary
    acc = accuracy_table(s)
    lines = [f"insim {spec.name}: {spec.seeds} runs x {len(spec.models)} models -> {out_dir or 'memory'}",
             *status_lines(result.runs, s, spec.exclude_inconsistent),
             *smoother_lines(s),
             *coverage_lines(result.runs, result.outages, spec.skip_s),
             "", ("mean over runs [95 % BCa bootstrap interval]:" if spec.seeds > 1
                  else "one run (no intervals):"), markdown(acc)]
    if result.photos is not None and "ground_photos" in result.runs:
        lines += [camera_line(result)]
    paired = compare_lines(result.compare) if len(result.compare) else []
    if paired:
        lines += ["", "paired differences (a - b), 95 % CI:"] + paired
    nees = result.nees
    if len(nees):
        nees = nees[(nees.t_s >= spec.skip_s) & nees.anees_nav.notna()]
    if len(nees):
        inside = nees.assign(ok=(nees.anees_nav >= nees.lo95) & (nees.anees_nav <= nees.hi95),
                             _label=labels(nees))
        frac = inside.groupby("_label", sort=False)["ok"].mean()
        lines += ["", f"epochs after {spec.skip_s:g} s with ANEES inside its 95 % band: "
                  + ", ".join(f"{m} {100 * v:.0f} %" for m, v in frac.items())]
    return "\n".join(lines)


def markdown(df: pd.DataFrame) -> str:
    """A GitHub Markdown table (no extra dependency)."""
    cols = list(df.columns)
    lines = ["| " + " | ".join(map(str, cols)) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for _, r in df.iterrows()]
    return "\n".join(lines) + "\n"
