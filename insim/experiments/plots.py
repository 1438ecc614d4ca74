"""Figures: matplotlib's object API only (no pyplot state leaks between figures).

Every function returns a :class:`matplotlib.figure.Figure`; :func:`save` writes PNG and PDF.
:func:`study_figures` draws the standard set of a Monte Carlo study from its stored results
and tables alone: the figures draw what they are handed and never rebuild a truth or re-read
a log (the flight figure uses the track that run 0's results carry). Units on every axis;
one colour per model throughout.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..base import earth, units
from ..navigation.error_state import POS, VEL
from .report import label, labels

MODEL_COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"]
STYLE = {"font.size": 9, "axes.grid": True, "grid.alpha": 0.3}


def _figure(nrows=1, ncols=1, height=2.2, width=7.0, sharex=True):
    import matplotlib

    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(width, height * nrows), layout="constrained")
        axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False)
    for ax in axes.ravel():
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=8)
    return fig, axes


def figure_grid(nrows=1, ncols=1, height=2.2, width=7.0, sharex=True):
    """A new figure with a grid of axes in the house style: ``(fig, axes (nrows, ncols))``."""
    return _figure(nrows, ncols, height, width, sharex)


def save(fig: Figure, path: Path, pdf: bool = True) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path.with_suffix(".png"), dpi=150)
    if pdf:
        fig.savefig(path.with_suffix(".pdf"))


def trajectory_figure(t: np.ndarray, lla: np.ndarray, title: str = "Survey flight") -> Figure:
    """Ground track (north/east, km, coloured by time) and height (paper Fig. 1)."""
    ned = earth.lla_difference_ned(lla, lla[0])
    fig, ax = _figure(1, 2, height=3.4, width=8.0, sharex=False)
    n = len(lla)
    sc = ax[0, 0].scatter(ned[:, 1] / 1e3, ned[:, 0] / 1e3, c=np.arange(n) / max(n - 1, 1),
                          s=1.0, cmap="viridis")
    ax[0, 0].set_xlabel("east [km]")
    ax[0, 0].set_ylabel("north [km]")
    ax[0, 0].set_aspect("equal", adjustable="datalim")
    ax[0, 0].set_title(title)
    fig.colorbar(sc, ax=ax[0, 0], label="fraction of flight")
    ax[0, 1].plot(t, lla[:, 2], lw=0.8)
    ax[0, 1].set_xlabel("time [s]")
    ax[0, 1].set_ylabel("height [m]")
    return fig


GAP_COLOR = "0.88"
"""Shade of the GNSS gaps (free-inertial spans) on every time axis."""


def shade_gaps(ax, gaps, label: bool = True) -> None:
    """Shade the GNSS gaps ``gaps`` (k, 2) (s, same time axis) on an axis; the first one is
    labelled "GNSS outage" for the legend when ``label``."""
    for i, (a, b) in enumerate(np.asarray(gaps, float).reshape(-1, 2)):
        ax.axvspan(a, b, color=GAP_COLOR, zorder=0, lw=0,
                   label="GNSS outage" if (label and i == 0) else None)


def break_at_gaps(t: np.ndarray, y: np.ndarray, gaps) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` with a NaN row inserted inside each gap that holds no sample of ``t``, so a
    line through samples that exist only outside gaps (innovations, residuals) shows the gap
    as a gap; series recorded through the gaps (errors, sigmas) are left whole."""
    gaps = np.asarray(gaps, float).reshape(-1, 2)
    t = np.asarray(t, float)
    if not len(gaps) or not len(t):
        return t, y
    a, b = gaps[:, 0], gaps[:, 1]
    empty = np.searchsorted(t, a, side="right") == np.searchsorted(t, b, side="left")
    mid = gaps[empty].mean(axis=1)
    at = np.searchsorted(t, mid)
    t2 = np.insert(np.asarray(t, float), at, mid)
    y2 = np.insert(np.asarray(y, float), at, np.nan, axis=0)
    return t2, y2


def components_figure(t, series: dict, ylabel: str, title: str, sigma: dict | None = None,
                      truth: dict | None = None, labels=("north", "east", "down"),
                      scale: float = 1.0, gaps=None) -> Figure:
    """Three stacked panels (one per axis) of one quantity for several models.

    ``series``, ``sigma`` and ``truth`` map a label (a model) to (m, 3) arrays; sigma draws a
    +-1 sigma band (dashed), truth a black dotted line. Values are multiplied by ``scale``.
    ``gaps`` (k, 2): GNSS gaps on the same time axis, shaded, and lines broken across them.
    """
    fig, ax = _figure(3, 1)
    if gaps is not None and len(gaps):  # every series shares t: break them all alike

        def broken(d):
            return {k: break_at_gaps(t, y, gaps)[1] for k, y in d.items()} if d else d

        series, sigma, truth = broken(series), broken(sigma), broken(truth)
        t = break_at_gaps(t, np.zeros(len(t)), gaps)[0]
    for i in range(3):
        a = ax[i, 0]
        if gaps is not None and len(gaps):
            shade_gaps(a, gaps, label=i == 0)
        for j, (name, y) in enumerate(series.items()):
            c = MODEL_COLORS[j % len(MODEL_COLORS)]
            a.plot(t, y[:, i] * scale, lw=0.7, color=c, label=name)
            if sigma and name in sigma:
                s = sigma[name][:, i] * scale
                a.plot(t, s, lw=0.6, ls="--", color=c)
                a.plot(t, -s, lw=0.6, ls="--", color=c)
            if truth and name in truth:
                a.plot(t, truth[name][:, i] * scale, lw=0.9, ls=":", color="k",
                       label="truth" if j == 0 else None)
        a.set_ylabel(f"{labels[i]}\n{ylabel}")
    ax[-1, 0].set_xlabel("time [s]")
    ax[0, 0].set_title(title)
    ax[0, 0].legend(loc="upper right", fontsize=7, ncol=4)
    return fig


def nees_figure(nees_df, title="Navigation consistency (run-averaged NEES / 9)",
                gaps=None) -> Figure:
    """ANEES per epoch for each model with its two-sided 95 % chi-square band; ``gaps``
    (k, 2) s: GNSS gaps, shaded."""
    fig, ax = _figure(1, 1, height=3.0)
    a = ax[0, 0]
    if gaps is not None and len(gaps):
        shade_gaps(a, gaps)
    models = list(dict.fromkeys(nees_df["model"]))
    nees_df = nees_df.assign(_label=labels(nees_df))
    for name, g in nees_df.groupby("_label", sort=False):
        c = MODEL_COLORS[models.index(g["model"].iloc[0]) % len(MODEL_COLORS)]
        smoothed = "pass" in g and g["pass"].iloc[0] == "smoothed"
        a.semilogy(g["t_s"], g["anees_nav"], lw=0.7, color=c, label=name,
                   ls="--" if smoothed else "-")
    g0 = nees_df.iloc[0]
    a.axhspan(g0["lo95"], g0["hi95"], color="0.8", alpha=0.6,
              label=f"95 % band ({int(g0['n_runs'])} runs)")
    a.axhline(1.0, color="k", lw=0.6)
    a.set_xlabel("time [s]")
    a.set_ylabel("ANEES (ideal 1)")
    a.set_title(title)
    a.legend(fontsize=7)
    return fig


def distribution_figure(runs, metrics_units: dict, title="Errors over the Monte Carlo runs") -> Figure:
    """Box plots per model (and pass) of per-run metrics (one panel per metric)."""
    runs = runs.assign(_label=labels(runs))
    names = list(dict.fromkeys(runs["_label"]))
    ok = runs[~runs["diverged"].astype(bool)]
    fig, ax = _figure(1, len(metrics_units), height=3.0, width=2.2 * len(metrics_units), sharex=False)
    for i, (col, ylabel) in enumerate(metrics_units.items()):
        a = ax[0, i]
        data = [ok.loc[ok["_label"] == n, col].to_numpy(float) for n in names]
        bp = a.boxplot(data, patch_artist=True, widths=0.6)
        a.set_xticks(range(1, len(names) + 1), names)
        for j, patch in enumerate(bp["boxes"]):
            patch.set_facecolor(MODEL_COLORS[j % len(MODEL_COLORS)])
            patch.set_alpha(0.5)
        a.set_ylabel(ylabel)
    fig.suptitle(title)
    return fig


DIST_METRICS = {"pos_rms_m": "position RMS [m]", "vel_rms_mps": "velocity RMS [m/s]",
                "roll_rms_deg": "roll RMS [deg]", "heading_rms_deg": "heading RMS [deg]",
                "nees_nav": "mean NEES / 9"}


ERROR_FIGURES = ("position_error", "velocity_error", "attitude_error")
"""The per-run figures of errors against truth (not drawn for a log without reference)."""


def model_figures(results: dict, run: int, models, out_dir: Path, per_model: bool = False) -> list[Path]:
    """Per-epoch figures of one run: innovations, residuals, position and attitude errors
    with filter sigmas, estimated versus true gyro drift and accelerometer bias, and the
    filter sigmas (paper Figs. 2-21). Models overlaid, or one figure per model."""
    groups = [[m] for m in models] if per_model else [list(models)]
    written = []
    for group in groups:
        res = {m: results[(m, run)]["series"] for m in group}
        if not all("nav_err" in s for s in res.values()):
            continue
        tag = group[0] if per_model else "models"
        first = next(iter(res.values()))
        t = first["rec_t_s"] if "rec_t_s" in first else first["t_s"]
        tg = first["gnss_t_s"]
        gaps = first.get("gaps")
        specs: list[tuple] = []
        if len(tg):
            specs += [
                ("innovations", tg, {m: s["innovation"] for m, s in res.items()}, "[m]",
                 "GNSS innovations with +-sqrt(S)",
                 {m: s["innovation_sd"] for m, s in res.items()}, None, 1.0),
                ("residuals", tg, {m: s["residual"] for m, s in res.items()}, "[m]",
                 "Post-update measurement residuals", None, None, 1.0),
            ]
        specs += [
            ("position_error", t, {m: s["nav_err"][:, POS] for m, s in res.items()}, "[m]",
             "Position error against truth with +-1 sigma", {m: s["sigma"][:, POS] for m, s in res.items()},
             None, 1.0),
            ("velocity_error", t, {m: s["nav_err"][:, VEL] for m, s in res.items()}, "[m/s]",
             "Velocity error against truth with +-1 sigma", {m: s["sigma"][:, VEL] for m, s in res.items()},
             None, 1.0),
            ("attitude_error", t, {m: s["rph_err"] for m, s in res.items()}, "[deg]",
             "Attitude error against truth with +-1 sigma", {m: s["rph_sigma"] for m, s in res.items()},
             None, 1 / units.DEG),
            ("position_sigma", t, {m: s["sigma"][:, POS] for m, s in res.items()}, "[m]",
             "Filter standard deviation of position", None, None, 1.0),
            ("attitude_sigma", t, {m: s["rph_sigma"] for m, s in res.items()}, "[deg]",
             "Filter standard deviation of attitude", None, None, 1 / units.DEG),
            ("gyro_drift", t, {m: s["est_gyro_bias"] for m, s in res.items()}, "[deg/h]",
             "Estimated (solid) and true (dotted) gyro drift",
             None, {m: s["true_gyro_bias"] for m, s in res.items() if "true_gyro_bias" in s},
             1 / units.DEG_PER_H),
            ("accel_bias", t, {m: s["est_accel_bias"] for m, s in res.items()}, "[micro-g]",
             "Estimated (solid) and true (dotted) accelerometer bias",
             None, {m: s["true_accel_bias"] for m, s in res.items() if "true_accel_bias" in s},
             1 / units.MICRO_G),
        ]
        truth_known = all(np.isfinite(s["nav_err"]).any() for s in res.values())
        note = "" if truth_known else " - no reference trajectory: no errors against truth"
        if not truth_known:
            specs = [sp for sp in specs if sp[0] not in ERROR_FIGURES]
        for name, tt, series, ylabel, title, sigma, truth, scale in specs:
            labels = ("roll", "pitch", "heading") if "attitude" in name else (
                ("x", "y", "z") if name in ("gyro_drift", "accel_bias") else ("north", "east", "down"))
            fig = components_figure(tt, series, ylabel, f"{title} (run {run}){note}", sigma=sigma,
                                    truth=truth, labels=labels, scale=scale, gaps=gaps)
            path = Path(out_dir) / f"{name}_{tag}"
            save(fig, path)
            written.append(path.with_suffix(".png"))
    return written


def stored_track(results: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """The flown track ``(t_s (k,) s, lla (k, 3) rad/rad/m)`` a study's stored results carry
    (:func:`insim.experiments.montecarlo.run_task` keeps it with run 0), or None."""
    for key in sorted(results, key=lambda k: k[1]):
        series = results[key]["series"]
        if "track_lla" in series:
            return series["track_t_s"], series["track_lla"]
    return None


def study_figures(spec, tables: dict, out_dir: Path) -> list[Path]:
    """The standard figures of a study into ``out_dir``, from its tables and stored results
    (``tables["results"]``, as :func:`insim.experiments.montecarlo.tables` returns them).

    Nothing is recomputed: results stored without a track (by an older version) give no
    flight figure, and runs stored without figure series give no per-epoch figures.
    """
    out_dir = Path(out_dir)
    written = []
    track = stored_track(tables["results"])
    if track is not None:
        save(trajectory_figure(*track), out_dir / "trajectory")
        written.append(out_dir / "trajectory.png")
    if len(tables["nees"]) and tables["nees"]["anees_nav"].notna().any():
        first = min(tables["results"], key=lambda k: k[1], default=None)
        gaps = None if first is None else tables["results"][first]["series"].get("gaps")
        save(nees_figure(tables["nees"], gaps=gaps), out_dir / "nees")
        written.append(out_dir / "nees.png")
    if spec.seeds > 1:
        save(distribution_figure(tables["runs"], DIST_METRICS), out_dir / "distributions")
        written.append(out_dir / "distributions.png")
    for run in range(min(spec.figure_runs, spec.seeds)):
        written += model_figures(tables["results"], run, list(spec.models), out_dir)
        if "smoothed" in tables:
            written += model_figures(tables["smoothed"], run, list(spec.models),
                                     out_dir / "smoothed")
            written += passes_figures(tables["results"], tables["smoothed"], run,
                                      list(spec.models), out_dir)
    return written


def passes_figure(forward: dict, smoothed: dict, model: str, run: int, color: str) -> Figure:
    """Forward against smoothed for one model and run: the errors against truth (position and
    velocity as 3-D norms, roll, pitch, heading), each over its +-1 sigma band (shaded; the
    norm's band is the RSS of the three sigmas), GNSS gaps shaded."""
    t = forward["rec_t_s"]
    gaps = forward.get("gaps")

    def norm(key, cols):
        return lambda s: np.linalg.norm(s[key][:, cols], axis=1)

    def column(key, i):
        return lambda s: s[key][:, i]

    panels = [("position [m]", norm("nav_err", POS), norm("sigma", POS), 1.0, True),
              ("velocity [m/s]", norm("nav_err", VEL), norm("sigma", VEL), 1.0, True)]
    for i, name in enumerate(("roll", "pitch", "heading")):
        panels.append((f"{name} [deg]", column("rph_err", i), column("rph_sigma", i),
                       1 / units.DEG, False))
    fig, ax = _figure(len(panels), 1, height=1.7)
    for k, (ylabel, err, sig, scale, is_norm) in enumerate(panels):
        a = ax[k, 0]
        if gaps is not None and len(gaps):
            shade_gaps(a, gaps, label=k == 0)
        for pass_, s, c in (("forward", forward, color), ("smoothed", smoothed, "k")):
            e, sd = err(s) * scale, sig(s) * scale
            a.fill_between(t, 0 if is_norm else -sd, sd, color=c, alpha=0.15, lw=0)
            a.plot(t, e, lw=0.6, color=c, label=f"{label(model, pass_)} (error, +-1 sigma)")
        a.set_ylabel(ylabel)
    ax[-1, 0].set_xlabel("time [s]")
    ax[0, 0].set_title(f"{model}: forward against smoothed (run {run})")
    ax[0, 0].legend(loc="upper right", fontsize=7, ncol=3)
    return fig


def passes_figures(forward: dict, smoothed: dict, run: int, models, out_dir: Path) -> list[Path]:
    """:func:`passes_figure` of each model's run ``run`` (those stored with figure series
    and a truth) as ``passes_<model>``."""
    written = []
    for j, m in enumerate(models):
        fw, sm = forward.get((m, run)), smoothed.get((m, run))
        if fw is None or sm is None or "nav_err" not in fw["series"]:
            continue
        if not np.isfinite(fw["series"]["nav_err"]).any():
            continue
        fig = passes_figure(fw["series"], sm["series"], m, run, MODEL_COLORS[j % len(MODEL_COLORS)])
        path = Path(out_dir) / f"passes_{m}"
        save(fig, path)
        written.append(path.with_suffix(".png"))
    return written
