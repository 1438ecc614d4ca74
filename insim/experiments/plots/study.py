"""The standard figures of a Monte Carlo study, drawn from its stored results and tables.

:func:`study_figures` writes the flight, the run-averaged NEES with each model's chi-square
band, the distributions of the per-run errors, and per figure run :func:`model_figures` (and
with the smoother :func:`passes_figure`). Nothing is recomputed: the figures draw the
results' series (:class:`insim.experiments.results.RunSeries`), by (model, run) of a pass.
"""

from __future__ import annotations

import os
from functools import partial
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ...base import units
from ...navigation.error_state import POS, VEL
from .flight import stored_track, trajectory_figure
from .panels import closure_figure, normalised_figure, per_model_figure, sigma_figure
from .style import (
    FRD,
    NED,
    RPH,
    collector_paused,
    figure_grid,
    fill_band,
    inside,
    model_color,
    save,
    shade_spans,
    thin,
    thin_band,
    turn_spans,
)

DIST_METRICS = {"pos_rms_m": "position RMS [m]", "vel_rms_mps": "velocity RMS [m/s]",
                "roll_rms_deg": "roll RMS [deg]", "heading_rms_deg": "heading RMS [deg]",
                "nees_nav": "mean NEES / 9"}
SENSOR_FIGURES = {  # figure name: (quantity, unit label, scale from SI, what)
    "gyro_drift": ("gyro_bias", "[deg/h]", 1 / units.DEG_PER_H, "gyro drift"),
    "accel_bias": ("accel_bias", "[micro-g]", 1 / units.MICRO_G, "accelerometer bias"),
    "gyro_scale": ("gyro_scale", "[ppm]", 1 / units.PPM, "gyro scale factor error"),
    "accel_scale": ("accel_scale", "[ppm]", 1 / units.PPM, "accelerometer scale factor error"),
}
"""The per-run figures of the sensor-error estimates (body axes, FRD) against their truth."""
Job = partial
"""A figure job: called, it draws one figure, saves it and returns its PNG path in a list."""
FIGURE_WORKERS = 4
"""Most processes that draw a study's figures (a figure takes about 0.8 s to draw and save)."""


def study_turns(results: dict) -> np.ndarray:
    """The turns of the flight the study's stored track carries ((k, 2) s; none without)."""
    track = stored_track(results)
    return np.zeros((0, 2)) if track is None else turn_spans(*track)


def nees_figure(nees_df, title="Run-averaged NEES / 9 (ideal 1) with each model's 95 % chi-square band",
                gaps=None, turns=None, skip_s: float = 0.0) -> Figure:
    """ANEES per epoch, one panel per model (its passes together, the smoothed one dashed),
    each with the two-sided 95 % chi-square band of its own number of runs and the share of
    epochs after ``skip_s`` inside it; ``gaps`` and ``turns`` (k, 2) s shaded."""
    from ..report import labels  # here: the workers drawing the other figures need no pandas

    nees_df = nees_df.assign(_label=labels(nees_df))
    models = list(dict.fromkeys(nees_df["model"]))
    fig, ax = figure_grid(len(models), 1, height=1.9, width=7.0, sharey=True)
    for k, model in enumerate(models):
        a = ax[k, 0]
        shade_spans(a, gaps, turns, label=k == 0)
        c = model_color(model)
        bands = set()
        for name, g in nees_df[nees_df["model"] == model].groupby("_label", sort=False):
            smoothed = "pass" in g and g["pass"].iloc[0] == "smoothed"
            t = g["t_s"].to_numpy(float)
            key = tuple(np.unique(g["n_runs"].to_numpy(int)))
            if key not in bands:
                bands.add(key)
                runs = ", ".join(str(n) for n in key)
                a.fill_between(t, g["lo95"].to_numpy(float), g["hi95"].to_numpy(float),
                               color=c, alpha=0.2, lw=0, step="mid",
                               label=f"95 % band of {runs} run{'s' if key != (1,) else ''}")
            a.semilogy(t, g["anees_nav"].to_numpy(float), lw=0.7, color=c, label=name,
                       ls="--" if smoothed else "-")
            w = t >= skip_s
            v, lo, hi = (g[col].to_numpy(float)[w] for col in ("anees_nav", "lo95", "hi95"))
            ok = np.isfinite(v)
            share = 100.0 * np.mean((v[ok] >= lo[ok]) & (v[ok] <= hi[ok])) if ok.any() else np.nan
            a.text(0.01, 0.95 - 0.14 * (len(bands) > 1 and smoothed),
                   f"{name}: {share:.0f} % of epochs after {skip_s:g} s inside", fontsize=7,
                   transform=a.transAxes, va="top", bbox=dict(fc="w", ec="none", alpha=0.7, pad=1))
        a.axhline(1.0, color="k", lw=0.6)
        if skip_s > 0:
            a.axvline(skip_s, color="0.4", lw=0.6, ls=":", label="scoring starts" if k == 0 else None)
        a.set_ylabel("ANEES")
        a.legend(loc="upper right", fontsize=7, ncol=3)
    ax[0, 0].set_title(title, fontsize=9)
    ax[-1, 0].set_xlabel("time [s]")
    return fig


def _boxes(a, data: list, names: list, seed: int) -> None:
    """Box plots of ``data`` (an array per name) in the names' colours, with every run as a
    dot (jittered sideways by a generator seeded ``seed + j`` for box ``j``)."""
    bp = a.boxplot(data, patch_artist=True, widths=0.6, showfliers=False)
    for j, (patch, d) in enumerate(zip(bp["boxes"], data, strict=True)):
        c = model_color(names[j])
        patch.set_facecolor(c)
        patch.set_alpha(0.35)
        a.plot(j + 1 + np.random.default_rng(seed + j).uniform(-0.18, 0.18, len(d)), d, ".", ms=3, color=c)
    for med in bp["medians"]:
        med.set_color("k")
    a.set_xticks(range(1, len(names) + 1), names)


def distribution_figure(runs, metrics_units: dict, title="Errors over the Monte Carlo runs",
                        reference: str | None = None) -> Figure:
    """Per metric (columns): box plots per model (and pass) with every run as a dot, on a log
    axis (top); with two or more models, the paired per-run difference to ``reference``
    (default m12, else the first) in per cent (bottom, symmetric-log axis, linear within
    +-1 %), where models that agree to a per cent (m12, m15) can be told apart even when
    another model (m6) is several times worse."""
    from ..report import labels

    runs = runs.assign(_label=labels(runs))
    names = list(dict.fromkeys(runs["_label"]))
    ok = runs[~runs["diverged"].astype(bool)]
    ref = reference or ("m12" if "m12" in names else names[0])
    others = [n for n in names if n != ref]
    nrows = 2 if others else 1
    fig, ax = figure_grid(nrows, len(metrics_units), height=2.6,
                          width=2.3 * len(metrics_units), sharex=False)
    for i, (col, ylabel) in enumerate(metrics_units.items()):
        a = ax[0, i]
        data = [ok.loc[ok["_label"] == n, col].to_numpy(float) for n in names]
        _boxes(a, data, names, 0)
        if all(len(d) and np.all(d > 0) for d in data):
            a.set_yscale("log")
        a.set_ylabel(ylabel)
        if not others:
            continue
        b = ax[1, i]
        base = ok[ok["_label"] == ref].set_index("seed")[col]
        rel = []
        for n in others:
            other = ok[ok["_label"] == n].set_index("seed")[col]
            common = base.index.intersection(other.index)
            rel.append(100.0 * (other[common].to_numpy(float) / base[common].to_numpy(float) - 1))
        _boxes(b, rel, others, 10)
        b.axhline(0.0, color=model_color(ref), lw=1.0)
        b.set_yscale("symlog", linthresh=1.0)
        b.set_ylabel(f"paired, relative to {ref} [%]")
    fig.suptitle(title + f" ({ok['seed'].nunique()} runs)", fontsize=10)
    return fig


def model_figures(results: dict, run: int, models, out_dir: Path, per_model: bool = False) -> list[Path]:
    """:func:`model_figure_jobs` drawn here, one after the other; returns the PNG paths."""
    return draw(model_figure_jobs(results, run, models, out_dir, per_model))


def model_figure_jobs(results: dict, run: int, models, out_dir: Path,
                      per_model: bool = False) -> list[Job]:
    """Per-epoch figures of one run (paper Figs. 2-21), as jobs (:func:`draw`): normalised
    innovations with their distribution, residuals, position, velocity and attitude errors
    with +-1 and +-3 sigma envelopes (a column per model), filter sds overlaid and relative
    to m12, the estimates of gyro drift, accelerometer bias and scale factors (body axes)
    with their sigmas against the truth, and for a run without any GNSS update its
    free-inertial closure. Models side by side (``<name>_models``), or one figure per model
    (``<name>_<model>``)."""
    turns = study_turns(results)
    jobs: list[Job] = []
    for group in [[m] for m in models] if per_model else [list(models)]:
        res = {m: results[(m, run)].series for m in group if (m, run) in results}
        if res and all(s.full for s in res.values()):
            jobs += _group_jobs(res, run, Path(out_dir), group[0] if per_model else "models", turns)
    return jobs


def _group_jobs(res: dict, run: int, out_dir: Path, tag: str, turns) -> list[Job]:
    """The jobs of :func:`model_figure_jobs` for the models of ``res`` (model -> its
    :class:`~insim.experiments.results.RunSeries` of run ``run``), as ``<name>_<tag>``."""
    jobs: list[Job] = []

    def add(name, make, *args, **kwargs):
        jobs.append(_job(make, out_dir / f"{name}_{tag}", *args, **kwargs))

    first = next(iter(res.values()))
    t, tg = first.rec_t_s, first.gnss_t_s
    # no GNSS (one gap over the whole run): said once in the titles, the turns kept visible
    gaps = first.gaps if len(tg) else None
    truth_known = all(np.isfinite(s.nav_err).any() for s in res.values())
    note = (("" if len(tg) else ", no GNSS: free-inertial")
            + ("" if truth_known else " - no reference trajectory: no errors against truth"))
    where: dict = dict(gaps=gaps, turns=turns)
    if len(tg):
        add("innovations", normalised_figure, tg, {m: s.innovation / s.innovation_sd for m, s in res.items()},
            f"GNSS innovations normalised by their predicted sd (run {run}){note}", **where)
        add("residuals", normalised_figure, tg, {m: s.residual for m, s in res.items()},
            f"Post-update GNSS residuals (run {run}){note}", ylabel="[cm]", normal=False, scale=100.0,
            **where)
    if truth_known:
        for name, what, err, sd, cols, ylabel, lab, scale in (
                ("position_error", "Position", "nav_err", "sigma", POS, "[m]", NED, 1.0),
                ("velocity_error", "Velocity", "nav_err", "sigma", VEL, "[m/s]", NED, 1.0),
                ("attitude_error", "Attitude", "rph_err", "rph_sigma", slice(0, 3), "[deg]", RPH,
                 1 / units.DEG)):
            add(name, per_model_figure, t, {m: getattr(s, err)[:, cols] for m, s in res.items()}, ylabel,
                f"{what} error against truth, +-1 and +-3 sigma shaded (run {run}{note})",
                sigma={m: getattr(s, sd)[:, cols] for m, s in res.items()}, labels=lab, scale=scale, **where)
        if not len(tg):
            add("closure", closure_figure, t, {m: s.nav_err for m, s in res.items()},
                {m: s.rph_err for m, s in res.items()},
                f"Free-inertial closure: errors against truth (run {run}, no GNSS update)", gaps=gaps)
    add("position_sigma", sigma_figure, t, {m: s.sigma[:, POS] for m, s in res.items()}, "[m]",
        f"Filter sd of position (run {run}{note})", **where)
    add("attitude_sigma", sigma_figure, t, {m: s.rph_sigma for m, s in res.items()}, "[deg]",
        f"Filter sd of attitude (run {run}{note})", labels=RPH, scale=1 / units.DEG, **where)
    for name, (q, ylabel, scale, what) in SENSOR_FIGURES.items():
        have = {m: s for m, s in res.items() if q in s.sensor_estimate}
        if not have:
            continue
        truth = {m: s.sensor_truth[q] for m, s in have.items() if q in s.sensor_truth}
        add(name, per_model_figure, t, {m: s.sensor_estimate[q] for m, s in have.items()}, ylabel,
            f"Estimated {what} with +-1 and +-3 sigma"
            + (" against the truth (black)" if truth else "") + f" (run {run}{note})",
            sigma={m: s.sensor_sd[q] for m, s in have.items() if q in s.sensor_sd},
            truth=truth or None, labels=FRD, scale=scale, sharey=False, estimate=True, **where)
    return jobs


def study_figures(result, out_dir: Path, n_jobs: int | None = None) -> list[Path]:
    """The standard figures of a study into ``out_dir``, from its
    :class:`~insim.experiments.results.StudyResult` (tables and results); returns the PNG
    paths.

    Nothing is recomputed: results stored without a track (by an older version) give no
    flight figure and no turn shading, and runs stored without figure series give no
    per-epoch figures. The figures are drawn by ``n_jobs`` processes (default
    :func:`figure_workers`; :func:`draw`).
    """
    jobs = study_figure_jobs(result, out_dir)
    return draw(jobs, figure_workers(result.spec) if n_jobs is None else n_jobs)


def figure_workers(spec) -> int:
    """How many processes draw a study's figures: its workers (``n_jobs``, capped at the
    cores) with the loky backend, at most :data:`FIGURE_WORKERS`; 1 with another backend."""
    if spec.backend != "loky":
        return 1
    from ..config import workers  # here: a process drawing figures needs no configuration

    n = workers(spec.n_jobs, None)
    cores = os.cpu_count() or 1
    return min(FIGURE_WORKERS, cores if n < 1 else n)   # n_jobs=-1: all cores


def study_figure_jobs(result, out_dir: Path) -> list[Job]:
    """The jobs (:func:`draw`) of :func:`study_figures`: the flight (from run 0's track), the
    run-averaged NEES (when any run has truth), the distributions of the runs' scores (more
    than one run), with a camera the share of each error source, then per figure run its
    per-epoch figures (:func:`model_figure_jobs`; with the smoother those of the smoothed
    pass too, and the passes compared, :func:`passes_figure_jobs`; with a camera
    :func:`ground_image_jobs`)."""
    out_dir = Path(out_dir)
    spec, passes = result.spec, result.passes()
    results, smoothed = passes["forward"], passes.get("smoothed")
    jobs: list[Job] = []
    track = stored_track(results)
    if track is not None:
        jobs.append(_job(trajectory_figure, out_dir / "trajectory", *track, gaps=_first_gaps(results)))
    if len(result.nees) and result.nees["anees_nav"].notna().any():
        jobs.append(_job(nees_figure, out_dir / "nees", result.nees, gaps=_first_gaps(results),
                         turns=study_turns(results), skip_s=float(spec.skip_s)))
    if spec.seeds > 1:
        jobs.append(_job(distribution_figure, out_dir / "distributions", result.runs, DIST_METRICS))
    if "ground_src_position_r_m" in result.runs:
        from .georef import sources_figure

        jobs.append(_job(sources_figure, out_dir / "ground_sources", result.runs))
    for run in range(min(spec.figure_runs, spec.seeds)):
        jobs += model_figure_jobs(results, run, list(spec.models), out_dir)
        if smoothed is not None:
            jobs += model_figure_jobs(smoothed, run, list(spec.models), out_dir / "smoothed")
            jobs += passes_figure_jobs(results, smoothed, run, list(spec.models), out_dir)
        jobs += ground_image_jobs(spec, results, smoothed, run, out_dir)
    return jobs


def ground_image_jobs(spec, results: dict, smoothed: dict | None, run: int, out_dir: Path) -> list[Job]:
    """With a camera: the ground error over the image of the figure run ``run``, every model
    and pass side by side (``ground_image``; :func:`.georef.ground_image_figure`)."""
    from ..report import label
    from .georef import ground_image_figure

    if spec.camera is None:
        return []
    series = {}
    for pass_, res in (("forward", results), ("smoothed", smoothed or {})):
        for m in spec.models:
            r = res.get((m, run))
            if r is not None and r.series.photo_grid_err is not None and len(r.series.photo_grid_err):
                series[label(m, pass_)] = r.series
    if not series:
        return []
    first = next(iter(series.values()))
    errors = {name: np.asarray(s.photo_grid_err, float) for name, s in series.items()}
    title = (f"Mono-plotting ground error over the image (run {run}, {len(first.photo_grid_err)} exposures): "
             "mean vector (arrows, image axes) and RMS (colour)")
    camera = spec.camera.camera
    return [_job(ground_image_figure, Path(out_dir) / "ground_image", errors,
                 np.asarray(first.photo_pixels, float), camera.width_px, camera.height_px, title)]


def _first_gaps(results: dict):
    """The GNSS gaps of the first stored run (every run of a study has the same), or None."""
    first = min(results, key=lambda k: k[1], default=None)
    return None if first is None else results[first].series.gaps


def _job(make, path: Path, *args, **kwargs) -> Job:
    """The job that draws ``make(*args, **kwargs)`` and saves it as ``path`` (:func:`_saved`)."""
    return partial(_saved, partial(make, *args, **kwargs), path)


def _saved(make, path: Path) -> list[Path]:
    """Draw ``make()``, save it as ``path`` (PNG and PDF), return ``[path.png]``."""
    with collector_paused():
        save(make(), path)
    return [Path(path).with_suffix(".png")]


def draw(jobs: list[Job], n_jobs: int = 1) -> list[Path]:
    """Run figure jobs, in ``n_jobs`` processes (joblib's loky backend, whose workers a
    study's runs leave warm) when more than one, at most one per job; the written PNG paths
    in the jobs' order. Each job carries only the arrays of its own figure, so handing it
    over is cheap; the figures are the same however they are drawn (the rendering is
    deterministic)."""
    if n_jobs <= 1 or len(jobs) < 2:
        return [p for job in jobs for p in job()]
    from joblib import Parallel, delayed

    out = Parallel(n_jobs=min(n_jobs, len(jobs)), backend="loky")(delayed(job)() for job in jobs)
    return [p for paths in out for p in paths]


def passes_figure(forward, smoothed, model: str, run: int, color: str | None = None,
                  turns=None) -> Figure:
    """Forward against smoothed for one model and run: the errors against truth (position and
    velocity as 3-D norms, roll, pitch, heading), each over its +-1 sigma band (shaded; the
    norm's band is the RSS of the three sigmas) with the share of samples inside +-3 sigma,
    GNSS gaps and ``turns`` shaded. ``color``: the forward pass's (default the model's)."""
    from ..report import label

    t = forward.rec_t_s

    def panels(s) -> list:
        """(error, sd) of pass ``s`` per panel: the 3-D norms (m, m/s), then the angles (deg)."""
        norm, deg = np.linalg.norm, 1 / units.DEG
        return ([(norm(s.nav_err[:, c], axis=1), norm(s.sigma[:, c], axis=1)) for c in (POS, VEL)]
                + [(s.rph_err[:, i] * deg, s.rph_sigma[:, i] * deg) for i in range(3)])

    ylabels = ["position [m]", "velocity [m/s]"] + [f"{name} [deg]" for name in RPH]
    passes = (("forward", panels(forward), color or model_color(model)), ("smoothed", panels(smoothed), "k"))
    fig, ax = figure_grid(len(ylabels), 1, height=1.7)
    for k, ylabel in enumerate(ylabels):
        a = ax[k, 0]
        shade_spans(a, forward.gaps, turns, label=k == 0)
        is_norm = k < 2
        for pass_, values, c in passes:
            e, sd = values[k]
            fill_band(a, *thin_band(t, 0 * sd if is_norm else -sd, sd), color=c, alpha=0.15)
            share = "" if is_norm else f", {inside(e, sd):.0f} % in 3 sigma"
            a.plot(*thin(t, e), lw=0.6, color=c,
                   label=f"{label(model, pass_)} (error, +-1 sigma{share})")
        a.set_ylabel(ylabel)
        a.legend(loc="upper right", fontsize=6, ncol=3)
    ax[-1, 0].set_xlabel("time [s]")
    ax[0, 0].set_title(f"{model}: forward against smoothed (run {run})")
    return fig


def passes_figure_jobs(forward: dict, smoothed: dict, run: int, models, out_dir: Path) -> list[Job]:
    """The jobs (:func:`draw`) of :func:`passes_figure` of each model's run ``run`` (those
    stored with figure series and a truth), as ``passes_<model>``."""
    turns = study_turns(forward)
    jobs: list[Job] = []
    for m in models:
        fw, sm = forward.get((m, run)), smoothed.get((m, run))
        if fw is None or sm is None or not fw.series.full or not np.isfinite(fw.series.nav_err).any():
            continue
        jobs.append(_job(passes_figure, Path(out_dir) / f"passes_{m}", fw.series, sm.series, m, run,
                         turns=turns))
    return jobs
