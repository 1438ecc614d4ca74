"""The tables of a study from its results (:func:`study_result`) and its solution files
(:func:`write_solutions`).

Each run has a verdict (:func:`insim.analysis.consistency.consistency_verdict`): ``status`` ok,
inconsistent (a chi-square consistency test failed) or diverged (a divergence test of the
filter tripped), with the ``reason``. Diverged runs stay out of every mean; inconsistent ones
are kept (``StudySpec.exclude_inconsistent`` leaves them out), counted and reported loudly on
the console.

Tables (the README's output contract, intervals from :mod:`insim.analysis.statistics`):
``runs.csv``; ``summary.csv``, counts and per metric the mean over the runs kept with its BCa
bootstrap 95 % interval ``<metric>_ci95_lo/_hi`` (``scipy.stats.bootstrap`` with a fixed seed,
so a rerun's tables are byte-identical; bounds within the range of the run values, so an RMS
interval never goes negative); ``compare.csv``, paired differences by run: mean, Student-t
interval, two-sided paired t-test p-value and the Wilcoxon signed-rank p-value beside them;
``nees.csv``, run-averaged NEES/9 and NIS/3 per epoch with their chi-square bands.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from ..analysis import consistency
from ..analysis.statistics import mean_interval, paired_difference
from ..formats.solutions import write_solution
from ..navigation.error_state import N_NAV, QUANTITIES
from .results import GAP_COLUMNS, PASSES, RunResult, RunSeries, StudyResult, by_pass, kept
from .storage import write_csv
from .study import StudySpec

RUN_COLUMNS = ["model", "pass", "seed", "pos_rms_m", "pos_max_m", "vel_rms_mps", "roll_rms_deg",
               "pitch_rms_deg", "heading_rms_deg", "nees_nav", "diverged"]
EXTRA_COLUMNS = ["nis", "nis_vel", "nees_full", "pos_sd_m", "vel_sd_mps", "roll_sd_deg", "pitch_sd_deg",
                 "heading_sd_deg", "innov_rms_m", "resid_rms_m", "n_states", "base_seed"]
OUTAGE_COLUMNS = ["gnss_epochs", "outage_s", "aided_pos_rms_m", "outage_pos_rms_m",
                  "outage_pos_max_m", "outage_pos_end_m", "outage_vel_max_mps",
                  "outage_heading_max_deg"]
"""GNSS coverage and outage columns of ``runs.csv`` (:func:`insim.analysis.metrics.run_metrics`)."""
STATUS_COLUMNS = ["status", "reason"]
"""The last columns of ``runs.csv``: the run's verdict, ok | inconsistent | diverged, and why
(:func:`insim.analysis.consistency.consistency_verdict`)."""
NON_METRICS = {"model", "pass", "seed", "diverged", "n_states", "base_seed", *STATUS_COLUMNS}


def runs_table(results: dict, model_order, smoothed: bool = False) -> pd.DataFrame:
    """One row per (model, pass, run), sorted by model (in ``model_order``), pass, run."""
    rows = [{"pass": "forward", **r.row} for passes in by_pass(results, smoothed).values()
            for r in passes.values()]
    df = pd.DataFrame(rows)
    df["model"] = pd.Categorical(df["model"], categories=list(model_order), ordered=True)
    df["pass"] = pd.Categorical(df["pass"], categories=list(PASSES), ordered=True)
    df = df.sort_values(["model", "pass", "seed"]).reset_index(drop=True)
    df["model"] = df["model"].astype(str)
    df["pass"] = df["pass"].astype(str)
    first = RUN_COLUMNS + [c for c in EXTRA_COLUMNS + OUTAGE_COLUMNS if c in df]
    last = [c for c in STATUS_COLUMNS if c in df]
    return df[first + [c for c in df.columns if c not in first + last] + last]


def metric_columns(runs: pd.DataFrame) -> list[str]:
    return [c for c in runs.columns if c not in NON_METRICS]


def run_status(runs: pd.DataFrame) -> pd.Series:
    """Each run's status, ok | inconsistent | diverged (from ``diverged`` alone for tables
    without a ``status`` column)."""
    diverged = runs["diverged"].astype(bool)
    if "status" not in runs:
        return pd.Series(np.where(diverged, "diverged", "ok"), index=runs.index)
    return runs["status"].where(~diverged, "diverged").astype(str)


def _kept(runs: pd.DataFrame, exclude_inconsistent: bool) -> pd.Series:
    """Which runs count in the means (as :func:`insim.experiments.results.kept`)."""
    return run_status(runs).isin(["ok"] if exclude_inconsistent else ["ok", "inconsistent"])


def _with_pass(runs: pd.DataFrame) -> pd.DataFrame:
    """``runs`` with a ``pass`` column (forward, for tables written before passes)."""
    return runs if "pass" in runs else runs.assign(**{"pass": "forward"})


def summary_table(runs: pd.DataFrame, exclude_inconsistent: bool = False) -> pd.DataFrame:
    """Per model and pass: counts ``n_runs, n_diverged, n_inconsistent, n_ok``, then per
    metric the mean and BCa bootstrap 95 % interval over the runs kept (never the diverged
    ones; the inconsistent ones unless ``exclude_inconsistent``)."""
    out = []
    runs = _with_pass(runs)
    status = run_status(runs)
    kept = _kept(runs, exclude_inconsistent)
    for (name, pass_), g in runs.groupby(["model", "pass"], sort=False):
        counts = status[g.index].value_counts()
        row = {"model": name, "pass": pass_, "n_runs": len(g),
               **{f"n_{k}": int(counts.get(k, 0)) for k in ("diverged", "inconsistent", "ok")}}
        ok = g[kept[g.index]]
        for c in metric_columns(runs):
            row[f"{c}_mean"], row[f"{c}_ci95_lo"], row[f"{c}_ci95_hi"] = mean_interval(ok[c].to_numpy(float))
        out.append(row)
    return pd.DataFrame(out)


COMPARE_COLUMNS = ["model_a", "pass_a", "model_b", "pass_b", "metric", "mean_diff", "ci95_lo",
                   "ci95_hi", "p_value", "n_pairs", "rel_diff", "p_wilcoxon"]


def compared_pairs(pairs, passes, models) -> list[tuple[str, str, str, str]]:
    """``(model_a, pass_a, model_b, pass_b)`` of compare.csv: each configured model pair
    within each pass, then, with the smoothed pass, each model smoothed against forward."""
    out = [(a, p, b, p) for p in passes for a, b in pairs]
    if "smoothed" in passes:
        out += [(m, "smoothed", m, "forward") for m in models]
    return out


def compare_table(runs: pd.DataFrame, pairs, exclude_inconsistent: bool = False) -> pd.DataFrame:
    """Paired differences a - b per run: mean, Student-t interval, paired t-test and Wilcoxon
    p, over the runs kept in both (as in :func:`summary_table`). Differences can be negative
    and are close to normal, so the t interval is the right one here. ``pairs`` are model
    pairs, compared in every pass of ``runs``, and each model's smoothed pass is compared
    with its forward pass (:func:`compared_pairs`)."""
    out = []
    runs = _with_pass(runs)
    kept = _kept(runs, exclude_inconsistent)
    passes = [p for p in PASSES if (runs["pass"] == p).any()]

    def side(model: str, pass_: str) -> tuple[pd.DataFrame, pd.Series]:
        """The rows of one model's pass by seed, and which are kept."""
        rows = (runs.model == model) & (runs["pass"] == pass_)
        by_seed = runs[rows].set_index("seed")
        return by_seed, kept[rows].set_axis(by_seed.index)

    for a, pa, b, pb in compared_pairs(pairs, passes, runs["model"].unique()):
        (A, kA), (B, kB) = side(a, pa), side(b, pb)
        both = A.index.intersection(B.index)
        ok = both[(kA.loc[both] & kB.loc[both]).to_numpy()]
        for c in metric_columns(runs):
            d = paired_difference((A.loc[ok, c] - B.loc[ok, c]).to_numpy(float))
            with warnings.catch_warnings():  # a metric without finite values (no truth)
                warnings.simplefilter("ignore", RuntimeWarning)
                base = float(np.nanmean(B.loc[ok, c])) if len(ok) else np.nan
            out.append({"model_a": a, "pass_a": pa, "model_b": b, "pass_b": pb, "metric": c, **d,
                        "rel_diff": d["mean_diff"] / base if base else np.nan})
    return pd.DataFrame(out, columns=COMPARE_COLUMNS)[COMPARE_COLUMNS]


def nees_table(results: dict, spec: StudySpec) -> pd.DataFrame:
    """Per model, pass and epoch record: the run-averaged NEES / 9 and NIS / 3 over the runs
    kept, with their two-sided 95 % chi-square bands for that many runs."""
    frames = []
    for pass_, passes in by_pass(results, spec.smoother).items():
        for name in spec.models:
            frame = _nees_frame(passes, spec, name)
            if frame is not None:
                frame.insert(1, "pass", pass_)
                frames.append(frame)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(
        columns=["model", "pass", "t_s", "anees_nav", "lo95", "hi95"])


def _nees_frame(results: dict, spec: StudySpec, name: str) -> pd.DataFrame | None:
    """One model's and pass's rows of :func:`nees_table` (None: no run kept)."""
    ok = [results[(name, r)].series for r in range(spec.seeds)
          if kept(results[(name, r)].row, spec.exclude_inconsistent)]
    if not ok:
        return None
    n = len(ok)
    lo, hi = consistency.chi2_band(n, N_NAV)
    nis_lo, nis_hi = consistency.chi2_band(n, 3)
    with warnings.catch_warnings():  # NaN at an epoch without NEES (no truth) or NIS (a GNSS gap)
        warnings.simplefilter("ignore", RuntimeWarning)
        anees = np.nanmean(np.array([s.nees_nav for s in ok]), axis=0)
        anis = np.nanmean(np.array([s.nis_epoch for s in ok]), axis=0)
    return pd.DataFrame({"model": name, "t_s": ok[0].t_s, "anees_nav": anees, "lo95": lo, "hi95": hi,
                         "n_runs": n, "anis": anis, "nis_lo95": nis_lo, "nis_hi95": nis_hi})


def _per_run_table(results: dict, model_order, smoothed: bool, frame, counter: str,
                   empty: list[str]) -> pd.DataFrame:
    """The rows ``frame(series)`` of every stored run (None: it has none), each numbered in
    its run (column ``counter``) after the key columns ``model, pass, seed``; by model (in
    ``model_order``), pass, then seed, the order of the per-run tables. Empty, with the
    columns ``empty``, when no run has any."""
    frames = []
    for name in model_order:
        for pass_, res_of in by_pass(results, smoothed).items():
            for r in sorted(r for m, r in res_of if m == name):
                if (df := frame(res_of[(name, r)].series)) is not None:
                    df.insert(0, counter, np.arange(len(df)))
                    for at, (key, value) in enumerate([("model", name), ("pass", pass_), ("seed", r)]):
                        df.insert(at, key, value)
                    frames.append(df)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=empty)


def outages_table(results: dict, model_order, smoothed: bool = False) -> pd.DataFrame:
    """One row per (model, pass, run, GNSS gap): ``model``, ``pass``, ``seed``, ``outage``
    (its number in the run) and :data:`GAP_COLUMNS` (times from the start, s; errors at the
    gap's last record and its worst inside it). Empty, with these columns, when no run had a
    gap."""
    return _per_run_table(
        results, model_order, smoothed,
        lambda s: pd.DataFrame(s.outages, columns=GAP_COLUMNS) if len(s.outages) else None,
        "outage", ["model", "pass", "seed", "outage", *GAP_COLUMNS])


PHOTO_KEYS = ["model", "pass", "seed", "photo", "strip", "time_s"]
"""The first columns of ``photos.csv``; then :data:`insim.analysis.georef.scoring.PHOTO_COLUMNS`."""


def photos_table(results: dict, model_order, smoothed: bool = False) -> pd.DataFrame:
    """One row per (model, pass, run, exposure) of a camera study: ``model, pass, seed,
    photo`` (its number in the run), ``strip``, ``time_s`` (recorded time from the start),
    then the EO errors, their predicted sds and the ground errors of the image
    (:data:`insim.analysis.georef.scoring.PHOTO_COLUMNS`)."""
    from ..analysis.georef.scoring import PHOTO_COLUMNS

    def frame(s: RunSeries) -> pd.DataFrame | None:
        if not s.has_photos:
            return None
        df = pd.DataFrame(np.asarray(s.photos, float), columns=list(PHOTO_COLUMNS))
        df.insert(0, "time_s", np.asarray(s.photo_t_s, float))
        df.insert(0, "strip", np.asarray(s.photo_strip, np.int64))
        return df

    return _per_run_table(results, model_order, smoothed, frame, "photo", [*PHOTO_KEYS, *PHOTO_COLUMNS])


def study_result(spec: StudySpec, results: dict[tuple[str, int], RunResult],
                 out_dir: Path | None = None) -> StudyResult:
    """The tables of a study from its results (:class:`~insim.experiments.results.StudyResult`),
    written as CSV files into ``out_dir`` when given (``photos.csv`` with a camera)."""
    runs = runs_table(results, spec.models, spec.smoother)
    ex = spec.exclude_inconsistent
    photos = photos_table(results, spec.models, spec.smoother) if spec.camera is not None else None
    result = StudyResult(spec, runs, summary_table(runs, ex), compare_table(runs, spec.compare, ex),
                         nees_table(results, spec), outages_table(results, spec.models, spec.smoother),
                         results, out_dir, photos)
    if out_dir is not None:
        for name, df in result.tables().items():
            write = write_photos if name == "photos" else write_csv
            write(df, Path(out_dir) / f"{name}.csv")
    return result


def write_photos(df: pd.DataFrame, path: Path) -> None:
    """``photos.csv`` (atomically): its key columns as they are, the stored float32 values to
    7 significant digits (what they hold). One format string per row: a camera study's table
    has tens of thousands of rows, and pandas' writer took 0.5-1 s of the command for them."""
    from ..base.files import atomic_write

    n_float = df.shape[1] - len(PHOTO_KEYS) + 1             # time_s and the photo columns
    fmt = "%s,%s,%d,%d,%d," + ",".join(["%.10g"] + ["%.7g"] * (n_float - 1))
    rows = df.itertuples(index=False, name=None)
    text = ",".join(df.columns) + "\n" + "".join(fmt % r + "\n" for r in rows)
    text = text.replace(",nan\n", ",\n").replace(",nan,", ",,").replace(",nan,", ",,")  # empty, as pandas
    atomic_write(Path(path), lambda tmp: Path(tmp).write_text(text))


def write_solutions(result: StudyResult, out_dir: Path) -> list[Path]:
    """Write, for each pass of every result that carries the solution (the figure runs; a
    replay's one run), ``solutions/<model>_<pass>_<run>.nav`` and ``.csv``
    (:func:`insim.formats.solutions.write_solution`), with ``solutions.format=sbet`` also
    ``.out`` (an Applanix SBET of the same records, :func:`insim.formats.sbet.write_sbet`), and
    with a camera ``eo/<model>_<pass>_<run>.csv`` and ``_geo.txt`` (:func:`write_eo`). A replay
    writes every record (``metrics.rate_hz``), a simulated study its epoch records (the GNSS
    epochs, 1 Hz inside gaps: small files for a long study); times are the run's own (a log's
    GPS seconds), diverged records left out. Returns the paths written."""
    written: list[Path] = []
    for pass_, passes in result.passes().items():
        for (model, run), res in sorted(passes.items(), key=lambda kv: (kv[0][1], kv[0][0])):
            stem = f"{model}_{pass_}_{run:05d}"
            written += _write_solution(result.spec, res.series, Path(out_dir) / "solutions" / stem)
            written += write_eo(res.series, Path(out_dir) / "eo" / stem)
    return written


EO_COLUMNS = ["photo", "time_s", "easting_m", "northing_m", "height_m", "omega_deg", "phi_deg", "kappa_deg",
              "yaw_deg", "pitch_deg", "roll_deg", "sd_easting_m", "sd_northing_m", "sd_height_m",
              "sd_omega_deg", "sd_phi_deg", "sd_kappa_deg", "crs"]
"""Columns of ``eo/<model>_<pass>_<run>.csv``."""


def write_eo(s: RunSeries, stem: Path) -> list[Path]:
    """The exterior orientations of a figure run's exposures (none without them): ``<stem>.csv``
    (:data:`EO_COLUMNS`: the image ``photo_<k>.jpg``, its recorded time from the start, the
    perspective centre's easting, northing and ellipsoidal height in the map grid, omega, phi,
    kappa, the camera's yaw, pitch, roll, the predicted sds, the grid as ``EPSG:<code>``) and
    ``<stem>_geo.txt``, OpenDroneMap's image geolocation file: the grid (``EPSG:<code>``), then
    per image ``name x y z yaw pitch roll horizontal_accuracy vertical_accuracy`` (degrees,
    metres). ODM's documentation names these angles yaw, pitch, roll since 2023 (omega, phi,
    kappa before) and its reader (``opendm/geo.py``) turns them into omega, phi, kappa with
    Baeumker's matrix for a camera whose image top points forward: they are the yaw (heading),
    pitch and roll of the camera's forward-right-down axes in the local level, which the CSV
    gives beside omega, phi, kappa. The accuracies are the predicted sds, horizontal the larger
    of easting's and northing's."""
    if s.photo_eo is None or not len(s.photo_eo):
        return []
    from ..analysis.georef.scoring import PHOTO_COLUMNS

    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    sd = np.asarray(s.photos, float)[:, [PHOTO_COLUMNS.index(c) for c in (
        "sd_e_m", "sd_n_m", "sd_h_m", "sd_omega_deg", "sd_phi_deg", "sd_kappa_deg")]]
    eo = np.asarray(s.photo_eo, float)
    crs = f"EPSG:{int(s.photo_epsg)}"
    rows, geo = [], [crs]
    for k in np.flatnonzero(np.all(np.isfinite(eo), axis=1)):
        name = f"photo_{k:05d}.jpg"
        angles = np.degrees(eo[k, 3:])      # omega, phi, kappa, yaw, pitch, roll
        rows.append(",".join([name, f"{float(s.photo_t_s[k]):.6f}", *(f"{v:.4f}" for v in eo[k, :3]),
                              *(f"{v:.8f}" for v in angles), *(f"{v:.6g}" for v in sd[k]), crs]))
        geo.append(" ".join([name, *(f"{v:.4f}" for v in eo[k, :3]), *(f"{v:.8f}" for v in angles[3:]),
                             f"{max(sd[k, 0], sd[k, 1]):.4f}", f"{sd[k, 2]:.4f}"]))
    csv, txt = stem.with_suffix(".csv"), stem.parent / f"{stem.name}_geo.txt"
    csv.write_text(",".join(EO_COLUMNS) + "\n" + "".join(r + "\n" for r in rows))
    txt.write_text("".join(line + "\n" for line in geo))
    return [csv, txt]


def _write_solution(spec: StudySpec, s: RunSeries, stem: Path) -> list[Path]:
    """One result's solution files (none if it does not carry the solution)."""
    if not s.full:
        return []
    keep = np.isfinite(s.sol_lla[:, 0])
    if spec.replay is None:
        keep &= s.rec_epoch.astype(bool)
    sensors = {q: (s.sensor_estimate[q][keep], s.sensor_sd[q][keep]) for q in QUANTITIES
               if q in s.sensor_estimate}
    time = s.rec_t_s[keep] + float(s.t0_s)
    lla, vel, rph = s.sol_lla[keep], s.sol_vel_n[keep], s.sol_rph[keep]
    written = list(write_solution(stem, time, lla, vel, rph, s.sigma[keep][:, :3], s.sigma[keep][:, 3:6],
                                  s.rph_sigma[keep], sensors))
    if spec.solutions_format == "sbet" and keep.any():
        from ..formats.sbet import write_sbet

        sbet = stem.with_suffix(".out")
        write_sbet(sbet, time, lla, vel, rph)
        written.append(sbet)
    return written
