"""Direct georeferencing: how accurate is the map made from each model's and pass's exterior
orientation alone, and which accuracy class does it meet?

The survey question in one command. Each point is an insim camera study
(``camera=large_format`` unless a camera is given; forward and RTS-smoothed passes) into its
own run directory under ``points/`` (resumable, with the ``insim`` command that reproduces
it):

* ``default``: the flight as given (insim's default survey flight at 1000 m);
* ``h<H>``: the flight at each flying height ``H`` above the terrain (``heights=...``, default
  500, 1000, 1500, 2000, 3000 m), its strip spacing scaled to 30 % side overlap of the
  camera's across-track footprint;
* ``latency_probe``: the default flight with a 1 ms trigger latency (the timing term of the
  inverse question below), and ``check_boresight``, ``check_latency``: the inverse
  question's answers flown (common random numbers: the same runs as ``default``).

The answers (``georeferencing.md``, and each table as CSV):

* ``heights.csv``: per height, model and pass, RMSE_x, RMSE_y, RMSE_r (mono-plotting, the
  orthophoto's horizontal error) and RMSE_z (stereo, within the strips), in cm and GSD, the
  mean over runs with its 95 % BCa interval (:func:`insim.analysis.statistics.mean_interval`),
  and the covariance prediction beside the Monte Carlo values.
* ``asprs.csv``: the smallest horizontal accuracy class each meets, under the ASPRS
  Positional Accuracy Standards for Digital Geospatial Data, Edition 1 (2014) and Edition 2
  (2023), with the rule that the sensor orientation must be twice as accurate as the product
  (module ``ASPRS`` below).
* ``budget.csv``: the ground error split by source (GNSS/INS position, roll/pitch, heading,
  boresight, lever arm, timing), each source alone on the same runs
  (:mod:`insim.analysis.georef.scoring`: a Monte Carlo ablation with common random numbers
  at the exterior orientation).
* ``inverse.csv``: the largest boresight residual and trigger latency that still meet a
  class (7.5-30 cm, and ``target_cm=``, default 15 cm; ``target_model=``, default m12, or
  the last model when m12 is not run, and ``target_pass=``, default smoothed), from the
  budget's scaling; the ``target_cm`` answers flown to check (points
  ``check_boresight_<X>cm``, ``check_latency_<X>cm``).
* ``paper_pos.csv``: the ground errors the paper's POS class predicts (roll and pitch
  0.005 deg, heading 0.008 and 0.010 deg, position 5 cm) on the same flight and camera.
* ``figures/ground_height``, ``figures/ground_sources``: the errors against flying height,
  and the budget of the default flight.

Usage::

    python studies/georeferencing.py                    # 4 seeds per point: a few minutes on 2 cores
    python studies/georeferencing.py full=true          # 20 seeds per point (the README's numbers)
    python studies/georeferencing.py seeds=50 camera=medium_format heights=800,1600 target_cm=15

Study keys: ``heights=`` (m, comma-separated), ``full=true`` (20 seeds per point unless
``seeds=`` is given), ``target_cm=`` (default 15), ``target_model=``, ``target_pass=``; every other
argument is an insim override (``seeds=``, ``camera=...``, ``camera.*``, ``imu=...``, ...).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from insim.analysis.georef import scoring
from insim.analysis.statistics import mean_interval
from insim.base import units
from insim.experiments import cli, compose, montecarlo, plots, report, storage, tabulate, tasks

DEFAULT_HEIGHTS = (500.0, 1000.0, 1500.0, 2000.0, 3000.0)
"""Flying heights above the terrain of the height sweep, m."""
SIDE_OVERLAP = 0.30
"""Side overlap of the height sweep's strips (of the across-track footprint)."""
QUICK_SEEDS, FULL_SEEDS = 4, 20
"""Seeds per point by default and with ``full=true`` (unless ``seeds=`` is given)."""
LATENCY_PROBE_S = 0.001
"""The trigger latency of the ``latency_probe`` point, s."""
PAPER_POS = {"position_m": 0.05, "roll_pitch_deg": 0.005, "heading_deg": (0.008, 0.010)}
"""The POS accuracy class of Sun et al. (2008): about 5 cm position, 0.005 deg roll and pitch,
0.008-0.010 deg heading (their introduction; the Applanix POS AV 510 class)."""
CLASSES_CM = (0.63, 1.25, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0, 22.5, 25.0, 27.5, 30.0, 45.0, 60.0,
              75.0, 100.0, 150.0, 200.0, 250.0, 300.0, 500.0, 1000.0)
"""Horizontal accuracy classes (cm) a result is rounded up to: the standards define an
"X-cm" class for any X; these are the values their example tables use."""
ASPRS = """\
ASPRS Positional Accuracy Standards for Digital Geospatial Data: Edition 1, Version 1.0
(ASPRS 2014; Photogramm. Eng. Remote Sens. 81(3), March 2015, A1-A26) and Edition 2, Version
1.0 (ASPRS, August 2023). The rules used here, as we read them:

* horizontal class X-cm, Edition 1: RMSE_x <= X and RMSE_y <= X (each component; so RMSE_r
  <= 1.414 X); Edition 2: RMSE_H <= X, the horizontal radial RMSE (RMSE_r here);
* the orientation of the imagery (aerial triangulation or INS-based sensor orientation,
  which direct georeferencing is) must be more accurate than the product: for a product of
  class X-cm made from the imagery, the orientation's horizontal RMSE at most X / 2 and its
  vertical RMSE at most X (Edition 1, sec. 7.5 for planimetric products; Edition 2 keeps the
  rule, with RMSE_H);
* so the ground errors of the directly georeferenced images (the orientation's accuracy, as
  an aerial triangulation's check points would measure it) support a product of class
  X_2014 = max(2 max(RMSE_x, RMSE_y), RMSE_z) and X_2023 = max(2 RMSE_H, RMSE_V); the upper
  bound of the 95 % interval is used, and X is rounded up to the classes of CLASSES_CM.
  ``direct`` gives the class of the ground errors themselves (without the factor 2), the
  accuracy of points measured in the images directly.
Neither edition's checkpoint survey accuracy or count rules are modelled (the truth here is
exact, and every image point is a check point)."""


def points(base, heights) -> dict:
    """The study's points: label -> keys (as :func:`insim.experiments.compose.derive` takes
    them) on ``base`` (a camera study)."""
    cam, terrain = base.camera.camera, base.camera.trigger.terrain_height_m
    out: dict = {"default": {}}
    for h in heights:
        spacing = round((1 - SIDE_OVERLAP) * float(cam.footprint_m(h)[0]), 1)   # across-track footprint
        out[f"h{h:g}"] = {"trajectory.height_m": terrain + h, "trajectory.strip_spacing_m": spacing}
    out["latency_probe"] = {"camera.latency_s": LATENCY_PROBE_S}
    return out


def run_point(base, label: str, keys: dict, out_dir: Path, command: list[str], say=print) -> dict:
    """One point into ``out_dir/points/<label>``: its runs, summary and spec."""
    t0 = time.perf_counter()
    spec = compose.derive(base, {**keys, "figures": False, "figure_runs": 0})
    where = out_dir / "points" / label
    todo = len(montecarlo.missing(spec, montecarlo.stored(spec, where)))
    res = montecarlo.run_study(spec, where)
    (where / "overrides.txt").write_text("insim " + " ".join([*command, *compose.overrides(keys)]) + "\n")
    say(f"georeferencing: {label}: {todo} runs computed, {time.perf_counter() - t0:.1f} s")
    return {"runs": res.runs, "summary": res.summary, "spec": spec}


def _kept(runs: pd.DataFrame) -> pd.DataFrame:
    return runs[tabulate.run_status(runs).to_numpy() != "diverged"]


def _by_pass(runs: pd.DataFrame):
    """The runs that did not diverge, grouped by model and pass (in their order)."""
    return _kept(runs).groupby(["model", "pass"], sort=False)


def _selected(runs: pd.DataFrame, model: str, pass_: str) -> pd.DataFrame:
    g = _kept(runs)
    return g[(g.model == model) & (g["pass"] == pass_)]


DEFAULT_COLS = ("ground_rmse_r_m", "ground_rmse_z_m", "ground_rmse_r_px", "ground_rmse_z_px",
                "ground_pred_r_m", "ground_pred_z_m", "ground_pred_z_indep_m")
"""The columns :func:`default_table` gives with their intervals (:func:`height_table` adds
RMSE_x and RMSE_y before them)."""


def _intervals(g: pd.DataFrame, cols) -> dict:
    """``<col>_mean``, ``<col>_ci95_lo``, ``<col>_ci95_hi`` of each column: the mean over the
    runs and its 95 % BCa interval."""
    out = {}
    for c in cols:
        out[f"{c}_mean"], out[f"{c}_ci95_lo"], out[f"{c}_ci95_hi"] = mean_interval(g[c].to_numpy(float))
    return out


def height_table(done: dict, heights) -> pd.DataFrame:
    """Per height, model and pass: the ground RMSEs (m, GSD) with their intervals, the
    predictions, and the GSD."""
    return pd.DataFrame([
        {"height_m": h, "model": model, "pass": pass_, "label": report.label(model, pass_), "n_runs": len(g),
         "gsd_m": float(g["ground_gsd_m"].mean()), "photos": int(g["ground_photos"].iloc[0]),
         **_intervals(g, ("ground_rmse_x_m", "ground_rmse_y_m", *DEFAULT_COLS))}
        for h in heights for (model, pass_), g in _by_pass(done[f"h{h:g}"]["runs"])])


def class_up(x_cm: float) -> float:
    """The smallest class of :data:`CLASSES_CM` at or above ``x_cm`` (NaN beyond them)."""
    above = [c for c in CLASSES_CM if c >= x_cm - 1e-9]
    return above[0] if above and np.isfinite(x_cm) else np.nan


def asprs_table(table: pd.DataFrame) -> pd.DataFrame:
    """The classes of every row of a :func:`height_table`-like table (module docstring,
    :data:`ASPRS`), on the upper bounds of the 95 % intervals."""
    rows = []
    for _, r in table.iterrows():
        xy = 100 * max(r.ground_rmse_x_m_ci95_hi, r.ground_rmse_y_m_ci95_hi)
        rh, rv = 100 * r.ground_rmse_r_m_ci95_hi, 100 * r.ground_rmse_z_m_ci95_hi
        x14 = max(2 * xy, rv) if np.isfinite(rv) else 2 * xy
        x23 = max(2 * rh, rv) if np.isfinite(rv) else 2 * rh
        rows.append({"height_m": r.height_m, "model": r.model, "pass": r["pass"],
                     "rmse_xy_hi_cm": xy, "rmse_h_hi_cm": rh, "rmse_v_hi_cm": rv, "gsd_cm": 100 * r.gsd_m,
                     "x_2014_cm": x14, "class_2014_cm": class_up(x14), "x_2023_cm": x23,
                     "class_2023_cm": class_up(x23), "direct_2023_cm": class_up(rh)})
    return pd.DataFrame(rows)


def budget_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Per model and pass, each source's RMSE alone (mono-plotting horizontal and stereo
    vertical, cm; mean square over the runs) and its share of their sum of squares."""
    rows = []
    for (model, pass_), g in _by_pass(runs):
        for what, axis in (("mono r", "r"), ("stereo z", "z")):
            ms = {s: float(np.nanmean(g[f"ground_src_{s}_{axis}_m"] ** 2)) for s in scoring.SOURCES}
            total = sum(ms.values())
            whole = float(np.nanmean(g[f"ground_rmse_{axis}_m"] ** 2))
            for s, v in ms.items():
                rows.append({"model": model, "pass": pass_, "error": what, "source": s,
                             "rmse_cm": 100 * np.sqrt(v), "share_pct": 100 * v / total if total else np.nan,
                             "all_sources_rmse_cm": 100 * np.sqrt(whole)})
    return pd.DataFrame(rows)


def _ms(runs: pd.DataFrame, model: str, pass_: str, col: str) -> float:
    return float(np.nanmean(_selected(runs, model, pass_)[col].to_numpy(float) ** 2))


INVERSE_CLASSES_CM = (7.5, 10.0, 12.5, 15.0, 20.0, 30.0)
"""The classes the inverse question is answered for (from the budget's scaling; the chosen
``target_cm`` is also flown)."""
INVERSE_UNITS = {"boresight": "deg (roll/pitch sd; heading x 4)", "timing": "s"}


def inverse_table(done: dict, target_cm: float, model: str, pass_: str,
                  classes=INVERSE_CLASSES_CM) -> tuple[pd.DataFrame, dict]:
    """The largest boresight sd (the three axes scaled together from the camera's) and the
    largest trigger latency that keep ``model``'s ``pass_`` within each Edition 2 class of
    ``classes`` and ``target_cm`` (orientation rule: 2 RMSE_H <= X and RMSE_V <= X, on the
    mean square over the runs, the expected RMSE): each source's mean square scales with
    the square of its size (its cross terms with the others vanish on average: the
    installation is drawn independently of the navigation errors), so ``MS(s) = MS_default
    + ((s / s0)^2 - 1) MS_source(s0)``. Returns the table and the keys of the two points
    that fly the answers for ``target_cm``."""
    base_runs, probe = done["default"]["runs"], done["latency_probe"]["runs"]
    installation = done["default"]["spec"].camera.installation
    b0 = np.degrees(np.asarray(installation.boresight_sd_rad, float))
    latency0 = float(installation.latency_s)   # the default's (the probe replaces it)
    sources = (("boresight", float(b0[0]), base_runs), ("timing", LATENCY_PROBE_S, probe))
    terms = {}   # (source, axis) -> (mean square of the rest, the source's at its reference size)
    for source, size0, runs in sources:
        for axis in ("r", "z"):
            total = _ms(base_runs, model, pass_, f"ground_rmse_{axis}_m")
            own = _ms(base_runs, model, pass_, f"ground_src_{source}_{axis}_m")   # the default's part
            part = _ms(runs, model, pass_, f"ground_src_{source}_{axis}_m")       # at the reference size
            if source == "timing":
                # a latency L adds a L^2 (a from the probe's latency and the default's own, L_d);
                # the default's jitter stays at any latency, its latency L_d is replaced
                a = (part - own) / (size0 ** 2 - latency0 ** 2) if abs(latency0) != size0 else np.nan
                part, own = a * size0 ** 2, a * latency0 ** 2
            terms[source, axis] = (total - own, part)
    rows, checks = [], {}
    for x in sorted(set(classes) | {target_cm}):
        X = x / 100.0
        limits = {"r": (X / 2) ** 2, "z": X ** 2}
        for source, size0, _ in sources:
            factors = []
            for axis in ("r", "z"):
                rest, part = terms[source, axis]
                room = limits[axis] - rest
                factors.append(np.inf if part <= 0 else (np.sqrt(room / part) if room > 0 else 0.0))
            f = float(np.min(factors))   # NaN when the probe is the default (no latency effect to scale)
            size = f * size0
            rows.append({"source": source, "unit": INVERSE_UNITS[source], "reference": size0, "largest": size,
                         "limited_by": "horizontal" if factors[0] <= factors[1] else "vertical",
                         "target_cm": x, "model": model, "pass": pass_})
            if x != target_cm or not np.isfinite(size):
                continue
            if source == "boresight":
                checks[f"check_boresight_{x:g}cm"] = {"camera.boresight_sd_deg": [float(v) for v in b0 * f]}
            else:
                checks[f"check_latency_{x:g}cm"] = {"camera.latency_s": float(size)}
    return pd.DataFrame(rows), checks


def paper_pos_table(base_spec) -> pd.DataFrame:
    """The predicted ground errors of the paper's POS class at the default flight
    (:func:`insim.analysis.georef.scoring.predict_from_pose_sd`)."""
    geo = tasks.geometry_for(base_spec)
    p, rp = PAPER_POS["position_m"], PAPER_POS["roll_pitch_deg"] * units.DEG
    rows = []
    for heading in PAPER_POS["heading_deg"]:
        pred = scoring.predict_from_pose_sd(geo, base_spec.camera, [p, p, p, rp, rp, heading * units.DEG])
        rows.append({"position_sd_cm": 100 * p, "roll_pitch_sd_deg": PAPER_POS["roll_pitch_deg"],
                     "heading_sd_deg": heading, "gsd_cm": 100 * geo.gsd_m,
                     "pred_r_cm": 100 * pred["pred_r_m"],
                     "pred_z_correlated_cm": 100 * pred["pred_z_m"],
                     "pred_z_independent_cm": 100 * pred["pred_z_indep_m"]})
    return pd.DataFrame(rows)


def default_table(runs: pd.DataFrame) -> pd.DataFrame:
    """The default flight: per model and pass, RMSE_r and RMSE_z (cm and GSD) with their
    intervals, and the predictions."""
    return pd.DataFrame([{"model": model, "pass": pass_, **_intervals(g, DEFAULT_COLS),
                          "gsd_m": float(g["ground_gsd_m"].mean())} for (model, pass_), g in _by_pass(runs)])


def _ci(table: pd.DataFrame, col: str, scale: float = 1) -> list[str]:
    """``mean [lo, hi]`` of an interval column of each row, times ``scale``, to 3 digits."""
    return [f"{scale * m:.3g} [{scale * lo:.3g}, {scale * hi:.3g}]" for m, lo, hi in
            zip(table[f"{col}_mean"], table[f"{col}_ci95_lo"], table[f"{col}_ci95_hi"], strict=True)]


def _g3(values, scale: float = 1) -> list[str]:
    return [f"{scale * v:.3g}" for v in values]


def markdown(default: pd.DataFrame, heights: pd.DataFrame, asprs: pd.DataFrame, budget: pd.DataFrame,
             inverse: pd.DataFrame, checks: dict, paper: pd.DataFrame, spec, seconds: float) -> str:
    """The study's report (``georeferencing.md``)."""
    show = pd.DataFrame({
        "model": default.model, "pass": default["pass"],
        "RMSE_r [cm]": _ci(default, "ground_rmse_r_m", 100), "RMSE_r [GSD]": _ci(default, "ground_rmse_r_px"),
        "predicted RMSE_r [cm]": _g3(default.ground_pred_r_m_mean, 100),
        "RMSE_z [cm]": _ci(default, "ground_rmse_z_m", 100),
        "RMSE_z [GSD]": _g3(default.ground_rmse_z_px_mean),
        "predicted RMSE_z [cm] (correlated - independent)": [
            f"{100 * c:.3g} - {100 * i:.3g}"
            for c, i in zip(default.ground_pred_z_m_mean, default.ground_pred_z_indep_m_mean, strict=True)]})
    h = heights[["height_m", "model", "pass"]].assign(**{
        "GSD [cm]": _g3(heights.gsd_m, 100), "photos": heights.photos,
        "RMSE_r [cm]": _ci(heights, "ground_rmse_r_m", 100),
        "RMSE_r [GSD]": _g3(heights.ground_rmse_r_px_mean),
        "RMSE_z [cm]": _ci(heights, "ground_rmse_z_m", 100),
        "RMSE_z [GSD]": _g3(heights.ground_rmse_z_px_mean)})
    a = asprs.assign(**{c: _g3(asprs[c]) for c in ("rmse_xy_hi_cm", "rmse_h_hi_cm", "rmse_v_hi_cm",
                                                   "gsd_cm", "x_2014_cm", "x_2023_cm")})
    b = budget.pivot_table(index=["model", "pass", "error"], columns="source", values="share_pct",
                           sort=False).reset_index()
    b = b[["model", "pass", "error", *scoring.SOURCES]].round(1)
    inv = inverse.assign(largest=_g3(inverse["largest"]))
    target = float(inverse.attrs.get("target_cm", inverse.target_cm.iloc[-1]))
    lines = [f"# Direct georeferencing: {spec.camera.camera.width_px} x {spec.camera.camera.height_px} px, "
             f"f = {1e3 * spec.camera.camera.focal_length_m:g} mm, {spec.seeds} runs per point "
             f"({seconds:.0f} s)\n",
             "Mean over runs [95 % BCa interval]. RMSE_r: mono-plotting (the orthophoto's "
             "horizontal error on the terrain); RMSE_z: stereo intersection within each strip. "
             "Predicted: from the filter's own covariance at the exposures (stereo between its "
             "two models: fully correlated and independent EO errors).\n",
             "## The default flight\n", report.markdown(show),
             "## Against the flying height (30 % side overlap)\n", report.markdown(h),
             "## ASPRS horizontal accuracy class\n", ASPRS + "\n", report.markdown(a),
             "## Error budget (share of the sum of the sources' mean squares, %), default flight\n",
             report.markdown(b),
             "## The inverse question: the largest installation errors for a class (Edition 2, "
             f"orientation rule, expected RMSE), {inverse.model.iloc[0]} {inverse['pass'].iloc[0]}; "
             f"the {target:g}-cm answers flown\n",
             report.markdown(inv[["target_cm", "source", "unit", "reference", "largest", "limited_by"]])]
    for label, c in checks.items():
        lines.append(f"- flown ({label}): RMSE_H {c['rmse_h_cm']:.3g} cm (class rule 2 RMSE_H = "
                     f"{2 * c['rmse_h_cm']:.3g} cm), RMSE_V {c['rmse_v_cm']:.3g} cm, "
                     f"target {c['target_cm']:g} cm")
    lines += ["", "## The paper's POS class, predicted on the default flight\n",
              report.markdown(paper.round(3))]
    return "\n".join(lines)


def target_model_of(models, target_model: str | None) -> str:
    """The model the inverse question is asked of: ``target_model`` (a ValueError naming the
    key when it is not run), by default m12, else the last model run."""
    if target_model is None:
        return "m12" if "m12" in models else list(models)[-1]
    if target_model not in models:
        raise ValueError(f"`target_model`: {target_model!r} is not among `models` ({', '.join(models)})")
    return target_model


def run(base, out_dir: Path, command: list[str], heights=DEFAULT_HEIGHTS, target_cm: float = 15.0,
        target_model: str | None = None, target_pass: str = "smoothed", say=print) -> dict:
    """Every point, table, figure and the report into ``out_dir``; returns the tables."""
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    if base.camera is not None and base.camera.installation.boresight_error_rad is not None:
        # the inverse question scales the drawn boresight residual's sd, which a fixed error replaces
        raise ValueError("`camera.boresight_error_deg`: the study scales the drawn boresight "
                         "residual (camera.boresight_sd_deg); a fixed boresight error has no sd to "
                         "scale: leave it out")
    target_model = target_model_of(base.models, target_model)
    done = {label: run_point(base, label, keys, out_dir, command, say)
            for label, keys in points(base, heights).items()}
    default = default_table(done["default"]["runs"])
    heights_t = height_table(done, heights)
    asprs = asprs_table(heights_t)
    budget = budget_table(done["default"]["runs"])
    inverse, check_keys = inverse_table(done, target_cm, target_model, target_pass)
    inverse.attrs["target_cm"] = target_cm
    checks = {}
    for label, keys in check_keys.items():
        g = _selected(run_point(base, label, keys, out_dir, command, say)["runs"], target_model, target_pass)
        checks[label] = {"rmse_h_cm": 100 * np.sqrt(np.mean(g["ground_rmse_r_m"] ** 2)),
                         "rmse_v_cm": 100 * np.sqrt(np.mean(g["ground_rmse_z_m"] ** 2)),
                         "target_cm": target_cm}
    paper = paper_pos_table(done["default"]["spec"])
    for name, df in (("default", default), ("heights", heights_t), ("asprs", asprs), ("budget", budget),
                     ("inverse", inverse), ("paper_pos", paper)):
        storage.write_csv(df, out_dir / f"{name}.csv")
    if base.figures:
        from insim.experiments.plots.georef import height_figure, sources_figure

        plots.save(height_figure(heights_t), out_dir / "figures" / "ground_height")
        plots.save(sources_figure(done["default"]["runs"]), out_dir / "figures" / "ground_sources")
    seconds = time.perf_counter() - t0
    text = markdown(default, heights_t, asprs, budget, inverse, checks, paper, done["default"]["spec"],
                    seconds)
    (out_dir / "georeferencing.md").write_text(text)
    say(text)
    return {"default": default, "heights": heights_t, "asprs": asprs, "budget": budget, "inverse": inverse,
            "checks": checks, "paper": paper}


def parse(argv: list[str]) -> tuple[dict, list[str]]:
    """The study keys (module docstring) and the remaining arguments (insim's)."""
    options: dict = {}
    rest = []
    for a in argv:
        key, _, value = a.partition("=")
        if key == "heights":
            try:
                hs = tuple(float(v) for v in value.split(","))
            except ValueError:
                raise ValueError(f"`heights`: must be comma-separated heights in m, got {value!r}") from None
            if not hs or not all(np.isfinite(h) and 50 <= h <= 10000 for h in hs):
                raise ValueError("`heights`: must be heights above the terrain within [50, 10000] m, "
                                 f"got {value!r}")
            options["heights"] = tuple(sorted(set(hs)))
        elif key == "full":
            if value not in ("true", "false"):
                raise ValueError(f"`full`: must be true or false, got {value!r}")
            options["full"] = value == "true"
        elif key == "target_cm":
            try:
                x = float(value)
            except ValueError:
                x = np.nan
            if not (np.isfinite(x) and 0 < x <= 1000):
                raise ValueError(f"`target_cm`: must be a class in (0, 1000] cm, got {value!r}")
            options["target_cm"] = x
        elif key in ("target_model", "target_pass"):
            if key == "target_pass" and value not in ("forward", "smoothed"):
                raise ValueError(f"`target_pass`: must be forward or smoothed, got {value!r}")
            options[key] = value
        elif a in ("-m", "--multirun") or a.startswith("hydra/sweeper"):
            raise ValueError(f"`{a}`: the study sweeps by itself; run it without a Hydra multirun")
        else:
            rest.append(a)
    return options, rest


def base_spec(spec, full: bool):
    """The study's base: the given spec with a camera (``camera=large_format`` unless one is
    given), the smoother, and its seeds (``full``: 20, else 4, unless ``seeds=`` was given)."""
    keys: dict = {"smoother": True}
    if spec.camera is None:
        keys.update({f"camera.{k}": v for k, v in compose.GROUPS["camera"]["large_format"].items()})
    if "seeds" not in spec.given:
        keys["seeds"] = FULL_SEEDS if full else QUICK_SEEDS
    return compose.derive(spec, keys)


def main(argv=None):
    options, argv = cli.study_options("georeferencing", parse, list(sys.argv[1:] if argv is None else argv))
    overrides = [a for a in argv if not a.startswith(("hydra.", "-"))]
    full = options.pop("full", False)
    spec = cli.prevalidate(argv) if "target_model" in options else None  # before Hydra makes the
    if spec is not None:                                                      # run directory
        cli.study_options("insim", lambda _: target_model_of(spec.models, options["target_model"]), [])

    def task(spec, cfg, out_dir: Path) -> None:
        try:
            run(base_spec(spec, full), out_dir, command=overrides, **options)
        except ValueError as e:  # ConfigError included: one line, exit 2
            cli.error(str(e))

    cli.launch_study(task, argv, "georeferencing")


if __name__ == "__main__":
    main()
