"""Aerial triangulation with GNSS/INS: boresight calibration and integrated sensor orientation,
simulated end to end.

A camera (the large-format :data:`insim.simulation.camera.LARGE_FORMAT`, mounted at the IMU)
is installed with a boresight misalignment, drawn per run (sd :data:`MISALIGNMENT_SD_DEG`
about the camera's forward, right and down axes; the lever arm is known). Two flights see
the same installation:

Calibration flight
    A block of :data:`BLOCK_LENGTH_M` x :data:`BLOCK_WIDTH_M` at the production flight's
    location, its strips (60 % forward and side overlap) laid out by the block generator
    (:func:`insim.simulation.block.flight_lines`) for a pattern of :data:`PATTERNS` (one
    height or two, with or without two cross strips) and flown as an insim trajectory
    (:class:`insim.simulation.lines.LineFlight`: coordinated turns and climbs between the
    strips, a turn before the first one), so the filters see the flight: the run's IMU and
    GNSS (:func:`insim.simulation.scenario.build`, run ``CALIBRATION_RUN_OFFSET + r``, a
    realisation independent of the production flight's), each model forward and smoothed,
    its solution interpolated at the exposures as their EO priors
    (:func:`insim.analysis.bundle.local.navigation_from_solution`). The ground
    (:func:`insim.simulation.block.flown_block`) has 9 control points; the layouts of 0, 1
    (centre), 4 (corners) and 9 use the same points (the others are then tie points), so a
    run's layouts differ only in the control. Image points at each pixel noise are drawn
    from one generator state (common random numbers). Integrated sensor orientation (ISO:
    EO priors, tie points, the control points, the boresight unknown) estimates the
    boresight; it is scored against the truth: its error and a-priori sd per axis, and the
    NEES of the three angles (:func:`insim.analysis.bundle.modes.compare_modes`).
Production flight
    The study's own flight (default: insim's 1 h survey flight, run r as ``insim`` flies it),
    the same camera with exposures every 40 % of the along-track footprint, the same
    installation, a block under its exposures (:func:`insim.simulation.block.flight_block`:
    9 control points, :data:`PRODUCTION_CHECK_GRID` check points), image points at
    ``production_pixel_sd``. Per model and pass: direct georeferencing (DG) with the nominal
    boresight, DG with the boresight each pattern calibrated (with that model and pass, at
    ``apply_control`` control points and ``apply_pixel_sd``), ISO on the flight itself with
    ``iso_controls`` control points (default 0 and 1), and classical AT on
    ``production_control`` control points (no GNSS/INS; it does not depend on the model):
    RMSE east, north, horizontal (``r``) and vertical (``z``) at the check points, in cm and
    in ground-sample distances.

Exposures before ``metrics.skip_s`` (the filters' convergence) are left out in both flights.

    python studies/boresight.py                  # 6 runs (a few minutes on 2 cores)
    python studies/boresight.py seeds=30         # full size (about 13 minutes on 2 cores)
    python studies/boresight.py seeds=10 patterns=1h,2h+x controls=0,4 pixel_sd=0.3 'models=[m12]'

Study keys (``key=value``, before or among the insim overrides): ``patterns`` (comma list of
:data:`PATTERNS`), ``controls`` (of 0, 1, 4, 9), ``pixel_sd`` (px), ``apply_control``,
``apply_pixel_sd`` (the calibration applied to the production flight: one of ``controls``
and of ``pixel_sd``), ``production`` (true/false), ``production_pixel_sd`` (px),
``production_control`` (AT's control points: 4 or 9), ``iso_controls`` (ISO's in the
production flight: comma list of 0, 1, 4, 9), ``block_length_m``, ``block_width_m`` (the
calibration block), ``tie_spacing_m`` (both blocks' tie grid; default a sixth of the smaller
footprint side). Everything else is an insim override (``seeds``, ``seed``, ``models``,
``n_jobs``, ``trajectory.*``, ``imu``, ``gnss.*``, ``metrics.skip_s``, ...). A bad study key
is one line, ``boresight: error: ...``, and exit 2.

Writes into its run directory (``outputs/boresight/<time>`` unless ``hydra.run.dir=...``):

* ``calibration.csv`` / ``.md``: per pattern, control points, pixel noise, model and pass:
  the boresight error per axis (mean, RMSE over the runs [95 % BCa interval], the a-priori
  sd of ISO, their ratio, and the part the filter's own attitude error explains), ANEES
  (mean NEES / 3 over the runs) against its 95 % chi-square band, sigma0, and whether the
  RMSE is 0.001 deg or better on every axis;
* ``modes.csv`` / ``.md``: per mode, model and pass, the ground accuracy at the production
  flight's check points: RMSE_x, RMSE_y, RMSE_r (= RMSE_H of ASPRS Edition 2) and RMSE_z in
  cm and GSD, mean over the runs [95 % BCa], the ASPRS horizontal class met, and the answer;
* ``timing.csv`` / ``.md``: the adjustments' cost against the block size;
* ``runs_calibration.csv``, ``runs_modes.csv``: one row per run (what the tables summarise);
* ``figures/boresight_vs_control`` (RMSE per axis against the control points, per pattern,
  model and pass) and ``figures/ground_rmse`` (RMSE_r and RMSE_z per mode and model).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one BLAS thread per worker: the study parallelises runs

import copy  # noqa: E402
import dataclasses  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from joblib import Parallel, delayed  # noqa: E402

from insim.analysis import consistency, statistics  # noqa: E402
from insim.analysis.bundle import local, modes  # noqa: E402
from insim.analysis.georef.ground import scores  # noqa: E402
from insim.base.rotations import dcm_to_rotvec, euler_to_dcm  # noqa: E402
from insim.experiments import cli, plots, report, storage  # noqa: E402
from insim.navigation import ekf, smoother  # noqa: E402
from insim.simulation import block as bl  # noqa: E402
from insim.simulation import camera as cam  # noqa: E402
from insim.simulation import exposures as ex  # noqa: E402
from insim.simulation import scenario  # noqa: E402
from insim.simulation.survey import SurveyParams  # noqa: E402

PROG = "boresight"
CAMERA = cam.LARGE_FORMAT
MOUNT = cam.CameraMount()
"""The camera at the IMU with a zero nominal boresight (the georeferencing study's mount)."""
TERRAIN_M = 0.0
"""Flat terrain at this ellipsoidal height (m) under both flights."""
MISALIGNMENT_SD_DEG = (0.05, 0.05, 0.1)
"""sd of the boresight misalignment to calibrate (deg, about the camera's forward, right and
down axes; the block generator's default, an assumed value)."""
MISALIGNMENT_SD_RAD = tuple(math.radians(v) for v in MISALIGNMENT_SD_DEG)
PATTERNS = {
    "1h": ((1.0,), 0, "one height, no cross strips"),
    "1h+x": ((1.0,), 2, "one height, two cross strips"),
    "2h": ((1.0, 2.0), 0, "two heights (x1, x2), no cross strips"),
    "2h+x": ((1.0, 2.0), 2, "two heights (x1, x2), two cross strips"),
}
"""Pattern: flying heights as multiples of the production flight's height above the terrain,
cross strips (at the first height), title."""
CONTROLS = (0, 1, 4, 9)
PIXEL_SD = (0.3, 1.0)
PASSES = ("forward", "smoothed")
BLOCK_LENGTH_M, BLOCK_WIDTH_M = 3000.0, 2000.0
OVERLAP = 0.6
"""Forward and side overlap of the calibration strips."""
CALIBRATION_CHECK_GRID = (4, 4)
PRODUCTION_CHECK_GRID = (12, 4)
"""Check points of the production block (along, across): 48, above the 30 that ASPRS
Edition 2 asks for a product's accuracy assessment."""
CALIBRATION_RUN_OFFSET = 100_000
"""Run r's calibration flight is run ``CALIBRATION_RUN_OFFSET + r`` of the scenario (another
day: IMU, GNSS and initial errors independent of the production flight's)."""
MISALIGNMENT_STREAM, BLOCK_STREAM = 5, 6
"""Spawn keys (after the run's) of the misalignment and of the ground and image points."""
TARGET_DEG = 0.001
ASPRS_CLASSES_CM = (1.25, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 20.0, 25.0, 50.0, 100.0, 200.0)
"""Horizontal accuracy classes X-cm the tables test. ASPRS Edition 2 grades one product by its
RMSE_H (= RMSE_r) at 30 or more check points: class X-cm when RMSE_H <= X cm. A mode is fit
for a class here when 95 % of its simulated flights are (:data:`CLASS_QUANTILE` of the
per-run RMSE_H at most X)."""
CLASS_QUANTILE = 0.95
DEFAULT_SEEDS = 6
NINE = bl.control_positions(9, 2.0, 2.0)


@dataclasses.dataclass(frozen=True)
class Options:
    """The study keys (module docstring)."""

    patterns: tuple = tuple(PATTERNS)
    controls: tuple = CONTROLS
    pixel_sd: tuple = PIXEL_SD
    apply_control: int = 4
    apply_pixel_sd: float = 0.3
    production: bool = True
    production_pixel_sd: float = 0.3
    production_control: int = 9
    iso_controls: tuple = (0, 1)
    block_length_m: float = BLOCK_LENGTH_M
    block_width_m: float = BLOCK_WIDTH_M
    tie_spacing_m: float | None = None


# -- the flights -------------------------------------------------------------------------------
def survey_params(base) -> SurveyParams:
    """The production flight's survey parameters (insim's defaults for a file trajectory)."""
    t = base.scenario.trajectory
    return SurveyParams(**dict(t.params)) if t.kind == "survey_strips" else SurveyParams()


def block_spec(base, pattern: str, opts: Options) -> bl.BlockSpec:
    """The calibration block of a pattern (module docstring), at the production flight's start."""
    p = survey_params(base)
    H = p.height_m - TERRAIN_M
    heights, cross, _ = PATTERNS[pattern]
    return bl.BlockSpec(camera=CAMERA, mount=MOUNT,
                        installation=ex.InstallationSpec(boresight_sd_rad=MISALIGNMENT_SD_RAD,
                                                         lever_arm_sd_m=0.0),
                        lat_deg=p.lat_deg, lon_deg=p.lon_deg, terrain_height_m=TERRAIN_M,
                        heights_m=tuple(f * H for f in heights), block_length_m=opts.block_length_m,
                        block_width_m=opts.block_width_m, strip_heading_deg=p.strip_heading_deg,
                        forward_overlap=OVERLAP, side_overlap=OVERLAP, cross_strips=cross, n_control=9,
                        check_grid=CALIBRATION_CHECK_GRID, tie_spacing_m=opts.tie_spacing_m,
                        speed_mps=p.speed_mps)


def calibration_scenario(base, spec: bl.BlockSpec) -> scenario.ScenarioSpec:
    """The study's scenario with the calibration flight of ``spec`` as its trajectory: its
    lines flown by :class:`insim.simulation.lines.LineFlight` with the production flight's
    speed, bank and trim, and a lead-in of half ``metrics.skip_s`` (at least 60 s) out and
    back, so the first strip starts after the filters' convergence time."""
    p = survey_params(base)
    lines = tuple(tuple(float(v) for v in row) for row in bl.flight_lines(spec))
    params = {"lines": lines, "lat_deg": spec.lat_deg, "lon_deg": spec.lon_deg, "speed_mps": p.speed_mps,
              "bank_deg": p.bank_deg, "roll_time_s": p.roll_time_s, "pitch_trim_deg": p.pitch_trim_deg,
              "lead_in_s": max(60.0, base.skip_s / 2)}
    return dataclasses.replace(base.scenario,
                               trajectory=scenario.TrajectorySpec("lines", tuple(sorted(params.items()))))


def misalignment(seed: int, run: int) -> np.ndarray:
    """Run ``run``'s true boresight misalignment (3,) rad (its own stream)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run, MISALIGNMENT_STREAM)))
    return rng.standard_normal(3) * np.asarray(MISALIGNMENT_SD_RAD)


def solutions(base, sc) -> dict:
    """Every model's forward and smoothed solution of a scenario: (model, pass) -> Solution
    (a diverged run is left out)."""
    out = {}
    ref = sc.reference
    records = dict(record_index=ref.index, epoch=ref.epoch) if ref.epoch is not None else {}
    for name, model in base.models.items():
        sol = ekf.run(model, sc.measurements, rate_hz=base.rate_hz, cov_every=base.cov_every, smoother=True,
                      **records)
        if sol.diverged:
            continue
        out[(name, "forward")] = sol
        out[(name, "smoothed")] = smoother.smooth(sol)
    return out


def after(exposures: ex.Exposures, t0: float) -> ex.Exposures:
    """The exposures recorded at or after ``t0`` (s)."""
    keep = exposures.time >= t0
    arrays = {f: getattr(exposures, f)[keep] for f in ("time", "true_time", "strip", "lla", "vel_n", "rph")}
    errors = dataclasses.replace(exposures.errors, jitter_s=exposures.errors.jitter_s[keep])
    return dataclasses.replace(exposures, **arrays, errors=errors)


def with_control(lb: local.LocalBlock, n_control: int) -> local.LocalBlock:
    """The block with the control layout ``n_control`` (0, 1, 4 or 9) chosen from its nine
    control points (module docstring); the others become tie points."""
    want = bl.control_positions(n_control, 2.0, 2.0)
    keep = np.array([any(np.allclose(p, q) for q in want) for p in NINE])
    if len(lb.control) != 9:
        raise ValueError(f"the block has {len(lb.control)} control points, not 9")
    kind = lb.kind.copy()
    kind[lb.control[~keep]] = bl.TIE
    return dataclasses.replace(lb, kind=kind, control=lb.control[keep], control_xyz=lb.control_xyz[keep],
                               control_cov=lb.control_cov[keep])


def ins_implied(exposures: ex.Exposures, nav: bl.NavigationPoses) -> tuple:
    """What the filter's attitude errors make of the boresight: ``(mean, sd, cov)``, in
    camera-body axes (rad). An exposure whose GNSS/INS attitude is wrong by ``phi`` (navigation
    axes, estimate minus truth) implies a boresight ``delta + C_c'n^T phi`` (``C_c'n = C_bn
    C_c'b``); ``mean`` is the mean of ``C_c'n^T phi`` over the exposures (what ISO returns if
    the photogrammetry is exact and the priors weigh alike) and ``sd`` the RMS over the
    exposures of the filter's own sd of it (the boresight's sd if the filter's errors were
    one constant error; independent errors would divide it by the square root of their
    number); and that covariance itself (3, 3), averaged over the exposures."""
    C_bn = euler_to_dcm(exposures.rph)
    phi = dcm_to_rotvec(C_bn @ np.swapaxes(nav.C_bn, -1, -2))
    C_pn = C_bn @ MOUNT.C_camera_body_to_body
    e = np.einsum("kji,kj->ki", C_pn, phi)
    P = np.swapaxes(C_pn, -1, -2) @ nav.cov[:, 3:, 3:] @ C_pn
    return e.mean(axis=0), np.sqrt(np.mean(np.einsum("kii->ki", P), axis=0)), P.mean(axis=0)


def _timed_modes(lb, which, iso_control=False) -> tuple[pd.Series, modes.ModeComparison, float, float]:
    c0, t0 = time.process_time(), time.perf_counter()
    mc = modes.compare_modes(lb, modes=which, iso_control=iso_control)
    return mc.table.iloc[0], mc, time.perf_counter() - t0, time.process_time() - c0


def _timing_row(block: str, mode: str, lb, n_control: int, wall: float, cpu: float) -> dict:
    return {"block": block, "mode": mode, "n_exposures": lb.n_exposures, "n_image_points": len(lb.photos),
            "n_points": len(lb.points), "n_control": n_control, "wall_s": wall, "cpu_s": cpu}


def _flight(base, spec: scenario.ScenarioSpec, rr: int, run: int, trigger: ex.TriggerSpec):
    """Run ``rr`` of the scenario ``spec`` with run ``run``'s misalignment: ``(delta,
    exposures, navs, rng)`` (the misalignment, rad; the exposures after ``metrics.skip_s``;
    (model, pass) -> the solution's poses at them; the generator of the ground and image
    points), or None if every model diverged or fewer than two exposures remain."""
    sols = solutions(base, scenario.build(spec, base.seed, rr, rate_hz=base.rate_hz))
    delta = misalignment(base.seed, run)
    inst = ex.InstallationSpec(boresight_error_rad=tuple(delta), lever_arm_sd_m=0.0)
    exposures = scenario.build_exposures(spec, base.seed, rr, CAMERA, MOUNT, trigger, inst)
    exposures = after(exposures, base.skip_s)
    if not sols or len(exposures) < 2:
        return None
    rng = np.random.default_rng(np.random.SeedSequence(base.seed, spawn_key=(rr, BLOCK_STREAM)))
    navs = {k: local.navigation_from_solution(s, exposures.time) for k, s in sols.items()}
    return delta, exposures, navs, rng


def calibration_task(base, pattern: str, bspec: bl.BlockSpec, cal: scenario.ScenarioSpec, run: int,
                     opts: Options) -> tuple[list, list, dict]:
    """One run of one pattern's calibration flight (module docstring): ``(rows, timing,
    estimates)``: one row per control layout, pixel noise, model and pass; the adjustments'
    cost; (pattern, model, pass) -> the boresight estimate (rad) at ``apply_control`` and
    ``apply_pixel_sd``."""
    trig = ex.TriggerSpec(forward_overlap=bspec.forward_overlap, terrain_height_m=TERRAIN_M)
    flown = _flight(base, cal, CALIBRATION_RUN_OFFSET + run, run, trig)
    if flown is None:
        return [], [], {}
    delta, exposures, navs, rng = flown
    rows, timing, estimates = [], [], {}
    block = bl.flown_block(bspec, exposures, rng, navigation=next(iter(navs.values())))
    state = copy.deepcopy(rng)
    for px in opts.pixel_sd:
        for (model, pass_), nav in navs.items():
            lb = local.simulate_photos(dataclasses.replace(block, navigation=nav), copy.deepcopy(state), px)
            ins_mean, ins_sd, ins_cov = ins_implied(exposures, nav)
            for c in opts.controls:
                row = {"pattern": pattern, "n_control": c, "pixel_sd": px, "model": model, "pass": pass_,
                       "seed": run, "n_exposures": lb.n_exposures}
                try:
                    r, mc, wall, cpu = _timed_modes(with_control(lb, c), ("iso",), iso_control=c > 0)
                except (ValueError, AssertionError, np.linalg.LinAlgError) as e:
                    rows.append({**row, "note": " ".join(str(e).split())})
                    continue
                res = mc.results["iso"]
                if (c, px) == (opts.apply_control, opts.apply_pixel_sd):
                    estimates[(pattern, model, pass_)] = res.boresight_rad
                row.update(n_control_used=int(r.n_control), n_check=int(r.n_check), sigma0=r.sigma0,
                           nees=r.nees_boresight,
                           nees_common=modes.nees(res.boresight_rad - delta, res.cov_boresight + ins_cov),
                           check_rmse_r_m=r.rmse_r_m, check_rmse_z_m=r.rmse_z_m,
                           time_s=wall, cpu_s=cpu, note=r.note)
                for i, a in enumerate("xyz"):
                    row[f"err_{a}_deg"] = r[f"boresight_{a}_err_deg"]
                    row[f"sd_{a}_deg"] = r[f"boresight_{a}_sd_deg"]
                    row[f"ins_{a}_deg"] = math.degrees(ins_mean[i])
                    row[f"ins_sd_{a}_deg"] = math.degrees(ins_sd[i])
                    row[f"truth_{a}_deg"] = math.degrees(delta[i])
                rows.append(row)
                timing.append(_timing_row(f"calibration {pattern}", "iso", lb, c, wall, cpu))
    return rows, timing, estimates


def _score_row(err, gsd: float) -> dict:
    s = scores(err, gsd) if len(err) else {}
    return {k: s.get(k, math.nan) for k in ("rmse_x_m", "rmse_y_m", "rmse_r_m", "rmse_z_m")} | {
        "n_check": len(err), "gsd_m": gsd}


def _adjusted_row(r: pd.Series) -> dict:
    """The check-point scores of an adjustment's row of :func:`insim.analysis.bundle.modes.compare_modes`."""
    return {"rmse_x_m": r.rmse_x_m, "rmse_y_m": r.rmse_y_m, "rmse_r_m": r.rmse_r_m, "rmse_z_m": r.rmse_z_m,
            "n_check": int(r.n_check), "gsd_m": r.gsd_m, "sigma0": r.sigma0}


def production_task(base, run: int, estimates: dict, opts: Options) -> tuple[list, list]:
    """One run of the production flight (module docstring): ``(rows, timing)``, one row per
    mode, model and pass. ``estimates``: (pattern, model, pass) -> the calibrated boresight
    (rad) of this run."""
    flown = _flight(base, base.scenario, run, run, ex.TriggerSpec(terrain_height_m=TERRAIN_M))
    if flown is None:
        return [], []
    delta, exposures, navs, rng = flown
    rows, timing = [], []
    block = bl.flight_block(exposures, rng, n_control=9, check_grid=PRODUCTION_CHECK_GRID,
                            tie_spacing_m=opts.tie_spacing_m, navigation=next(iter(navs.values())))
    state = copy.deepcopy(rng)
    for k, ((model, pass_), nav) in enumerate(navs.items()):
        lb = local.simulate_photos(dataclasses.replace(block, navigation=nav), copy.deepcopy(state),
                                   opts.production_pixel_sd)
        head = {"model": model, "pass": pass_, "seed": run, "n_exposures": lb.n_exposures}
        dg = [("nominal", None)] + [(p, estimates[(p, model, pass_)]) for p in opts.patterns
                                    if (p, model, pass_) in estimates]
        for calibration, est in dg:  # the nominal boresight, then each pattern's calibrated one
            t0 = time.perf_counter()
            err = modes.direct_georeferencing(lb, mount=None if est is None else MOUNT.perturbed(est))
            bore = -delta if est is None else est - delta
            rows.append({**head, "mode": "dg", "calibration": calibration, **_score_row(err, lb.gsd_m),
                         **{f"bore_err_{a}_deg": math.degrees(bore[i]) for i, a in enumerate("xyz")},
                         "time_s": time.perf_counter() - t0})
        for c in opts.iso_controls:
            r, _, wall, cpu = _timed_modes(with_control(lb, c), ("iso",), iso_control=c > 0)
            rows.append({**head, "mode": "iso", "calibration": f"{c} control", **_adjusted_row(r),
                         "nees": r.nees_boresight,
                         **{f"bore_err_{a}_deg": r[f"boresight_{a}_err_deg"] for a in "xyz"},
                         **{f"bore_sd_{a}_deg": r[f"boresight_{a}_sd_deg"] for a in "xyz"}, "time_s": wall})
            timing.append(_timing_row("production", "iso", lb, c, wall, cpu))
        if k == 0:  # AT sees no GNSS/INS: one adjustment per run serves every model and pass
            r, _, wall, cpu = _timed_modes(with_control(lb, opts.production_control), ("at",))
            at = {"mode": "at", "calibration": f"{opts.production_control} control", **_adjusted_row(r),
                  "time_s": wall}
            timing.append(_timing_row("production", "at", lb, opts.production_control, wall, cpu))
        rows.append({**head, **at})
    return rows, timing


# -- running ------------------------------------------------------------------------------------
def _workers(base) -> int:
    """The study's processes: ``n_jobs``, or every core for ``n_jobs=-1``."""
    return base.n_jobs if base.n_jobs > 0 else os.cpu_count() or 1


def _parallel(fn, jobs: list[tuple], n_jobs: int, progress, what: str) -> list:
    """``fn(*job)`` for every job, in order, on ``n_jobs`` processes (in this one for 1)."""
    t0 = time.perf_counter()
    out = []
    for r in Parallel(n_jobs=min(n_jobs, len(jobs)), return_as="generator")(delayed(fn)(*j) for j in jobs):
        out.append(r)
        progress(f"{PROG}: {what} {len(out)}/{len(jobs)} ({time.perf_counter() - t0:.0f} s)")
    return out


def run(base, out_dir: Path, opts: Options = Options(), figures: bool | None = None, progress=print) -> dict:
    """Run the study on the StudySpec ``base`` into ``out_dir`` and write its files (module
    docstring; ``figures`` None follows the configuration). Returns the tables and
    ``seconds``."""
    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    check_options(base, opts)
    n_jobs = _workers(base)
    specs = {p: block_spec(base, p, opts) for p in opts.patterns}
    cals = {p: calibration_scenario(base, s) for p, s in specs.items()}
    jobs = [(base, p, specs[p], cals[p], r, opts) for p in opts.patterns for r in range(base.seeds)]
    got = _parallel(calibration_task, jobs, n_jobs, progress, "calibration flights")
    timing = [row for _, t, _ in got for row in t]
    per_run: dict[int, dict] = {r: {} for r in range(base.seeds)}
    for job, (_, _, estimates) in zip(jobs, got, strict=True):
        per_run[job[4]].update(estimates)
    runs_cal = pd.DataFrame([row for rows, _, _ in got for row in rows])
    storage.write_csv(runs_cal, out_dir / "runs_calibration.csv")
    cal_table = calibration_table(runs_cal)
    storage.write_csv(cal_table, out_dir / "calibration.csv")
    mode_table = runs_modes = None
    if opts.production:
        got = _parallel(production_task, [(base, r, per_run[r], opts) for r in range(base.seeds)], n_jobs,
                        progress, "production flights")
        runs_modes = pd.DataFrame([row for rows, _ in got for row in rows])
        timing += [row for _, t in got for row in t]
        storage.write_csv(runs_modes, out_dir / "runs_modes.csv")
        mode_table = modes_table(runs_modes, base.models)
        storage.write_csv(mode_table, out_dir / "modes.csv")
    tim = timing_table(pd.DataFrame(timing))
    storage.write_csv(tim, out_dir / "timing.csv")
    seconds = time.perf_counter() - t_start
    texts = {"calibration": calibration_markdown(cal_table, opts),
             "modes": modes_markdown(mode_table, opts) if mode_table is not None else "",
             "timing": timing_markdown(tim, seconds, base)}
    for name, text in texts.items():
        if text:
            (out_dir / f"{name}.md").write_text(text)
    if base.figures if figures is None else figures:
        for model in dict.fromkeys(cal_table.model):
            plots.save(control_figure(cal_table, model, opts),
                       out_dir / "figures" / f"boresight_vs_control_{model}")
        if mode_table is not None:
            plots.save(ground_figure(mode_table), out_dir / "figures" / "ground_rmse")
    progress("\n".join(texts.values()))
    return {"calibration": cal_table, "modes": mode_table, "timing": tim, "runs_calibration": runs_cal,
            "runs_modes": runs_modes, "seconds": seconds}


# -- tables -------------------------------------------------------------------------------------
def _rmse(x) -> tuple[float, float, float]:
    """RMS of ``x`` over the runs with its 95 % interval (the BCa interval of the mean square,
    square-rooted)."""
    m, lo, hi = statistics.mean_interval(np.square(np.asarray(x, float)))
    return tuple(math.sqrt(v) if np.isfinite(v) else math.nan for v in (m, lo, hi))


def _rms(x: pd.Series) -> float:
    """RMS of ``x`` over the runs (NaN left out)."""
    return float(np.sqrt(np.mean(x ** 2)))


CAL_KEYS = ["pattern", "n_control", "pixel_sd", "model", "pass"]


def calibration_table(runs: pd.DataFrame) -> pd.DataFrame:
    """calibration.csv (module docstring) from the per-run rows."""
    out = []
    ok = runs[np.isfinite(runs.get("nees", pd.Series(np.nan, index=runs.index)))]
    for key, g in ok.groupby(CAL_KEYS, sort=False):
        row = dict(zip(CAL_KEYS, key, strict=True))
        n = len(g)
        row.update(n_runs=n, n_exposures=int(g.n_exposures.median()),
                   n_control_used=int(g.n_control_used.median()))
        worst_hi = 0.0
        for a in "xyz":
            r, lo, hi = _rmse(g[f"err_{a}_deg"])
            sd = _rms(g[f"sd_{a}_deg"])
            row.update({f"mean_{a}_deg": float(g[f"err_{a}_deg"].mean()), f"rmse_{a}_deg": r,
                        f"rmse_{a}_lo_deg": lo, f"rmse_{a}_hi_deg": hi, f"sd_{a}_deg": sd,
                        f"rmse_over_sd_{a}": r / sd if sd > 0 else math.nan,
                        f"ins_rmse_{a}_deg": _rms(g[f"ins_{a}_deg"]),
                        f"ins_sd_{a}_deg": _rms(g[f"ins_sd_{a}_deg"])})
            worst_hi = max(worst_hi, hi if np.isfinite(hi) else math.inf)
        errs = np.abs(g[[f"err_{a}_deg" for a in "xyz"]].to_numpy(float))
        row["within_target"] = float(np.mean(np.all(errs <= TARGET_DEG, axis=1)))
        lo_b, hi_b = consistency.chi2_band(n, 3)
        nees = g.nees.to_numpy(float)
        row.update(anees=float(np.mean(nees) / 3), anees_lo95=lo_b, anees_hi95=hi_b,
                   anees_common=float(np.mean(g.nees_common) / 3),
                   nees_above_chi2_95=float(np.mean(nees > consistency.chi2_quantile(0.95, 3))),
                   sigma0=float(g.sigma0.mean()), rmse_max_deg=max(row[f"rmse_{a}_deg"] for a in "xyz"),
                   rmse_max_hi_deg=worst_hi, calibrated=bool(worst_hi <= TARGET_DEG),
                   check_rmse_r_cm=100 * _rms(g.check_rmse_r_m),
                   time_s=float(g.time_s.median()))
        out.append(row)
    return pd.DataFrame(out)


def modes_table(runs: pd.DataFrame, models) -> pd.DataFrame:
    """modes.csv (module docstring) from the per-run rows."""
    out = []
    for (mode, calib, model, pass_), g in runs.groupby(["mode", "calibration", "model", "pass"], sort=False):
        row = {"mode": mode, "calibration": calib, "model": model, "pass": pass_, "n_runs": len(g),
               "n_check": int(g.n_check.median()), "gsd_cm": 100 * float(g.gsd_m.median())}
        for q in "xyrz":
            m, lo, hi = statistics.mean_interval(100 * g[f"rmse_{q}_m"])
            gm, glo, ghi = statistics.mean_interval(g[f"rmse_{q}_m"] / g.gsd_m)
            row.update({f"rmse_{q}_cm": m, f"rmse_{q}_lo_cm": lo, f"rmse_{q}_hi_cm": hi,
                        f"rmse_{q}_gsd": gm, f"rmse_{q}_lo_gsd": glo, f"rmse_{q}_hi_gsd": ghi})
        r_cm = 100 * g.rmse_r_m.to_numpy(float)
        p95 = float(np.quantile(r_cm, CLASS_QUANTILE)) if np.all(np.isfinite(r_cm)) else math.nan
        met = [c for c in ASPRS_CLASSES_CM if p95 <= c]
        row.update(rmse_r_p95_cm=p95, rmse_r_max_cm=float(np.max(r_cm)),
                   asprs_class_cm=met[0] if met else math.nan)
        row.update({f"bore_rmse_{a}_deg": _rms(g[f"bore_err_{a}_deg"]) for a in "xyz"})  # NaN for AT
        row["anees"] = float(g.nees.mean() / 3) if "nees" in g else math.nan
        row["time_s"] = float(g.time_s.median())
        out.append(row)
    df = pd.DataFrame(out)
    calibrations = {c: i for i, c in enumerate(["nominal", *PATTERNS])}
    return df.assign(_o=df["mode"].map({"dg": 0, "iso": 1, "at": 2}), _p=df["pass"].map(PASSES.index),
                     _m=df.model.map({m: i for i, m in enumerate(models)}),
                     _c=df.calibration.map(lambda c: calibrations.get(c, len(calibrations)))) \
        .sort_values(["_o", "_c", "calibration", "_m", "_p"], kind="stable") \
        .drop(columns=["_o", "_m", "_p", "_c"]).reset_index(drop=True)


def timing_table(t: pd.DataFrame) -> pd.DataFrame:
    """timing.csv: per block and mode, the median size and cost of its adjustments."""
    if t.empty:
        return t
    out = t.groupby(["block", "mode"], sort=False).agg(
        n_adjustments=("wall_s", "size"), n_exposures=("n_exposures", "median"),
        n_image_points=("n_image_points", "median"), n_points=("n_points", "median"),
        wall_s=("wall_s", "median"), wall_min_s=("wall_s", "min"), wall_max_s=("wall_s", "max"),
        cpu_s=("cpu_s", "median")).reset_index()
    sizes = ["n_exposures", "n_image_points", "n_points"]
    out[sizes] = out[sizes].astype(int)
    return out.assign(ms_per_exposure=1e3 * out.wall_s / out.n_exposures.clip(lower=1))


def _ci(r, stem: str, unit: str, fmt: str = ".3g", scale: float = 1.0) -> str:
    """``scale`` times a table row's ``<stem>_<unit>`` with its 95 % interval ``<stem>_lo_<unit>``,
    ``<stem>_hi_<unit>`` (none if the bounds are NaN)."""
    v, lo, hi = (scale * r[f"{stem}{b}_{unit}"] for b in ("", "_lo", "_hi"))
    if not np.isfinite(lo):
        return f"{v:{fmt}}"
    return f"{v:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]"


def calibrated_answer(cal: pd.DataFrame) -> list[str]:
    """Per model and pass, the patterns and least control points whose boresight RMSE is
    0.001 deg or better on every axis (upper 95 % bound), at each pixel noise."""
    lines = []
    for (model, pass_, px), g in cal.groupby(["model", "pass", "pixel_sd"], sort=False):
        ok = g[g.calibrated]
        if ok.empty:
            best = g.loc[g.rmse_max_hi_deg.idxmin()]
            lines.append(f"- {report.label(model, pass_)}, {px:g} px: none (best: {best.pattern} with "
                         f"{best.n_control} control, worst axis RMSE {best.rmse_max_deg:.2g} deg, upper "
                         f"bound {best.rmse_max_hi_deg:.2g})")
            continue
        parts = []
        for pattern, h in ok.groupby("pattern", sort=False):
            c = h.loc[h.n_control.idxmin()]
            parts.append(f"{pattern} from {c.n_control} control ({c.rmse_max_deg:.2g} deg, bound "
                         f"{c.rmse_max_hi_deg:.2g})")
        lines.append(f"- {report.label(model, pass_)}, {px:g} px: " + "; ".join(parts))
    return lines


def calibration_markdown(cal: pd.DataFrame, opts: Options) -> str:
    n = int(cal.n_runs.max()) if len(cal) else 0
    show = pd.DataFrame({
        "pattern": cal.pattern, "control": cal.n_control, "px": cal.pixel_sd,
        "model": [report.label(m, p) for m, p in zip(cal.model, cal["pass"], strict=True)],
        "exp.": cal.n_exposures,
        **{f"RMSE {a} [mdeg]": [_ci(r, f"rmse_{a}", "deg", ".2f", 1e3) for _, r in cal.iterrows()]
           for a in "xyz"},
        **{f"sd {a} [mdeg]": [f"{1e3 * v:.3f}" for v in cal[f"sd_{a}_deg"]] for a in "xyz"},
        "INS-implied RMSE x/y/z [mdeg]": [
            "/".join(f"{1e3 * r[f'ins_rmse_{a}_deg']:.2f}" for a in "xyz") for _, r in cal.iterrows()],
        "ANEES [95 % band]": [f"{r.anees:.3g} [{r.anees_lo95:.2f}, {r.anees_hi95:.2f}]"
                              for _, r in cal.iterrows()],
        "ANEES, common INS error": [f"{v:.3g}" for v in cal.anees_common],
        "0.001 deg": ["yes" if c else "no" for c in cal.calibrated],
        "runs within": [f"{100 * v:.0f} %" for v in cal.within_target]})
    lines = [f"# Boresight calibration: {n} runs per row\n",
             f"Calibration flight of a {opts.block_length_m:g} m x {opts.block_width_m:g} m block, "
             f"{CAMERA.width_px} x {CAMERA.height_px} px camera of {1e3 * CAMERA.focal_length_m:g} mm, "
             f"{100 * OVERLAP:g} % overlaps, misalignment sd "
             f"{'/'.join(f'{v:g}' for v in MISALIGNMENT_SD_DEG)} deg "
             "(x forward, y right, z down of the camera). Patterns: "
             + "; ".join(f"{p} = {PATTERNS[p][2]}" for p in opts.patterns) + ".\n",
             "ISO with the filter's EO priors; error = estimate minus truth; RMSE over the runs [95 % BCa "
             "interval]; sd: ISO's a-priori sd (RMS over the runs); INS-implied: RMSE of the mean over the "
             "exposures of the filter's attitude error in camera-body axes (what the boresight absorbs). "
             "ANEES = mean over the runs of the 3-angle NEES / 3 with its two-sided 95 % chi-square band; "
             "common INS error: the same with the filter's mean attitude covariance at the exposures added "
             "to ISO's, as if the filter's error were one error common to every exposure. "
             f"0.001 deg: the upper bound of the RMSE at most {TARGET_DEG:g} deg on all three axes; runs "
             "within: the share of runs whose error is within it on all three.\n",
             "Which pattern and how many control points calibrate the boresight to 0.001 deg:\n",
             *calibrated_answer(cal), "", report.markdown(show)]
    return "\n".join(lines)


def modes_answer(mt: pd.DataFrame, model: str = "m12", pass_: str = "smoothed") -> list[str]:
    """Does ``model``'s ``pass_`` need ISO for an ASPRS horizontal class (module docstring)?"""
    g = mt[(mt.model == model) & (mt["pass"] == pass_)]
    return [f"- {r['mode'].upper()} ({r.calibration}): RMSE_H {_ci(r, 'rmse_r', 'cm')} cm, RMSE_z "
            f"{_ci(r, 'rmse_z', 'cm')} cm, 95 % of the flights within {r.rmse_r_p95_cm:.3g} cm: class "
            + (f"{r.asprs_class_cm:g}-cm" if np.isfinite(r.asprs_class_cm) else "none tested")
            for _, r in g.iterrows()]


def modes_markdown(mt: pd.DataFrame, opts: Options) -> str:
    n = int(mt.n_runs.max()) if len(mt) else 0
    show = pd.DataFrame({
        "mode": mt["mode"].str.upper(), "boresight / control": mt.calibration,
        "model": [report.label(m, p) for m, p in zip(mt.model, mt["pass"], strict=True)],
        **{f"RMSE_{q} [{name}]": [_ci(r, f"rmse_{q}", unit) for _, r in mt.iterrows()]
           for name, unit in (("cm", "cm"), ("GSD", "gsd")) for q in "rz"},
        "RMSE_r 95th pct [cm]": [f"{v:.3g}" for v in mt.rmse_r_p95_cm],
        "ASPRS class": [f"{c:g}-cm" if np.isfinite(c) else "-" for c in mt.asprs_class_cm],
        "ANEES (ISO)": [f"{v:.3g}" if np.isfinite(v) else "-" for v in mt.anees],
        "boresight RMSE x/y/z [mdeg]": [
            "/".join(f"{1e3 * r[f'bore_rmse_{a}_deg']:.2f}" for a in "xyz")
            if np.isfinite(r.bore_rmse_x_deg) else "-" for _, r in mt.iterrows()]})
    gsd = float(mt.gsd_cm.median()) if len(mt) else math.nan
    lines = [f"# Ground accuracy of the production flight: {n} runs\n",
             f"{int(mt.n_check.median()) if len(mt) else 0} check points, GSD {gsd:.3g} cm, image points "
             f"{opts.production_pixel_sd:g} px. DG: direct georeferencing with the nominal boresight or "
             f"the one a pattern calibrated ({opts.apply_control} control points, {opts.apply_pixel_sd:g} "
             "px); ISO on the flight itself (its control points); AT: control only, no GNSS/INS (the same "
             "for every model). Mean over the runs of the per-run RMSE [95 % BCa interval]. ASPRS class: "
             "the smallest horizontal class X-cm (Edition 2: RMSE_H <= X cm) that 95 % of the flights meet "
             "(the 95th percentile of the per-run RMSE_H, also shown, at most X).\n",
             "The smoothed m12:\n", *modes_answer(mt), "", report.markdown(show)]
    return "\n".join(lines)


def timing_markdown(t: pd.DataFrame, seconds: float, base) -> str:
    lines = ["# Cost of the adjustments\n",
             f"Wall time of the study {seconds:.0f} s on {os.cpu_count()} cores ({_workers(base)} workers, "
             "one BLAS thread each). Per block and mode: median size and median (min-max) wall time of one "
             "adjustment (problem set-up, solve, covariance of the calibration), and its CPU time.\n"]
    if t.empty:
        return "\n".join(lines)
    show = pd.DataFrame({"block": t.block, "mode": t["mode"].str.upper(), "adjustments": t.n_adjustments,
                         "exposures": t.n_exposures, "points": t.n_points, "image points": t.n_image_points,
                         "wall [s]": [f"{r.wall_s:.2f} ({r.wall_min_s:.2f}-{r.wall_max_s:.2f})"
                                      for _, r in t.iterrows()],
                         "CPU [s]": [f"{v:.2f}" for v in t.cpu_s],
                         "ms per exposure": [f"{v:.1f}" for v in t.ms_per_exposure]})
    iso = t[t["mode"] == "iso"]
    if iso.n_exposures.nunique() > 1:
        slope = float(np.polyfit(np.log(iso.n_exposures), np.log(iso.wall_s), 1)[0])
        lines.append(f"ISO's median wall time grows as exposures^{slope:.2f} over these blocks "
                     f"({iso.n_exposures.min()}-{iso.n_exposures.max()} exposures; the tie density "
                     "differs).\n")
    lines.append(report.markdown(show))
    return "\n".join(lines)


# -- figures ------------------------------------------------------------------------------------
PATTERN_COLORS = {"1h": "#1f77b4", "1h+x": "#2ca02c", "2h": "#d62728", "2h+x": "#9467bd"}


def control_figure(cal: pd.DataFrame, model: str, opts: Options) -> plots.Figure:
    """Boresight RMSE per axis (rows) against the number of control points, one line per
    pattern, per pass (columns; line style: pixel noise), with 95 % intervals and the
    0.001 deg target."""
    g = cal[cal.model == model]
    passes = list(dict.fromkeys(g["pass"]))
    fig, ax = plots.figure_grid(3, len(passes), height=2.4, width=4.6 * len(passes), sharex=True,
                                sharey="row")
    styles = ["-", "--", ":", "-."]
    for j, pass_ in enumerate(passes):
        for i, a in enumerate("xyz"):
            axis = ax[i, j]
            for k, (pattern, px) in enumerate((p, x) for x in opts.pixel_sd for p in opts.patterns):
                h = g[(g["pass"] == pass_) & (g.pattern == pattern) & (g.pixel_sd == px)]
                h = h.sort_values("n_control")
                if h.empty:
                    continue
                x = np.arange(len(h)) + 0.04 * (k - (len(opts.patterns) * len(opts.pixel_sd) - 1) / 2)
                y = 1e3 * h[f"rmse_{a}_deg"]
                axis.errorbar(x, y, yerr=[y - 1e3 * h[f"rmse_{a}_lo_deg"], 1e3 * h[f"rmse_{a}_hi_deg"] - y],
                              color=PATTERN_COLORS.get(pattern, "k"), ls=styles[opts.pixel_sd.index(px) % 4],
                              marker="o", ms=3, lw=0.9, capsize=2,
                              label=f"{pattern}, {px:g} px" if i == 0 and j == 0 else None)
                axis.set_xticks(np.arange(len(h)), [str(c) for c in h.n_control])
            axis.axhline(1e3 * TARGET_DEG, color="k", lw=0.7, ls=":")
            axis.set_ylim(bottom=0)
            axis.set_ylabel(f"RMSE {a} [mdeg]")
            if i == 0:
                axis.set_title(report.label(model, pass_))
        ax[-1, j].set_xlabel("control points")
    ax[0, 0].legend(fontsize=6, ncol=2)
    fig.suptitle(f"Boresight error against control points ({model}; dotted: {TARGET_DEG:g} deg)")
    return fig


def ground_figure(mt: pd.DataFrame) -> plots.Figure:
    """RMSE_r and RMSE_z at the check points per mode (bars per model and pass) with 95 %
    intervals, log axis."""
    mt = mt.assign(label=[f"{m.upper()}\n{c}" for m, c in zip(mt["mode"], mt.calibration, strict=True)])
    groups = list(dict.fromkeys(mt.label))
    keys = list(dict.fromkeys(zip(mt.model, mt["pass"], strict=True)))
    fig, ax = plots.figure_grid(2, 1, height=3.0, width=max(7.0, 1.1 * len(groups)), sharex=True)
    w = 0.8 / max(len(keys), 1)
    for i, q in enumerate(("r", "z")):
        a = ax[i, 0]
        for k, (model, pass_) in enumerate(keys):
            h = mt[(mt.model == model) & (mt["pass"] == pass_)].set_index("label").reindex(groups)
            x = np.arange(len(groups)) + (k - (len(keys) - 1) / 2) * w
            y = h[f"rmse_{q}_cm"].to_numpy(float)
            err = [y - h[f"rmse_{q}_lo_cm"].to_numpy(float), h[f"rmse_{q}_hi_cm"].to_numpy(float) - y]
            a.bar(x, y, w, yerr=np.nan_to_num(err), color=plots.model_color(model), capsize=1.5,
                  alpha=1.0 if pass_ == "smoothed" else 0.55, error_kw={"lw": 0.6},
                  label=report.label(model, pass_) if i == 0 else None)
        a.set_yscale("log")
        a.set_ylabel(f"RMSE_{q} [cm]")
        a.set_xticks(range(len(groups)), groups, fontsize=7)
    ax[0, 0].legend(fontsize=6, ncol=3)
    fig.suptitle("Ground accuracy at the check points of the production flight (95 % intervals)")
    return fig


# -- keys ---------------------------------------------------------------------------------------
def _list(key: str, text: str, cast, allowed=None) -> tuple:
    items = [v.strip() for v in text.split(",") if v.strip()]
    if not items:
        raise ValueError(f"`{key}`: must be a comma-separated list, got {text!r}")
    try:
        values = [cast(v) for v in items]
    except ValueError:
        raise ValueError(f"`{key}`: must be a comma-separated list of {cast.__name__}s, "
                         f"got {text!r}") from None
    for v in values:
        if allowed is not None and v not in allowed:
            raise ValueError(f"`{key}`: {v!r} is not one of {', '.join(str(a) for a in allowed)}")
        if isinstance(v, float) and not (math.isfinite(v) and 0 < v <= 100):
            raise ValueError(f"`{key}`: must be finite numbers in (0, 100] px, got {text!r}")
    return tuple(dict.fromkeys(values))


def _one(key: str, text: str, cast, allowed=None):
    v = _list(key, text, cast, allowed)
    if len(v) != 1:
        raise ValueError(f"`{key}`: must be one value, got {text!r}")
    return v[0]


def _length(key: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"`{key}`: must be a number (m), got {text!r}") from None
    if not (math.isfinite(v) and 100 <= v <= 50_000):
        raise ValueError(f"`{key}`: must lie in [100, 50000] m, got {text!r}")
    return v


def _bool(key: str, text: str) -> bool:
    if text.lower() not in ("true", "false"):
        raise ValueError(f"`{key}`: must be true or false, got {text!r}")
    return text.lower() == "true"


KEYS = {
    "patterns": lambda k, v: _list(k, v, str, tuple(PATTERNS)),
    "controls": lambda k, v: tuple(sorted(_list(k, v, int, CONTROLS))),
    "pixel_sd": lambda k, v: tuple(sorted(_list(k, v, float))),
    "apply_control": lambda k, v: _one(k, v, int, CONTROLS),
    "apply_pixel_sd": lambda k, v: _one(k, v, float),
    "production": _bool,
    "production_pixel_sd": lambda k, v: _one(k, v, float),
    "production_control": lambda k, v: _one(k, v, int, (4, 9)),
    "iso_controls": lambda k, v: tuple(sorted(_list(k, v, int, CONTROLS))),
    "block_length_m": _length,
    "block_width_m": _length,
    "tie_spacing_m": lambda k, v: _length(k, v) if v.lower() != "null" else None,
}


def parse(argv: list[str]) -> tuple[Options, list[str]]:
    """The study keys (module docstring) and the remaining arguments (insim's)."""
    values: dict = {}
    rest = []
    for a in argv:
        key, eq, value = a.partition("=")
        if eq and key in KEYS:
            values[key] = KEYS[key](key, value)
        elif a in ("-m", "--multirun") or a.startswith("hydra/sweeper"):
            raise ValueError(f"`{a}`: the study sweeps by itself; run it without a Hydra multirun")
        else:
            rest.append(a)
    opts = Options(**values)
    if opts.apply_control not in opts.controls:
        raise ValueError(f"`apply_control`: {opts.apply_control} is not among `controls` "
                         f"({', '.join(map(str, opts.controls))})")
    if opts.apply_pixel_sd not in opts.pixel_sd:
        raise ValueError(f"`apply_pixel_sd`: {opts.apply_pixel_sd:g} is not among `pixel_sd` "
                         f"({', '.join(f'{v:g}' for v in opts.pixel_sd)})")
    return opts, rest


def check_options(base, opts: Options) -> None:
    """What the study needs of the configuration (ValueError naming the key)."""
    if base.kind != "montecarlo" or base.replay is not None:
        raise ValueError("`experiment`: the study simulates its flights; a replay or export cannot be used")
    if not base.models:
        raise ValueError("`models`: the study needs at least one model")
    if survey_params(base).height_m - TERRAIN_M <= 0:
        raise ValueError("`trajectory.height_m`: the flight must be above the terrain at 0 m")


def main(argv=None):
    opts, argv = cli.study_options(PROG, parse, list(sys.argv[1:] if argv is None else argv))

    def task(spec, cfg, out_dir: Path) -> None:
        try:
            run(spec, out_dir, opts)
        except ValueError as e:
            print(f"{PROG}: error: {' '.join(str(e).split())}", file=sys.stderr)
            sys.exit(2)

    cli.launch_study(task, argv, PROG, defaults={"seeds": DEFAULT_SEEDS})


if __name__ == "__main__":
    main()
