"""One Monte Carlo task: realise run r (or load the replayed log), run every model on it, and
score each pass (:func:`run_task`).

This is all a worker process of a study imports (joblib unpickles :func:`run_task` by its
module), so it holds only what a task needs: no tables, no pandas, no figures, no
configuration (:mod:`insim.experiments.montecarlo` stores the results and builds the tables).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..analysis import consistency, metrics
from ..analysis.georef import scoring
from ..base.records import bracketing_indices, nearest_index
from ..base.rotations import dcm_to_euler
from ..navigation import ekf as nav_filter
from ..navigation import smoother
from ..navigation.error_state import QUANTITIES
from ..simulation import scenario
from .results import GAP_COLUMNS, PassResult, RunResult, RunSeries
from .study import StudySpec

TRACK_RUN = 0
"""The run whose stored results carry the flown track (the truth is the same in every run)."""


def _series(sol, sc, row_series, full: bool, track: bool) -> RunSeries:
    """The :class:`~insim.experiments.results.RunSeries` of one pass: at the epoch records
    always, the flown track with ``track``, the full record with ``full`` (a figure run)."""
    rows = sol.epoch_rows
    nis_rec = np.full(len(sol.time), np.nan)
    if len(sol.gnss_time):
        at = np.searchsorted(sol.record_index, nearest_index(sc.time, sol.gnss_time))
        nis_rec[np.clip(at, 0, len(nis_rec) - 1)] = row_series["nis"]
    err = row_series["err"]
    out = RunSeries(
        t_s=row_series["t_s"][rows], nees_nav=row_series["nees_nav"][rows],
        epoch_err=np.c_[err.nav[rows, :6], err.rph[rows]].astype(np.float32),
        epoch_sd=np.c_[sol.sigma[rows, :6], row_series["rph_sigma"][rows]].astype(np.float32),
        nis_epoch=nis_rec[rows], gnss_t_s=sol.gnss_time - sc.time[0], nis=row_series["nis"],
        gaps=row_series["gaps"],
        outages=np.array([[o[c] for c in GAP_COLUMNS] for o in row_series["outages"]],
                         float).reshape(-1, len(GAP_COLUMNS)))
    if track:
        out.track_t_s, out.track_lla = metrics.flown_track(sc)
    if not full:
        return out
    position = sol.innovations["gnss_position"]
    out.t0_s, out.rec_epoch, out.rec_t_s = float(sc.time[0]), sol.epoch, row_series["t_s"]
    out.sol_lla, out.sol_vel_n = sol.lla, sol.vel_n
    out.sol_rph = dcm_to_euler(np.nan_to_num(sol.C_bn))
    out.nav_err, out.rph_err, out.sigma, out.rph_sigma = err.nav, err.rph, sol.sigma, row_series["rph_sigma"]
    out.innovation, out.residual = position.z, position.residual
    out.innovation_sd = np.sqrt(np.einsum("kii->ki", position.S))
    truth = metrics.true_sensor_state(sol, sc, sol.record_index)
    for q in QUANTITIES:
        if not metrics.quantity_slices(sol.model, q):
            continue
        out.sensor_estimate[q] = metrics.quantity_total(sol.model, sol.sensor, q)
        out.sensor_sd[q] = metrics.quantity_sigma(sol.model, sol.var, q)
        true_q = metrics.quantity_total(sol.model, truth, q)
        if np.all(np.isfinite(true_q)):
            out.sensor_truth[q] = true_q
    return out


def _scored(spec: StudySpec, sol, sc, name: str, run: int, full: bool, camera: CameraRun | None = None
            ) -> PassResult:
    """One pass's runs.csv row and series (with ``camera``, ``sol`` holds the exposures'
    records too, after its own: the pass is scored at its own records and georeferenced at
    those, :meth:`insim.navigation.ekf.Solution.split`)."""
    scored, at_exposures = (sol, None) if camera is None else sol.split()
    row, ser = metrics.run_metrics(scored, sc, spec.skip_s)
    verdict = consistency.consistency_verdict(scored, ser, spec.skip_s)
    row.update(model=name, seed=run, n_states=scored.model.n_states, base_seed=spec.seed,
               status=verdict.status, reason=verdict.reason)
    row["pass"] = scored.pass_name
    series = _series(scored, sc, ser, full, track=run == TRACK_RUN)
    if camera is not None:
        g = camera.geometry
        photo = scoring.score_pass(g, camera.truth, spec.camera, at_exposures, full)
        row.update(photo.row)
        series.photo_t_s, series.photo_strip = g.time - sc.time[0], g.strip
        series.photos = photo.photos.astype(np.float32)
        if full and photo.grid_errors is not None:
            series.photo_eo, series.photo_grid_err = photo.eo, photo.grid_errors.astype(np.float32)
            series.photo_pixels, series.photo_epsg = g.pixels[:-1], g.epsg
    return PassResult(row, series)


@dataclass
class CameraRun:
    """A run's camera: the flight's exposure ``geometry``, the run's ``truth`` there, and
    ``extra_index``, the IMU samples bracketing each exposure's recorded time, which the
    filter records as extra epoch records (:func:`insim.navigation.ekf.run`)."""

    geometry: scoring.Geometry
    truth: scoring.RunTruth
    extra_index: np.ndarray


_GEOMETRY: dict = {}
"""The exposure geometry of the flights of this process, by (trajectory, camera, skip):
like the exact increments, it depends on neither the seed nor the run."""


def geometry_for(spec: StudySpec) -> scoring.Geometry:
    """The exposure geometry of a camera study's flight (:func:`insim.analysis.georef.scoring.geometry`),
    computed once per process, and read from the disk cache when a command before computed
    it (:func:`insim.analysis.georef.scoring.cached_geometry`)."""
    key = (spec.scenario.trajectory, spec.camera, spec.skip_s)
    if key not in _GEOMETRY:
        if len(_GEOMETRY) >= 2:
            _GEOMETRY.clear()
        _GEOMETRY[key] = scoring.cached_geometry(
            lambda: scenario.trajectory_for(spec.scenario), spec.camera, spec.skip_s,
            repr(spec.scenario.trajectory), scenario.trajectory_source(spec.scenario))
    return _GEOMETRY[key]


def camera_run(spec: StudySpec, sc, run: int) -> CameraRun:
    """The camera of run ``run`` of a camera study: its exposures (their installation errors
    from the run's camera stream, :func:`insim.simulation.scenario.build_exposures`) at the
    flight's geometry, and the records the filter keeps for them."""
    g = geometry_for(spec)
    cam = spec.camera
    exposures = scenario.build_exposures(spec.scenario, spec.seed, run, cam.camera, cam.mount, cam.trigger,
                                         cam.installation)
    extra = np.unique(bracketing_indices(sc.time, g.time))
    return CameraRun(g, scoring.run_truth(g, exposures), extra)


def run_task(spec: StudySpec, run: int, models: list[str], full: bool) -> dict[str, RunResult]:
    """Realise run ``run`` (or load the replayed log) and run the given models on it: each
    model's :class:`~insim.experiments.results.RunResult`, with the smoothed pass when
    ``spec.smoother``; ``full`` keeps the figure series (see
    :class:`~insim.experiments.results.RunSeries`), run :data:`TRACK_RUN` the flown track.

    The truth and every model's records are at ``spec.rate_hz``; with a camera also at the
    IMU samples bracketing each exposure's recorded time, as epoch records (full covariance),
    so that the exterior orientation and its covariance come from the filter's (and the
    smoother's) own records (:func:`camera_run`); the pass is scored at the study's records.
    """
    if spec.replay is not None:
        from ..simulation.replay import replay_scenario

        sc = replay_scenario(spec.replay, spec.rate_hz)
    else:
        sc = scenario.build(spec.scenario, spec.seed, run, rate_hz=spec.rate_hz)
    out = {}
    ref = sc.reference   # its records are those of spec.rate_hz: computed once per run
    records = dict(record_index=ref.index, epoch=ref.epoch) if ref.epoch is not None else {}
    camera = camera_run(spec, sc, run) if spec.camera is not None else None
    if camera is not None:  # and the samples bracketing every exposure, with their covariance
        records["extra_index"] = camera.extra_index
    for name in models:
        sol = nav_filter.run(spec.models[name], sc.measurements, rate_hz=spec.rate_hz,
                             cov_every=spec.cov_every, smoother=spec.smoother, **records)
        forward = _scored(spec, sol, sc, name, run, full, camera)
        smoothed = _scored(spec, smoother.smooth(sol), sc, name, run, full, camera) if spec.smoother else None
        out[name] = RunResult(forward, smoothed)
        del sol
    return out
