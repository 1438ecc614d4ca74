"""Exposures: triggering along the strips at the forward overlap (none in turns), the strips
of a trajectory without a plan, and the per-run installation truth."""

import numpy as np
import pytest

from insim.base import earth
from insim.simulation import camera as cam
from insim.simulation import exposures as ex
from insim.simulation import phases, scenario
from insim.simulation.survey import SurveyStrips

CAM = cam.CameraSpec(0.1, 4e-6, 4000, 3000)


@pytest.fixture(scope="module")
def flight():
    return SurveyStrips(duration_s=700.0, strip_length_m=4000.0, n_strips=3, lead_in_s=30.0)


class _Unplanned:
    """A trajectory that does not know its strips (as a file trajectory)."""

    def __init__(self, inner):
        self.inner, self.start_time, self.end_time = inner, inner.start_time, inner.end_time

    def motion(self, t):
        return self.inner.motion(t)


def _ground_distance(lla):
    ned = earth.lla_difference_ned(lla[1:], lla[:-1])
    return np.hypot(ned[:, 0], ned[:, 1])


def test_exposures_along_strips_at_the_overlap_none_in_turns(flight):
    e = ex.simulate(flight, CAM, cam.CameraMount(), ex.TriggerSpec(0.6, terrain_height_m=100.0),
                    ex.InstallationSpec(), np.random.default_rng(1))
    assert len(e) > 10 and np.all(np.abs(e.rph[:, 0]) < 1e-9)  # wings level: no turn
    spans = phases.strip_spans(flight)
    assert np.all([np.any((spans[:, 0] <= t) & (t <= spans[:, 1])) for t in e.time])
    base = 0.4 * 3000 * 4e-6 * (1000.0 - 100.0) / 0.1  # (1 - overlap) * H * h / f
    for s in np.unique(e.strip):
        d = _ground_distance(e.lla[e.strip == s])
        np.testing.assert_allclose(d, base, rtol=1e-4)  # a latency-free run: jitter sd 0


def test_interval_trigger(flight):
    e = ex.simulate(flight, CAM, cam.CameraMount(), ex.TriggerSpec(interval_s=2.5),
                    ex.InstallationSpec(), np.random.default_rng(1))
    for s in np.unique(e.strip):
        np.testing.assert_allclose(np.diff(e.time[e.strip == s]), 2.5, rtol=1e-12)


def test_strips_of_an_unplanned_trajectory_are_found_from_the_roll(flight):
    found = phases.strip_spans(_Unplanned(flight), margin_s=0.0)
    planned = phases.strip_spans(flight, margin_s=0.0)
    planned = planned[planned[:, 1] - planned[:, 0] >= 20.0]  # a strip cut by the end is too short
    assert len(found) == len(planned) >= 3
    # the lead-in joins the first strip; the roll-in and roll-out begin within a sample
    np.testing.assert_allclose(found[:, 1], planned[:, 1], atol=1.5)
    np.testing.assert_allclose(found[1:, 0], planned[1:, 0], atol=1.5)


def test_installation_errors_seeded_fixed_and_latency(flight):
    spec = ex.InstallationSpec(latency_s=0.01, jitter_sd_s=1e-4)
    a = ex.simulate(flight, CAM, cam.CameraMount(), ex.TriggerSpec(), spec, np.random.default_rng(5))
    b = ex.simulate(flight, CAM, cam.CameraMount(), ex.TriggerSpec(), spec, np.random.default_rng(5))
    np.testing.assert_array_equal(a.true_time, b.true_time)
    np.testing.assert_allclose(a.true_time - a.time, 0.01 + a.errors.jitter_s, atol=1e-12)
    assert 0 < np.std(a.errors.jitter_s) < 3e-4
    fixed = ex.InstallationSpec(boresight_error_rad=(1e-4, 0.0, 0.0), latency_s=0.01, jitter_sd_s=1e-4)
    c = ex.simulate(flight, CAM, cam.CameraMount(), ex.TriggerSpec(), fixed, np.random.default_rng(5))
    np.testing.assert_array_equal(c.errors.boresight_error_rad, [1e-4, 0.0, 0.0])
    np.testing.assert_array_equal(c.errors.lever_arm_error_m, a.errors.lever_arm_error_m)  # same draws
    np.testing.assert_array_equal(c.errors.jitter_s, a.errors.jitter_s)
    np.testing.assert_allclose(c.true_mount.boresight_rad, [1e-4, 0.0, 0.0], atol=1e-16)


def test_camera_stream_leaves_the_run_streams_alone():
    before = [g.standard_normal(4) for g in scenario.streams(3, 7)]
    cam_draw = scenario.camera_stream(3, 7).standard_normal(4)
    after = [g.standard_normal(4) for g in scenario.streams(3, 7)]
    for x, y in zip(before, after, strict=True):
        np.testing.assert_array_equal(x, y)
        assert not np.allclose(x, cam_draw)


@pytest.mark.parametrize("kw, name", [({"forward_overlap": 0.99}, "forward_overlap"),
                                      ({"interval_s": 0.0}, "interval_s"),
                                      ({"interval_s": 0.5 * ex.MIN_INTERVAL_S}, "interval_s"),
                                      ({"terrain_height_m": np.nan}, "terrain_height_m")])
def test_trigger_spec_refuses_bad_values(kw, name):
    with pytest.raises(ValueError, match=f"`{name}`"):
        ex.TriggerSpec(**kw)


@pytest.mark.parametrize("kw, name", [({"boresight_sd_rad": (0.0, -1e-5, 0.0)}, "boresight_sd_rad"),
                                      ({"boresight_error_rad": (0.0, 0.0)}, "boresight_error_rad"),
                                      ({"lever_arm_sd_m": np.inf}, "lever_arm_sd_m"),
                                      ({"jitter_sd_s": -1.0}, "jitter_sd_s")])
def test_installation_spec_refuses_bad_values(kw, name):
    with pytest.raises(ValueError, match=f"`{name}`"):
        ex.InstallationSpec(**kw)


def test_terrain_above_the_flight_is_refused(flight):
    with pytest.raises(ValueError, match="`terrain_height_m`"):
        ex.trigger_times(flight, CAM, cam.CameraMount(), ex.TriggerSpec(terrain_height_m=1500.0))
