"""What the runner stores for the figures: the flown track, and per quantity the estimate, sd and
truth by the one truth-to-block rule; and figures drawn from the stored results alone."""

import dataclasses

import numpy as np
import pytest
from hydra import compose, initialize_config_module

from insim.analysis import metrics
from insim.experiments import config, montecarlo, plots
from insim.navigation import ekf
from insim.simulation import replay, scenario, trajectory

SMALL = ["seeds=2", "trajectory.duration_s=240", "trajectory.lead_in_s=20", "imu.rate_hz=100",
         "metrics.skip_s=60", "progress=false", "n_jobs=1"]


@pytest.fixture(scope="module")
def spec():
    with initialize_config_module("insim.conf", version_base="1.3"):
        return config.validate(compose("config", overrides=SMALL))


@pytest.fixture(scope="module")
def stored(spec, tmp_path_factory):
    """A small study computed into a directory (results only, no tables or figures yet)."""
    out = tmp_path_factory.mktemp("study")
    montecarlo.execute(spec, out)
    return out


@pytest.fixture(scope="module")
def solved(spec):
    """Run 0 of the study's scenario and each paper model's solution and stored series."""
    sc = scenario.build(spec.scenario, spec.seed, 0)
    out = {}
    for name, model in spec.models.items():
        sol = ekf.run(model, sc.measurements, cov_every=spec.cov_every)
        _, ser = metrics.run_metrics(sol, sc, spec.skip_s)
        out[name] = sol, montecarlo._series(sol, sc, ser, full=True, track=False)
    return sc, out


@pytest.mark.parametrize("name", ["m6", "m12", "m15"])
def test_true_series_are_the_total_truth_of_each_quantity(solved, name):
    """true_<q> of the figures follows the one truth-to-block rule (metrics.true_sensor_state)
    and sums to the whole true sensor error, however the model splits it into blocks."""
    sc, by_model = solved
    sol, series = by_model[name]
    k = np.maximum(sol.record_index - 1, 0)
    errs = sc.reference.imu_errors
    for q, e in (("gyro_bias", errs.gyro), ("accel_bias", errs.accel)):
        np.testing.assert_allclose(series[f"true_{q}"], e.bias_const + e.bias_rw[k] + e.bias_gm[k],
                                   rtol=0, atol=1e-18)
        np.testing.assert_array_equal(series[f"est_{q}"], sol.estimate(q))
    np.testing.assert_array_equal(series["true_lever_arm"],
                                  np.broadcast_to(sc.reference.lever_arm_b, (len(k), 3)))
    has_scale = name != "m6"
    assert ("true_gyro_scale" in series) == has_scale and ("est_accel_scale" in series) == has_scale
    if has_scale:
        np.testing.assert_array_equal(series["true_gyro_scale"][-1], errs.gyro.scale)
        np.testing.assert_array_equal(series["true_accel_scale"][0], errs.accel.scale)


def test_a_split_quantity_sums_its_blocks(solved):
    """m15's gyro bias is two blocks: the stored estimate and sd are over both, and the true
    total is the sum of the blocks' truths (constant + random walk, and Gauss-Markov)."""
    sc, by_model = solved
    sol, series = by_model["m15"]
    model = sol.model
    rw, gm = model.slice("gyro_bias", "random_walk"), model.slice("gyro_bias", "gauss_markov")
    assert metrics.quantity_slices(model, "gyro_bias") == [rw, gm]
    var = sol.var[:, rw] + sol.var[:, gm]
    np.testing.assert_allclose(series["sd_gyro_bias"], np.sqrt(var), rtol=1e-15)
    truth = metrics.true_sensor_state(sol, sc, sol.record_index)
    k = np.maximum(sol.record_index - 1, 0)
    np.testing.assert_array_equal(truth[:, gm], sc.reference.imu_errors.gyro.bias_gm[k])
    with pytest.raises(KeyError, match="no accel_scale block"):
        metrics.quantity_total(by_model["m6"][0].model, truth, "accel_scale")


def test_run_zero_carries_the_flown_track(spec, stored):
    trajectory, exact = scenario.truth_for(spec.scenario)
    truth = scenario.truth_at(trajectory, exact.time, np.arange(0, len(exact.time), 100))
    for name in spec.models:
        s0 = montecarlo.load_result(montecarlo.run_path(stored, name, 0))["series"]
        s1 = montecarlo.load_result(montecarlo.run_path(stored, name, 1))["series"]
        np.testing.assert_array_equal(s0["track_lla"], truth.lla)  # 1 Hz of 100 Hz
        np.testing.assert_array_equal(s0["track_t_s"], truth.time - exact.time[0])
        assert "track_lla" not in s1 and "nav_err" in s0 and "nav_err" not in s1


def test_track_of_a_log_without_reference_is_its_gnss(solved):
    sc, _ = solved
    log_like = scenario.Scenario(None, 0, 0, sc.measurements, scenario.Reference())
    t, lla = metrics.flown_track(log_like)
    np.testing.assert_array_equal(t, sc.measurements.gnss.time - sc.time[0])
    np.testing.assert_array_equal(lla, sc.measurements.gnss.lla)


def test_figures_need_no_truth_rebuild(spec, stored, tmp_path, monkeypatch):
    """study_figures draws from the stored results alone: with the scenario caches empty and
    every way to rebuild a truth or re-read a log made to fail, it still draws the flight."""
    def forbidden(*args, **kwargs):
        raise AssertionError("a figure rebuilt the truth")

    scenario._cached_increments.cache_clear()
    scenario._trajectory.cache_clear()
    replay.replay_scenario.cache_clear()
    for module, name in [(scenario, "build"), (scenario, "truth_for"),
                         (scenario, "_cached_increments"), (scenario, "_increments"),
                         (scenario, "exact_imu"), (trajectory, "exact_imu"),
                         (replay, "replay_scenario"), (montecarlo, "run_task")]:
        monkeypatch.setattr(module, name, forbidden)
    tables = montecarlo.run_study(spec, stored)  # nothing missing: reads the stored results
    assert not (stored / "figures").exists()  # the runner draws no figures (spec.figures is on)
    written = plots.study_figures(spec, tables, tmp_path / "figures")
    names = {p.name for p in written}
    assert {"trajectory.png", "nees.png", "distributions.png", "position_error_models.png",
            "gyro_drift_models.png"} <= names
    assert all(p.stat().st_size > 10_000 for p in written)


def test_results_without_a_track_give_no_flight_figure(spec, stored, tmp_path):
    """Results stored by an older version (no track) are reused: no flight figure, no error."""
    tables = montecarlo.tables(spec, stored)
    for result in tables["results"].values():
        result["series"].pop("track_lla", None)
    written = plots.study_figures(dataclasses.replace(spec, figure_runs=0), tables, tmp_path)
    assert {p.name for p in written} == {"nees.png", "distributions.png"}
