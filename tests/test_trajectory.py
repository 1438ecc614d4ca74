import numpy as np
import pytest

from insim.base import earth, rotations
from insim.navigation import strapdown
from insim.simulation.survey import RampProfile, SurveyStrips
from insim.simulation.trajectory import (
    FileTrajectory,
    body_rates,
    exact_imu,
    write_trajectory_csv,
)


def test_ramp_profile_is_c2_and_integrates():
    p = RampProfile([(3.0, 0.0, 2.0), (5.0, 2.0, 2.0), (4.0, 2.0, -1.0)])
    t = np.linspace(0.0, 12.0, 120001)
    integ, rate, drate = p.evaluate(t)
    h = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(integ, h)[1:-1], rate[1:-1], atol=1e-6)
    np.testing.assert_allclose(np.gradient(rate, h)[1:-1], drate[1:-1], atol=1e-5)
    assert np.max(np.abs(np.diff(drate))) < 1e-3  # no jump in the derivative (C1 rate)
    assert integ[-1] == pytest.approx(3.0 * 1.0 + 5.0 * 2.0 + 4.0 * 0.5)


@pytest.fixture(scope="module")
def survey():
    return SurveyStrips(duration_s=900.0, lead_in_s=20.0, strip_length_m=3000.0)


def test_motion_is_self_consistent(survey):
    t = np.linspace(30.0, 880.0, 85001)
    h = t[1] - t[0]
    m = survey.motion(t)
    ned = earth.lla_difference_ned(m.lla, m.lla[0])
    # position derivative (in NED metres at the local radii) equals the velocity; position
    # between the 20 Hz quadrature nodes is cubic Hermite, whose derivative is good to
    # ~4e-5 m/s (a position error below 1e-6 m, not cumulative)
    vel_fd = np.gradient(m.lla, h, axis=0) / earth.ned_to_lla_matrix(m.lla)
    np.testing.assert_allclose(vel_fd[1:-1], m.vel_n[1:-1], atol=1e-4)
    # (central differences truncate ~3e-5 m/s^2 in the ramps at this step)
    np.testing.assert_allclose(np.gradient(m.vel_n, h, axis=0)[1:-1], m.acc_n[1:-1], atol=1e-4)
    rph_fd = np.gradient(np.unwrap(m.rph, axis=0), h, axis=0)
    np.testing.assert_allclose(rph_fd[1:-1], m.rph_rate[1:-1], atol=2e-5)
    assert np.ptp(ned[:, 0]) > 3000.0
    # coordinated turns: roll reaches the configured bank, speed stays 70 m/s
    assert np.degrees(np.abs(m.rph[:, 0]).max()) == pytest.approx(25.0, abs=1e-6)
    np.testing.assert_allclose(np.linalg.norm(m.vel_n, axis=1), 70.0, rtol=1e-12)


def test_strips_are_parallel_and_spaced(survey):
    lla0 = survey.motion(np.array([0.0])).lla[0]
    cross = []
    for a, b in survey.strip_times[:4]:
        m = survey.motion(np.linspace(a + 1, b - 1, 50))
        heading = np.degrees(m.rph[:, 2])
        assert np.ptp(np.unwrap(heading, period=360)) < 1e-6
        cross.append(earth.lla_difference_ned(m.lla, lla0)[:, 1].mean())
    np.testing.assert_allclose(np.diff(cross), 400.0, rtol=5e-3)


def test_wide_spacing_uses_racetrack_turns():
    tr = SurveyStrips(duration_s=700.0, lead_in_s=10.0, strip_spacing_m=3000.0, n_strips=3)
    lla0 = tr.motion(np.array([0.0])).lla[0]
    (a0, b0), (a1, b1) = tr.strip_times[:2]
    d = earth.lla_difference_ned(tr.motion(np.array([b0 - 1, a1 + 1])).lla, lla0)
    assert d[1, 1] - d[0, 1] == pytest.approx(3000.0, rel=5e-3)


def test_body_rates_level_turn_known_answer():
    # constant coordinated turn on the equator heading north at zero Earth rate effects:
    # the specific force magnitude is g / cos(bank) up to Coriolis and transport terms
    tr = SurveyStrips(duration_s=300.0, lead_in_s=5.0, lat_deg=0.0, pitch_trim_deg=0.0)
    a, b = tr.strip_times[0][1], tr.strip_times[1][0]
    m = tr.motion(np.linspace(a, b, 2000))
    steady = np.abs(np.degrees(m.rph[:, 0])) > 24.9999
    assert steady.sum() > 100
    m = tr.motion(np.linspace(a, b, 2000)[steady])
    omega, f = body_rates(m)
    g = earth.gravity(0.0, 1000.0)
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), g / np.cos(np.radians(25.0)), rtol=2e-3)
    turn_rate = g * np.tan(np.radians(25.0)) / 70.0
    np.testing.assert_allclose(np.linalg.norm(omega, axis=1), turn_rate, rtol=2e-3)


def _closure(truth):
    sol = strapdown.mechanize(truth.lla[0], truth.vel_n[0], rotations.euler_to_dcm(truth.rph[0]),
                              truth.dtheta, truth.dv, truth.dt)
    return np.linalg.norm(earth.lla_difference_ned(sol.lla, truth.lla), axis=1).max()


def test_zero_test_one_hour_survey_flight_closes_below_1cm():
    """Exact increments, no errors, no GNSS: 1 h at 250 Hz (issue 2: below 1 cm; measured
    1.9 mm, almost all of it the unstable vertical channel)."""
    truth = exact_imu(SurveyStrips(duration_s=3600.0), 250.0)
    assert _closure(truth) < 0.01


def test_file_trajectory_round_trip_and_zero_test(tmp_path):
    src = SurveyStrips(duration_s=900.0, lead_in_s=30.0, strip_length_m=3000.0)
    t = np.arange(0.0, 900.0 + 1e-9, 0.1)
    m = src.motion(t)
    path = tmp_path / "ref.csv"
    write_trajectory_csv(path, t, m.lla, m.vel_n, m.rph)
    tr = FileTrajectory(path)
    mm = tr.motion(t[10:-10])
    err = earth.lla_difference_ned(mm.lla, m.lla[10:-10])
    assert np.abs(err).max() < 1e-3
    truth = exact_imu(tr, 250.0)
    assert _closure(truth) < 0.10


@pytest.mark.parametrize(
    "content, message",
    [
        ("time_s,lat_deg\n0,1\n", r"ref.csv:1: header must be"),
        ("HEADER\n0,30,114,100,0,0,0,0,0,0\n0.1,30,114,100,0,0,0,0,0,x\n", r"ref.csv:3: not a number"),
        ("HEADER\n0,30,114,100,0,0,0,0,0,0\n0.1,30,114,100,0,0,0\n", r"ref.csv:3: expected 10"),
        ("HEADER\n" + "".join(f"{t},30,114,100,0,0,0,0,0,0\n" for t in [0, .1, .2, .2, .3, .4]),
         r"ref.csv:5: time does not increase"),
        ("HEADER\n" + "".join(f"{t},30,114,100,0,0,0,0,0,0\n" for t in [0, .1, .2, .5, .6, .7]),
         r"ref.csv:5: gap of 0.300 s"),
    ],
)
def test_bad_trajectory_files(tmp_path, content, message):
    from insim.simulation.trajectory import TRAJECTORY_COLUMNS

    path = tmp_path / "ref.csv"
    path.write_text(content.replace("HEADER", ",".join(TRAJECTORY_COLUMNS)))
    with pytest.raises(ValueError, match=message):
        FileTrajectory(path)


def test_missing_file_and_bad_parameters(tmp_path):
    with pytest.raises(ValueError, match="no such trajectory file"):
        FileTrajectory(tmp_path / "nope.csv")
    with pytest.raises(ValueError, match="`bank_deg`"):
        SurveyStrips(bank_deg=80)
    with pytest.raises(ValueError, match="`duration_s`"):
        SurveyStrips(duration_s=-1)
