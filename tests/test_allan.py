"""Allan-variance fit of IMU noise from a static record (insim.analysis.allan).

Statistical tests are seeded; each states its bound. The recovery tests simulate static
records of every noisy preset of conf/imu at a low rate (1-10 Hz): the Allan terms are
densities and do not depend on the rate, and the long records the random walks need stay
small (under 1.1 million samples each).
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import stats

from insim.analysis import allan
from insim.base import sensors, units
from insim.experiments import cli
from insim.formats import logs
from insim.simulation import imu

allantools = pytest.importorskip("allantools")

ROOT = Path(__file__).resolve().parents[1]


# --- the model and the statistics of the estimates ------------------------------------------
def test_gauss_markov_allan_variance_closed_form():
    """The Gauss-Markov term equals (4 D(T) - D(2T)) / (2 T^2) from the structure function
    D(s) = 2 sigma^2 tau^2 (s/tau - 1 + e^{-s/tau}) (to rounding, 1e-9), its limits
    q_c T/3 (T << tau) and 2 sigma^2 tau/T (T >> tau) within 1e-3, the series branch joins
    the closed form at T/tau = 0.01 within 1e-12, and the whole model equals
    insim.simulation.imu.allan_variance_model (1e-10: its closed form loses digits to
    cancellation as T/tau -> 0, ours switches to the series)."""
    sigma, tau = 0.7, 40.0
    T = np.geomspace(0.5, 4000.0, 60)

    def D(s):
        return 2 * sigma**2 * tau**2 * (s / tau - 1 + np.exp(-s / tau))

    gm = allan.avar_terms(T, 0.0, 0.0, sigma, tau)["gm"]
    np.testing.assert_allclose(gm, (4 * D(T) - D(2 * T)) / (2 * T**2), rtol=1e-9)
    assert allan.avar_terms([1e-3], 0, 0, sigma, tau)["gm"][0] == pytest.approx(
        2 * sigma**2 / tau * 1e-3 / 3, rel=1e-3)
    assert allan.avar_terms([1e6], 0, 0, sigma, tau)["gm"][0] == pytest.approx(
        2 * sigma**2 * tau / 1e6, rel=1e-3)
    x = np.array([0.01 * (1 - 1e-12), 0.01])
    shape = allan.model._gm_shape(x * tau, tau)
    assert shape[0] == pytest.approx(shape[1], rel=1e-12)
    spec = sensors.SensorSpec(white=0.3, rw=0.02, gm_sd=sigma, gm_tau=tau)
    np.testing.assert_allclose(allan.avar_model(T, 0.3, 0.02, sigma, tau),
                               imu.allan_variance_model(T, spec, 0.01), rtol=1e-10)


def test_covariance_of_the_estimates_matches_monte_carlo():
    """The model covariance of the overlapping Allan-variance estimates (avar_covariance)
    against 300 simulated records x 3 axes of white noise + random walk + Gauss-Markov
    (4000 samples, 11 cluster sizes 1..800): the means within 4 %, the variances within
    20 % and every correlation within 0.12. The Monte Carlo's own relative sd of a variance
    is about sqrt(2/900) x (kurtosis) ~ 5-7 %, of a correlation (1 - r^2)/30 <= 0.033."""
    n, dt = 4000, 1.0
    spec = sensors.SensorSpec(white=1.0, rw=0.02, gm_sd=0.3, gm_tau=30.0)
    m = np.array([1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 800])
    est = []
    for r in range(300):
        err = imu.draw_errors(spec, n, dt, np.random.default_rng(r))
        meas = imu.corrupt(np.zeros((n, 3)), err, spec, dt, np.random.default_rng(10_000 + r))
        x = np.vstack([np.zeros((1, 3)), np.cumsum(meas, axis=0)])
        est.append([np.mean((x[2 * k:] - 2 * x[k:-k] + x[:-2 * k]) ** 2, axis=0) / (2 * k**2 * dt**2)
                    for k in m])
    e = np.asarray(est).transpose(0, 2, 1).reshape(-1, len(m))
    S = allan.avar_covariance(m, n + 1, dt, spec.white, spec.rw, spec.gm_sd, spec.gm_tau)
    model = allan.avar_model(m * dt, spec.white, spec.rw, spec.gm_sd, spec.gm_tau)
    np.testing.assert_allclose(e.mean(axis=0), model, rtol=0.04)
    np.testing.assert_allclose(e.var(axis=0), np.diag(S), rtol=0.20)
    corr_model = S / np.sqrt(np.outer(np.diag(S), np.diag(S)))
    assert np.max(np.abs(np.corrcoef(e.T) - corr_model)) < 0.12


@pytest.mark.parametrize("params", [(0.8, 0.05, 0.6, 15.0), (0.0, 0.0, 1.0, 2000.0)])
def test_covariance_quadrature_matches_the_exact_double_sum(params):
    """avar_covariance sums C(l)^2 over the lags by Gauss-Legendre between the kinks and a
    factorised Gauss-Markov tail; against the plain sum over every integer lag of the nine
    terms of the phase's generalised covariance (3000 samples, cluster sizes 1-600; all three
    terms, and a Gauss-Markov term alone whose time is longer than the record): within
    1e-4 for every pair (it is 2e-5)."""
    n, dt = 3000, 0.5
    m = np.array([1, 3, 10, 40, 150, 600])
    got = allan.avar_covariance(m, n + 1, dt, *params)
    exact = np.empty_like(got)
    d = np.array([1.0, -2.0, 1.0])
    for a, ma in enumerate(m):
        for b, mb in enumerate(m):
            Ma, Mb = n + 1 - 2 * ma, n + 1 - 2 * mb
            lag = np.arange(-(Ma - 1), Mb).astype(float)
            C = sum(d[i] * d[j] * allan.model._phase_gcov((lag + j * mb - i * ma) * dt, *params)
                    for i in range(3) for j in range(3))
            count = np.clip(np.minimum(Ma, Mb - lag) - np.maximum(0, -lag), 0, None)
            exact[a, b] = 2 * np.sum(count * C**2) / (4 * ma**2 * mb**2 * dt**4 * Ma * Mb)
    np.testing.assert_allclose(got, exact, rtol=1e-4)


@pytest.mark.parametrize("alpha, white, rw", [(0, 1.0, 0.0), (-2, 0.0, 1.0)])
def test_model_edf_agrees_with_greenhall(alpha, white, rw):
    """For pure white noise (alpha 0) and a pure random walk (alpha -2) the model edf
    2 AVAR^2 / Var is Greenhall's (allantools.edf_greenhall) within 15 % at every cluster
    size from 2 samples (his approximation: up to 12 % off for white noise at 3-6 samples,
    where the Monte Carlo of the test above sides with the model), within 3.5 % from 30
    samples and 1 % from 100; a Gauss-Markov term looks like a random walk far below its time and like white
    noise far above it (within 2 %)."""
    n = 200_000
    m = allan.cluster_sizes(n)
    var = allan.avar_covariance(m, n + 1, 1.0, white, rw, diagonal=True)
    edf = 2 * allan.avar_model(m * 1.0, white, rw) ** 2 / var
    g = allan.greenhall_edf(m, n + 1, alpha)
    ratio = edf / g
    assert np.all(np.abs(ratio[m >= 2] - 1) < 0.15), ratio
    assert np.all(np.abs(ratio[m >= 30] - 1) < 0.035), ratio
    assert np.all(np.abs(ratio[m >= 100] - 1) < 0.01), ratio
    if alpha == -2:  # GM with tau far above the cluster sizes: a random walk
        v = allan.avar_covariance(m, n + 1, 1.0, 0.0, 0.0, 1.0, 1e8, diagonal=True)
        e = 2 * allan.avar_model(m * 1.0, 0, 0, 1.0, 1e8) ** 2 / v
        np.testing.assert_allclose(e[m >= 30], g[m >= 30], rtol=0.02)
    else:  # GM with tau far below: white noise
        v = allan.avar_covariance(m, n + 1, 1.0, 0.0, 0.0, 1.0, 0.5, diagonal=True)
        e = 2 * allan.avar_model(m * 1.0, 0, 0, 1.0, 0.5) ** 2 / v
        np.testing.assert_allclose(e[m >= 300], g[m >= 300], rtol=0.02)


def test_allan_deviation_is_allantools_oadev_of_the_rates(rng):
    """allan_curve is allantools' overlapping Allan deviation of increments * fs as
    frequency data (to rounding), which is the phase form sum(increments) (1e-10)."""
    x = rng.standard_normal((5000, 3)) * 1e-4 + 0.01
    c = allan.allan_curve(x, 100.0, "gyro")
    _, ad, _, _ = allantools.oadev(x[:, 1] * 100.0, rate=100.0, data_type="freq", taus=c.tau)
    np.testing.assert_allclose(c.adev[:, 1], ad, rtol=1e-10)
    phase = np.concatenate([[0.0], np.cumsum(x[:, 2] - x[:, 2].mean())])
    _, ad2, _, _ = allantools.oadev(phase, rate=100.0, data_type="phase", taus=c.tau)
    np.testing.assert_allclose(c.adev[:, 2], ad2, rtol=1e-10)


@pytest.mark.e2e
def test_white_noise_allan_deviation_matches_its_density():
    """Pure white noise of density N = 0.1 deg/sqrt(h) at 100 Hz for 1 h (seed 3): N/sqrt(T)
    lies inside the 95 % chi-square band (edf of the fitted model) at no fewer than 90 % of
    the cluster times x axes and inside the 99.9 % band at all of them (each band misses
    with probability 5 %, and neighbouring cluster times are correlated, so a few misses
    come together); the fit finds N within 0.6 % on every axis (its sd is ~0.15 %) and its
    interval holds it on at least two of the three, with no random walk or Gauss-Markov
    term resolved (intervals reaching 0)."""
    N = 0.1 * units.DEG_PER_SQRT_H
    spec = sensors.ImuSpec(sensors.SensorSpec(white=N),
                           sensors.SensorSpec(white=0.01 * units.M_PER_S_PER_SQRT_H))
    rec = allan.simulate_static(spec, 100.0, 3600, np.random.default_rng(3))
    fit = allan.fit_record(rec).gyro
    truth = N / np.sqrt(fit.curve.tau)
    lo, hi = fit.curve.band(0.95)
    inside = (lo <= truth[:, None]) & (truth[:, None] <= hi)
    assert inside.mean() >= 0.90, inside.mean()
    lo3, hi3 = fit.curve.band(0.999)
    assert np.all((lo3 <= truth[:, None]) & (truth[:, None] <= hi3))
    held = 0
    for a in fit.axes:
        assert a.white == pytest.approx(N, rel=0.006)
        w_lo, w_hi = a.interval("white")
        held += w_lo <= N <= w_hi
        assert a.interval("rw")[0] == 0.0 and a.interval("gm_sd")[0] == 0.0
    assert held >= 2  # 95 % intervals of independent axes: P(two or three misses) = 0.7 %


# --- recovery of the presets -------------------------------------------------------------
RECORDS = {  # preset: (hours, rate_hz); the records are 9-30 times the cluster time where the
    # rate random walk overtakes the other terms (about 5 h tactical, 10 h navigation, 3.5 h mems)
    "tactical": (100.0, 2.0),
    "navigation": (300.0, 1.0),
    "mems": (30.0, 10.0),
}
SEED = 1


@pytest.fixture(scope="module")
def fits():
    out = {}
    for name, (hours, rate) in RECORDS.items():
        spec = allan.preset_spec(allan.read_preset(allan.PRESET_DIR / f"{name}.yaml"))
        rec = allan.simulate_static(spec, rate, hours * 3600, np.random.default_rng(SEED))
        out[name] = (spec, allan.fit_record(rec))
    return out


MAX_MISSES = 3
"""Misses allowed of the 18 checks of a preset (6 axes x white, rw, gm_sd) whose truth is
not 0: the axes are independent, so with exact 95 % intervals the misses are binomial
(18, 0.05), and P(more than 3) = 1.1 %."""


@pytest.mark.e2e
@pytest.mark.parametrize("name", list(RECORDS))
def test_fit_recovers_the_preset_within_its_intervals(fits, name):
    """Per axis, ARW/VRW, rate random walk and Gauss-Markov sd of the preset inside their
    95 % intervals (at most MAX_MISSES misses over the preset's non-zero terms), ARW/VRW
    within 1 % (they are resolved to ~0.1 %), and the Gauss-Markov time, where identified,
    inside its interval or within a factor 2. A term the preset sets to 0 (the tactical and
    navigation accelerometers' Gauss-Markov sd) has an interval reaching 0 on all but at most
    one axis (a false detection is the 2.5 % upper tail of a term's test, a few per cent with
    the free time: two of three is below 1 %), and the triad's value is 0 or its interval
    reaches 0."""
    spec, fit = fits[name]
    misses, false_detections, checks = [], [], 0
    for kind in allan.KINDS:
        true = getattr(spec, kind)
        s = fit.sensor(kind)
        for axis, a in zip(allan.AXES, s.axes, strict=True):
            assert a.white == pytest.approx(true.white, rel=0.01), (kind, axis)
            for term in ("white", "rw", "gm_sd"):
                t = getattr(true, term)
                lo, hi = a.interval(term)
                if t > 0:
                    checks += 1
                    if not lo <= t <= hi:
                        misses.append((kind, axis, term, t, a.value(term), lo, hi))
                elif lo > 0:
                    false_detections.append((kind, axis, term, a.value(term), lo, hi))
            if true.gm_sd > 0 and a.gm_identified:
                lo, hi = a.interval("gm_tau")
                assert lo <= true.gm_tau <= hi or 0.5 < a.gm_tau / true.gm_tau < 2, (kind, axis, a.gm_tau)
        for term in ("rw", "gm_sd"):
            if getattr(true, term) == 0:
                assert s.combined(term)[1] == 0.0, (kind, term, s.combined(term))
    assert len(misses) <= MAX_MISSES, misses
    assert len(false_detections) <= 1, false_detections
    assert checks == sum(3 * (getattr(spec, k).white > 0) + 3 * (getattr(spec, k).rw > 0)
                         + 3 * (getattr(spec, k).gm_sd > 0) for k in allan.KINDS)


def test_ideal_imu_gives_zero_noise():
    """The ideal preset (no errors): every fitted sd below 1e-9 of the tactical grade's
    (rounding only) and the preset written with zeros."""
    spec = allan.preset_spec(allan.read_preset(allan.PRESET_DIR / "ideal.yaml"))
    rec = allan.simulate_static(spec, 50.0, 600.0, np.random.default_rng(0))
    fit = allan.fit_record(rec)
    for kind, scale in (("gyro", 0.02 * units.DEG_PER_SQRT_H), ("accel", 0.03 * units.M_PER_S_PER_SQRT_H)):
        for a in fit.sensor(kind).axes:
            assert a.white < 1e-9 * scale
            assert a.rw < 1e-9 * scale and a.gm_sd < 1e-9 * scale
    p = allan.preset(fit)
    assert p["gyro"]["arw_deg_per_sqrt_h"] < 1e-9 and p["accel"]["vrw_m_per_s_per_sqrt_h"] < 1e-9


# --- the preset file -------------------------------------------------------------------------
@pytest.mark.e2e
def test_written_yaml_loads_as_an_imu_preset(fits, tmp_path):
    """The written imu_fit.yaml is an imu preset of insim: composed as imu=imu_fit from a
    --config-dir and validated by the configuration code, it gives the fitted noise (with the
    rate of the YAML) and, with base=tactical, the tactical preset's bias and scale keys;
    every key of the preset is a datasheet key of conf/imu/tactical.yaml's schema."""
    spec, fit = fits["tactical"]
    base = allan.read_preset(allan.PRESET_DIR / "tactical.yaml")
    path = allan.write_preset(tmp_path / "imu" / "imu_fit.yaml", fit, base=base, rate_hz=200.0,
                              base_name="tactical")
    text = path.read_text()
    assert "  bias_deg_per_h: 0.1\n" in text and "# misalign_arcsec: not identifiable" in text
    study = cli.compose_spec(["imu=imu_fit"], config_dir=str(tmp_path))
    assert study.scenario.imu_rate_hz == 200.0
    got = study.scenario.imu
    p = allan.preset(fit, base, 200.0)
    assert got == allan.preset_spec(p)
    assert got.gyro.bias_sd == spec.gyro.bias_sd and got.accel.scale_sd == spec.accel.scale_sd
    assert got.gyro.white == pytest.approx(fit.gyro.combined("white")[0], rel=1e-3)
    for kind in allan.KINDS:
        known = {k for k, _ in sensors.DATASHEET_KEYS[kind].values()}
        assert set(p[kind]) <= known
    # without a base: the unidentifiable keys are comments, their values the schema's 0
    path2 = allan.write_preset(tmp_path / "imu" / "imu_fit2.yaml", fit)
    assert "# bias_deg_per_h: not identifiable from a static log" in path2.read_text()
    got2 = cli.compose_spec(["imu=imu_fit2"], config_dir=str(tmp_path)).scenario.imu
    assert got2.gyro.bias_sd == 0.0 and got2.gyro.rw == pytest.approx(fit.gyro.combined("rw")[0], rel=1e-3)
    assert yaml.safe_load(path2.read_text()) == allan.preset(fit)


# --- bad input -------------------------------------------------------------------------------
def _static(n, rate=100.0, seed=0):
    spec = allan.preset_spec(allan.read_preset(allan.PRESET_DIR / "tactical.yaml"))
    return allan.simulate_static(spec, rate, n / rate, np.random.default_rng(seed))


def test_too_short_a_record_is_refused():
    rec = _static(500)
    with pytest.raises(ValueError, match=r"^record too short for an Allan fit: 500 samples") as e:
        allan.fit_record(rec)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("what, message", [
    ("turn", r"^not a static record: the 1-s mean gyro rate departs from the record's mean by 9.75 deg/s"),
    ("shake", r"^not a static record: the 1-s mean specific force departs"),
    ("free fall", r"^not a static record: the mean specific force is 0 m/s\^2"),
])
def test_a_moving_record_is_refused(what, message):
    rec = _static(20_000)
    dtheta, dv, dt = rec.dtheta.copy(), rec.dv.copy(), 1 / rec.fs
    if what == "turn":  # a 10 deg/s turn about z for 5 s
        dtheta[5000:5500, 2] += 10 * units.DEG * dt
    elif what == "shake":  # 2 m/s^2 forward for 3 s
        dv[8000:8300, 0] += 2.0 * dt
    else:
        dv[:] = 0.0
    with pytest.raises(ValueError, match=message) as e:
        allan.fit_static(dtheta, dv, rec.fs)
    assert "\n" not in str(e.value)


def test_a_moving_log_is_refused_when_read(tmp_path):
    """A survey flight's exact IMU log read through read_table: refused as not static."""
    from insim.simulation.survey import SurveyParams, SurveyStrips
    from insim.simulation.trajectory import exact_imu

    truth = exact_imu(SurveyStrips(SurveyParams(duration_s=300.0)), 100.0)
    path = tmp_path / "flight.txt"
    logs.write_table(path, "imu", np.column_stack([truth.time[1:], truth.dtheta, truth.dv]))
    with pytest.raises(ValueError, match=r"^not a static record: ") as e:
        allan.fit_log(path)
    assert "\n" not in str(e.value)


@pytest.mark.e2e
def test_a_static_log_round_trip(tmp_path):
    """A static record written as an IMU table (text and CSV) reads back and fits as the
    record itself (the table keeps 15 significant digits: estimates within 1e-6)."""
    rec = _static(8_000, rate=50.0, seed=2)
    direct = allan.fit_record(rec)
    for name in ("static.txt", "static.csv"):
        path = tmp_path / name
        logs.write_table(path, "imu", np.column_stack([rec.time, rec.dtheta, rec.dv]))
        got = allan.fit_log(path)
        assert got.fs == pytest.approx(50.0, rel=1e-9) and got.n == rec.dtheta.shape[0]
        for kind in allan.KINDS:
            for a, b in zip(got.sensor(kind).axes, direct.sensor(kind).axes, strict=True):
                assert a.white == pytest.approx(b.white, rel=1e-6)


# --- the study -----------------------------------------------------------------------------
def _study():
    spec = importlib.util.spec_from_file_location("allan_study", ROOT / "studies" / "allan.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.e2e
def test_study_writes_its_run_directory(tmp_path, capsys):
    """studies/allan.py on a simulated tactical record (5 h at 2 Hz) and on a 20-min record
    at 50 Hz as a log: every output file, the tables' columns, the truth column when
    simulated, the preset validated, and a console summary."""
    study = _study()
    out = tmp_path / "sim"
    study.main(["preset=tactical", "hours=5", "rate_hz=2", "seed=4", f"out={out}"])
    for f in ("allan.csv", "fit.csv", "fit.md", "imu_fit.yaml", "figures/allan_gyro.png",
              "figures/allan_accel.png"):
        assert (out / f).is_file(), f
    import pandas as pd

    fit = pd.read_csv(out / "fit.csv")
    assert list(fit.columns) == ["sensor", "parameter", "axis", "estimate", "lo95", "hi95", "identified",
                                 "truth"]
    assert set(fit.axis) == {"x", "y", "z", "xyz"} and len(fit) == 2 * 4 * 4
    curve = pd.read_csv(out / "allan.csv")
    assert curve.columns[0] == "tau_s" and "gyro_x_adev" in curve and "accel_z_hi" in curve
    assert "rate_hz" not in yaml.safe_load((out / "imu_fit.yaml").read_text())  # 2 Hz: not an IMU rate
    printed = capsys.readouterr().out
    assert "arw_deg_per_sqrt_h" in printed and "truth 0.02" in printed

    rec = allan.simulate_static(allan.preset_spec(allan.read_preset(allan.PRESET_DIR / "tactical.yaml")),
                                50.0, 1200.0, np.random.default_rng(5))
    log = tmp_path / "static.txt"
    logs.write_table(log, "imu", np.column_stack([rec.time, rec.dtheta, rec.dv]))
    out2 = tmp_path / "log"
    study.main([f"data.imu={log}", "base=tactical", f"out={out2}"])
    p = yaml.safe_load((out2 / "imu_fit.yaml").read_text())
    assert p["rate_hz"] == 50.0 and p["gyro"]["bias_deg_per_h"] == 0.1
    assert "truth" not in pd.read_csv(out2 / "fit.csv")


@pytest.mark.parametrize("argv, message", [
    (["preset=tactical", "hours=0"], "`hours`: must be positive, got 0.0"),
    (["preset=nope"], "`nope`: no such IMU preset"),
    (["data.imu=x.txt", "preset=tactical"], "give exactly one"),
    (["data.imu=x.txt", "seed=2"], "`seed`: simulates a record, not allowed with data.imu"),
    (["preset=tactical", "speed=2"], "`speed`: unknown key"),
    (["data.imu=/nonexistent/static.txt"], "no such imu file"),
])
def test_study_bad_command_lines(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        _study().main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


# --- slow: the preset rate -------------------------------------------------------------------
@pytest.mark.slow
def test_tactical_at_its_own_rate():
    """The tactical preset at its 250 Hz for 20 h (18 million samples): ARW and VRW within
    0.2 % and inside their intervals, every other non-zero term inside its 95 % interval
    but for at most 2 of 12 (binomial(12, 0.05): P(> 2) = 2 %)."""
    spec = allan.preset_spec(allan.read_preset(allan.PRESET_DIR / "tactical.yaml"))
    rec = allan.simulate_static(spec, 250.0, 20 * 3600, np.random.default_rng(11))
    fit = allan.fit_record(rec)
    misses = 0
    for kind in allan.KINDS:
        true = getattr(spec, kind)
        for a in fit.sensor(kind).axes:
            assert a.white == pytest.approx(true.white, rel=0.002)
            lo, hi = a.interval("white")
            assert lo <= true.white <= hi
            for term in ("rw", "gm_sd"):
                t = getattr(true, term)
                if t > 0:
                    lo, hi = a.interval(term)
                    misses += not lo <= t <= hi
    assert misses <= 2
    assert stats.binom.sf(2, 12, 0.05) < 0.03
