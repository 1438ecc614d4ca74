"""Monte Carlo execution: seeds x models, parallel, resumable, with tidy result tables.

One task is one run index r: it realises the scenario once (``SeedSequence(seed,
spawn_key=(r,))``) and runs every requested model on the same measurements. Tasks go through
joblib with the configured backend (``loky`` processes, ``threading``, or ``dask`` via
``joblib.parallel_config(backend="dask")``; without an address a local cluster is started).
Results travel back to the main process, which writes each (model, run) atomically as
``runs/<model>_run<r>.npz`` (temporary file, then ``os.replace``). A rerun into the same
directory reuses every stored result whose fingerprint matches and computes only what is
missing, so an interrupted study resumes and the tables come out identical.

Tables (the contract of DESIGN.md): ``runs.csv``, ``summary.csv`` (mean and Student-t 95 %
interval over non-diverged runs), ``compare.csv`` (paired differences by run: mean, t
interval, two-sided paired t-test p-value, and the Wilcoxon signed-rank p-value beside it)
and ``nees.csv`` (run-averaged NEES/9 and NIS/3 per epoch with their chi-square bands).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from ..analysis import metrics
from ..navigation import ekf as nav_filter
from ..simulation import scenario
from .study import StudySpec, fingerprint

RUN_COLUMNS = ["model", "seed", "pos_rms_m", "pos_max_m", "vel_rms_mps", "roll_rms_deg",
               "pitch_rms_deg", "heading_rms_deg", "nees_nav", "diverged"]
EXTRA_COLUMNS = ["nis", "nees_full", "pos_sd_m", "vel_sd_mps", "roll_sd_deg", "pitch_sd_deg",
                 "heading_sd_deg", "innov_rms_m", "resid_rms_m", "n_states", "base_seed"]
NON_METRICS = {"model", "seed", "diverged", "n_states", "base_seed"}


# --- one task -------------------------------------------------------------------------------
def _series(sol, sc, row_series, full: bool) -> dict:
    out = {"t_s": row_series["t_s"], "nees_nav": row_series["nees_nav"],
           "gnss_t_s": sol.gnss_time - sc.time[0], "nis": row_series["nis"]}
    if not full:
        return out
    err = row_series["err"]
    out.update(
        nav_err=err.nav, rph_err=err.rph, sigma=sol.sigma, rph_sigma=metrics.euler_sigma(sol),
        innovation=sol.innovation, innovation_sd=np.sqrt(np.einsum("kii->ki", sol.S)),
        residual=sol.residual)
    idx = sol.record_index
    for q in ("gyro_bias", "accel_bias", "gyro_scale", "accel_scale", "lever_arm"):
        if sol.model.has(q):
            out[f"est_{q}"] = sol.estimate(q)
            out[f"sd_{q}"] = np.sqrt(sum(np.einsum("kii->ki", sol.P[:, s, s])
                                         for s in _all_slices(sol.model, q)))
            if sc.reference.imu_errors is None:
                continue
            e = sc.reference.imu_errors.gyro if q.startswith("gyro") else sc.reference.imu_errors.accel
            if q == "lever_arm":
                out[f"true_{q}"] = np.broadcast_to(sc.reference.lever_arm_b, out[f"est_{q}"].shape)
            elif q.endswith("scale"):
                out[f"true_{q}"] = np.broadcast_to(e.scale, out[f"est_{q}"].shape)
            else:
                k = np.maximum(idx - 1, 0)
                out[f"true_{q}"] = e.bias_const + e.bias_rw[k] + e.bias_gm[k]
    return out


def _all_slices(model, quantity):
    return [slice(o, o + 3) for b, o in zip(model.blocks, model.offsets, strict=True)
            if b.quantity == quantity]


def run_task(spec: StudySpec, run: int, models: list[str], full: bool) -> dict:
    """Realise run ``run`` (or load the replayed log) and run the given models on it;
    returns {model: result}."""
    if spec.replay is not None:
        from ..simulation.replay import replay_scenario

        sc = replay_scenario(spec.replay)
    else:
        sc = scenario.build(spec.scenario, spec.seed, run)
    out = {}
    for name in models:
        model = spec.models[name]
        sol = nav_filter.run(model, sc.measurements, cov_every=spec.cov_every)
        row, ser = metrics.run_metrics(sol, sc, spec.skip_s)
        row.update(model=name, seed=run, n_states=model.n_states, base_seed=spec.seed)
        out[name] = {"row": row, "series": _series(sol, sc, ser, full)}
    return out


# --- storage ---------------------------------------------------------------------------------
def run_path(out_dir: Path, model: str, run: int) -> Path:
    return Path(out_dir) / "runs" / f"{model}_run{run:05d}.npz"


def _atomic(path: Path, write):
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def save_result(path: Path, result: dict, fp: str) -> None:
    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, _row=json.dumps(result["row"]), _fingerprint=fp,
                     **{k: np.asarray(v) for k, v in result["series"].items()})
    _atomic(path, write)


def load_result(path: Path) -> dict | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {"row": json.loads(str(z["_row"])), "fingerprint": str(z["_fingerprint"]),
                    "series": {k: z[k] for k in z.files if not k.startswith("_")}}
    except (OSError, ValueError, KeyError):
        return None  # unreadable (e.g. foreign file): recompute


def stored_fingerprint(path: Path) -> str | None:
    """The fingerprint of a stored result, reading nothing else (None if unreadable)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return str(z["_fingerprint"])
    except (OSError, ValueError, KeyError):
        return None


def write_csv(df: pd.DataFrame, path: Path) -> None:
    _atomic(Path(path), lambda tmp: df.to_csv(tmp, index=False, float_format="%.10g"))


# --- execution -------------------------------------------------------------------------------
@contextlib.contextmanager
def _backend(spec: StudySpec):
    import joblib

    if spec.backend != "dask":
        yield spec.backend
        return
    from dask.distributed import Client, LocalCluster

    if spec.dask_address:
        client = Client(spec.dask_address)
        cluster = None
    else:
        n = os.cpu_count() if spec.n_jobs == -1 else spec.n_jobs
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, dashboard_address=None)
        client = Client(cluster)
    try:
        with joblib.parallel_config(backend="dask"):
            yield "dask"
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def missing(spec: StudySpec, out_dir: Path) -> dict[int, list[str]]:
    """Runs still to compute: {run: [models]} (stored results with a foreign fingerprint or
    unreadable files count as missing)."""
    todo: dict[int, list[str]] = {}
    fps = {m: fingerprint(spec, m) for m in spec.models}
    for run in range(spec.seeds):
        for name in spec.models:
            p = run_path(out_dir, name, run)
            if not (p.exists() and stored_fingerprint(p) == fps[name]):
                todo.setdefault(run, []).append(name)
    return todo


def execute(spec: StudySpec, out_dir: Path) -> int:
    """Compute every missing (model, run) of a study into ``out_dir/runs``; returns how many
    tasks ran."""
    from joblib import Parallel, delayed
    from tqdm.auto import tqdm

    todo = missing(spec, out_dir)
    if not todo:
        return 0
    fps = {m: fingerprint(spec, m) for m in spec.models}
    tasks = [(run, models) for run, models in sorted(todo.items())]
    with _backend(spec) as backend:
        n_jobs = 1 if len(tasks) == 1 else spec.n_jobs
        par = Parallel(n_jobs=n_jobs, backend=None if backend == "dask" else backend,
                       return_as="generator")
        gen = par(delayed(run_task)(spec, run, models, run < spec.figure_runs)
                  for run, models in tasks)
        bar = tqdm(total=len(tasks), desc=f"{spec.name}: runs", unit="run",
                   disable=not spec.progress or None, leave=False)
        try:
            for (run, _), result in zip(tasks, gen, strict=True):
                for name, res in result.items():
                    save_result(run_path(out_dir, name, run), res, fps[name])
                bar.update(1)
        finally:
            bar.close()
    return len(tasks)


# --- tables ----------------------------------------------------------------------------------
def load_all(spec: StudySpec, out_dir: Path) -> dict[tuple[str, int], dict]:
    out = {}
    for name in spec.models:
        for run in range(spec.seeds):
            r = load_result(run_path(out_dir, name, run))
            if r is None:
                raise RuntimeError(f"missing result {run_path(out_dir, name, run)}")
            out[(name, run)] = r
    return out


def runs_table(results: dict, model_order) -> pd.DataFrame:
    rows = [r["row"] for r in results.values()]
    df = pd.DataFrame(rows)
    df["model"] = pd.Categorical(df["model"], categories=list(model_order), ordered=True)
    df = df.sort_values(["model", "seed"]).reset_index(drop=True)
    df["model"] = df["model"].astype(str)
    cols = RUN_COLUMNS + [c for c in EXTRA_COLUMNS if c in df] + \
        [c for c in df.columns if c not in RUN_COLUMNS + EXTRA_COLUMNS]
    return df[cols]


def _mean_ci(x: np.ndarray):
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return np.nan, np.nan, np.nan
    m = float(np.mean(x))
    if len(x) < 2:
        return m, np.nan, np.nan
    h = stats.t.ppf(0.975, len(x) - 1) * np.std(x, ddof=1) / np.sqrt(len(x))
    return m, m - h, m + h


def metric_columns(runs: pd.DataFrame) -> list[str]:
    return [c for c in runs.columns if c not in NON_METRICS]


def summary_table(runs: pd.DataFrame) -> pd.DataFrame:
    out = []
    for name, g in runs.groupby("model", sort=False):
        ok = g[~g["diverged"].astype(bool)]
        row = {"model": name, "n_runs": len(g), "n_diverged": int(g["diverged"].astype(bool).sum())}
        for c in metric_columns(runs):
            row[f"{c}_mean"], row[f"{c}_ci95_lo"], row[f"{c}_ci95_hi"] = _mean_ci(ok[c].to_numpy(float))
        out.append(row)
    return pd.DataFrame(out)


def compare_table(runs: pd.DataFrame, pairs) -> pd.DataFrame:
    """Paired differences a - b per run: mean, t interval, paired t-test and Wilcoxon p."""
    out = []
    for a, b in pairs:
        A = runs[runs.model == a].set_index("seed")
        B = runs[runs.model == b].set_index("seed")
        both = A.index.intersection(B.index)
        ok = both[~(A.loc[both, "diverged"].astype(bool) | B.loc[both, "diverged"].astype(bool))]
        for c in metric_columns(runs):
            d = (A.loc[ok, c] - B.loc[ok, c]).to_numpy(float)
            d = d[np.isfinite(d)]
            mean, lo, hi = _mean_ci(d)
            p = p_w = np.nan
            if len(d) >= 2 and np.any(d != 0):
                p = float(stats.ttest_1samp(d, 0.0).pvalue)
                p_w = float(stats.wilcoxon(d).pvalue) if len(d) >= 6 else np.nan
            base = float(np.nanmean(B.loc[ok, c])) if len(ok) else np.nan
            out.append({"model_a": a, "model_b": b, "metric": c, "mean_diff": mean,
                        "ci95_lo": lo, "ci95_hi": hi, "p_value": p, "n_pairs": len(d),
                        "rel_diff": mean / base if base else np.nan, "p_wilcoxon": p_w})
    return pd.DataFrame(out, columns=["model_a", "model_b", "metric", "mean_diff", "ci95_lo",
                                      "ci95_hi", "p_value", "n_pairs", "rel_diff", "p_wilcoxon"])


def nees_table(results: dict, spec: StudySpec) -> pd.DataFrame:
    frames = []
    for name in spec.models:
        ok = [results[(name, r)] for r in range(spec.seeds)
              if not results[(name, r)]["row"]["diverged"]]
        if not ok:
            continue
        t = ok[0]["series"]["t_s"]
        ne = np.array([r["series"]["nees_nav"] for r in ok])
        n = len(ok)
        lo, hi = metrics.chi2_band(n, 9)
        df = pd.DataFrame({"model": name, "t_s": t, "anees_nav": np.nanmean(ne, axis=0),
                           "lo95": lo, "hi95": hi, "n_runs": n})
        nis = np.array([r["series"]["nis"] for r in ok])
        if nis.shape[1] == len(t):
            nlo, nhi = metrics.chi2_band(n, 3)
            df["anis"] = np.nanmean(nis, axis=0)
            df["nis_lo95"], df["nis_hi95"] = nlo, nhi
        frames.append(df)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(
        columns=["model", "t_s", "anees_nav", "lo95", "hi95"])


def tables(spec: StudySpec, out_dir: Path) -> dict[str, pd.DataFrame]:
    """Build and write runs, summary, compare and nees tables from the stored results."""
    out_dir = Path(out_dir)
    results = load_all(spec, out_dir)
    runs = runs_table(results, spec.models)
    t = {"runs": runs, "summary": summary_table(runs), "compare": compare_table(runs, spec.compare),
         "nees": nees_table(results, spec)}
    for name, df in t.items():
        write_csv(df, out_dir / f"{name}.csv")
    t["results"] = results
    return t


def run_study(spec: StudySpec, out_dir: Path, figures: bool | None = None) -> dict:
    """Execute what is missing, write the tables and (optionally) the figures."""
    out_dir = Path(out_dir)
    execute(spec, out_dir)
    t = tables(spec, out_dir)
    if spec.figures if figures is None else figures:
        from . import plots

        plots.study_figures(spec, t, out_dir / "figures")
    return t
