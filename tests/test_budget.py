"""Error budget (insim.analysis.budget): sources, the linear covariance analysis (the
contributions add up to the total, a matched model reproduces the filter's own P), and its
agreement with the Monte Carlo ablation."""

import dataclasses

import numpy as np
import pytest

from insim.analysis import budget
from insim.analysis.budget import covariance as cv
from insim.analysis.budget import sources as so
from insim.base import sensors
from insim.navigation import ekf
from insim.navigation import error_state as es
from insim.simulation import gnss
from insim.simulation import scenario as S

IMU = sensors.imu_grade("tactical")
"""The tactical preset (conf/imu/tactical.yaml) in SI: no accelerometer Gauss-Markov part,
so m15 is the matched model."""
NAV_SD = (0.1, 0.1, 0.1, 0.05, 0.05, 0.05, 1.7e-4, 1.7e-4, 8.7e-4)
LEVER = (0.3, 0.1, -1.2)
RATE, COV_EVERY = 100.0, 10  # a 100 Hz IMU, P propagated at 10 Hz as the EKF's default


def _spec(duration_s, **gnss_kw):
    traj = S.TrajectorySpec("survey_strips", (("duration_s", float(duration_s)),))
    return S.ScenarioSpec(traj, RATE, IMU, gnss.GnssSpec(lever_arm_b=LEVER, **gnss_kw), NAV_SD, 0.02)


def _model(name):
    return es.build_model(name, es.PAPER_MODELS[name], IMU, NAV_SD, 0.02)


@pytest.fixture(scope="module")
def short():
    """330 s of survey flight (a strip, a teardrop turn, part of the next strip)."""
    return _spec(330.0)


# -- sources -------------------------------------------------------------------------------
@pytest.mark.e2e
def test_only_keeps_one_source_and_the_filter_r():
    spec = _spec(330.0, gm_sd_ned=(0.01, 0.01, 0.02))
    assert so.active_sources(spec) == [s for s in so.SOURCES if s != "accel_gm"]
    for s in so.active_sources(spec):
        assert so.active_sources(so.only(spec, s)) == [s]
        assert so.magnitude(so.only(spec, s), s) == so.magnitude(spec, s)
    off = so.only(spec, "gyro_gm")
    assert max(off.gnss.sd_ned) == so.OFF_SD_M and off.imu.gyro.gm_tau == IMU.gyro.gm_tau
    # the ablated run keeps the filter's R and carries (almost) no GNSS noise
    sc = budget.ablated_scenario(spec, "gyro_gm", 3, 0)
    assert np.all(sc.measurements.gnss.sd_ned == spec.gnss.sd_ned)
    full = S.build(spec, 3, 0, rate_hz=10)
    assert np.array_equal(sc.reference.imu_errors.gyro.bias_gm, full.reference.imu_errors.gyro.bias_gm)
    bad = dataclasses.replace(spec, imu=sensors.ImuSpec(dataclasses.replace(IMU.gyro, misalign_sd=1e-4),
                                                        IMU.accel))
    with pytest.raises(ValueError, match="misalign_sd"):
        budget.covariance_budget(_model("m12"), bad)
    with pytest.raises(ValueError, match="unknown error source"):
        so.only(spec, "gyro_bogus")


def test_generator_inverts_the_filter_transition(rng):
    """``generator`` recovers A from Phi = I + A + A^2 / 2 (to 1e-12 of its largest entry)
    for an error-state-like A: a nilpotent chain plus small terms."""
    n = 12
    A = np.zeros((n, n))
    A[0:3, 3:6] = 0.1 * np.eye(3)
    A[3:6, 6:9] = rng.standard_normal((3, 3))
    A[6:9, 9:12] = -0.1 * np.eye(3)
    A += 1e-5 * rng.standard_normal((n, n))
    Phi = np.eye(n) + A + A @ A / 2
    assert np.max(np.abs(cv.generator(Phi) - A)) < 1e-12 * np.max(np.abs(A))


def test_boundaries_follow_the_ekf_rule():
    b = cv.boundaries(100, [0, 37, 40, 100], 25)
    assert b.tolist() == [0, 25, 37, 40, 65, 90, 100]


# -- linear covariance analysis ------------------------------------------------------------
@pytest.fixture(scope="module")
def matched(short):
    return cv.covariance_budget(_model("m15"), short, cov_every=COV_EVERY)


@pytest.mark.e2e
def test_contributions_add_up_to_the_total():
    """m12 against a truth with every source, the GNSS Gauss-Markov error included: the
    per-source covariances, each propagated alone with the same gains, add up to the
    covariance propagated with everything on (to 1e-9 relative: round-off), for every
    navigation variance at every record and for the whole augmented covariance at the end."""
    spec = _spec(330.0, gm_sd_ned=(0.01, 0.01, 0.02))
    b = cv.covariance_budget(_model("m12"), spec, cov_every=COV_EVERY)
    assert b.sources == so.active_sources(spec) and "gnss_gm" in b.sources
    assert np.max(np.abs(b.nav_var.sum(0) / b.total_nav_var - 1)[1:]) < 1e-9
    d = np.sqrt(np.diag(b.total_P_end))
    assert np.max(np.abs(b.P_end.sum(0) - b.total_P_end) / np.outer(d, d)) < 1e-9
    assert np.allclose(b.mse.sum(0), b.total_mse, rtol=1e-9)
    # every source contributes something to the position error
    assert np.all(b.summary()["end"][:, 0] > 0)


@pytest.mark.e2e
def test_matched_model_reproduces_the_filters_covariance(matched, short):
    """m15 against its own model (the tactical truth: turn-on bias + random walk + Gauss-
    Markov gyro drift, no accelerometer Gauss-Markov part, R and P0 as the truth): the true
    covariance of the filter's error state S P S^T equals the filter's P_f (to 1e-8 of the
    sds: round-off), at the end and for the navigation variances at every record; and the
    analysis's P_f is the EKF's own P of a run on that truth within 1 % (the EKF linearises
    at its estimate, the analysis at the truth: measured 0.15 % at most)."""
    b = matched
    Pt, Pf = b.true_filter_covariance(), b.filter_P_end
    d = np.sqrt(np.diag(Pf))
    assert np.max(np.abs(Pt - Pf) / np.outer(d, d)) < 1e-8
    assert np.max(np.abs(b.total_nav_var / b.filter_nav_var - 1)[1:]) < 1e-8
    sc = S.build(short, 5, 0, rate_hz=10)
    sol = ekf.run(_model("m15"), sc.measurements, rate_hz=10, cov_every=COV_EVERY)
    assert np.array_equal(sol.record_index, b.record_index)
    assert np.max(np.abs(b.filter_nav_var / sol.var[:, :9] - 1)[1:]) < 0.01


@pytest.mark.e2e
def test_mis_modelled_filter_differs_from_its_claim(short):
    """m6 has no scale-factor states: against the truth with scale factors its true position
    MSE exceeds what it claims by more than 5 % at the end (it is 40 % here: a test that the
    analysis is not the filter's P under another name)."""
    b = cv.covariance_budget(_model("m6"), short, cov_every=COV_EVERY)
    s = b.summary()
    assert s["total_end"][0] > 1.05 * s["filter_end"][0]


# -- agreement with the Monte Carlo ablation -----------------------------------------------
AGREE_SOURCES = ["gyro_gm", "gnss_white", "accel_scale"]
AGREE_SEEDS = 40
AGREE_LEVEL = 0.999


@pytest.fixture(scope="module")
def agreement_case():
    """m12 on 600 s of flight (two strips and a turn) against three sources of which one is
    mis-modelled (the gyro Gauss-Markov drift, which m12 lumps into its random walk): the
    covariance budget and a 40-run ablation."""
    spec = _spec(600.0)
    models = {"m12": _model("m12")}
    b = {"m12": cv.covariance_budget(models["m12"], spec, AGREE_SOURCES, cov_every=COV_EVERY)}
    mc = budget.ablate(spec, models, AGREE_SOURCES, AGREE_SEEDS, seed=11, cov_every=COV_EVERY,
                         skip_s=120.0)
    return b, mc


@pytest.mark.e2e
def test_covariance_budget_lies_inside_the_monte_carlo_intervals(agreement_case):
    """Every source, quantity and statistic (end of flight, mean over the flight after
    120 s): the covariance MSE inside the 99.9 % BCa interval of the 40-run MSE. Bound: 24
    comparisons at 0.1 % each, so a correct budget fails with at most 2.4 % (Bonferroni) for
    a fresh seed; the intervals are +-15 to +-50 % of the MSE, so a source off by a factor 2
    fails (next test)."""
    b, mc = agreement_case
    df = budget.agreement(b, mc, 120.0, level=AGREE_LEVEL)
    assert len(df) == len(AGREE_SOURCES) * 2 * 4
    assert df.inside.all(), df.loc[~df.inside, ["source", "stat", "quantity", "discrepancy"]]


@pytest.mark.e2e
def test_agreement_detects_a_wrong_budget(agreement_case):
    """The same comparison with a budget wrong by a factor 2 (or 1/2) in one source fails
    for that source: the test above can fail."""
    b, mc = agreement_case
    for factor in (2.0, 0.5):
        wrong = dataclasses.replace(b["m12"], nav_var=b["m12"].nav_var * factor,
                                    att_cov=b["m12"].att_cov * factor)
        df = budget.agreement({"m12": wrong}, mc, 120.0, level=AGREE_LEVEL)
        assert not df[df.stat == "mean"].inside.all()
