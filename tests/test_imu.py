"""IMU error processes. Statistical tests are seeded; each states its bound."""

import numpy as np
import pytest

from insim.base import sensors, units
from insim.simulation import imu


def test_allan_deviation_matches_allantools(rng):
    allantools = pytest.importorskip("allantools")
    x = rng.standard_normal(20000)
    taus, ours = imu.allan_deviation(x, 0.01, taus=[0.01, 0.1, 1.0, 10.0])
    t2, ad, _, _ = allantools.oadev(x, rate=100.0, data_type="freq", taus=taus)
    np.testing.assert_allclose(ours, ad, rtol=1e-10)


@pytest.mark.parametrize(
    "spec, rate_hz, hours, taus",
    [
        # white noise (ARW 0.02 deg/sqrt(h)) and quantisation: short clusters
        (dict(white=0.02 * units.DEG_PER_SQRT_H), 200.0, 0.5, [0.01, 0.1, 1.0, 10.0]),
        # first-order Gauss-Markov (the "bias instability" hump) 0.05 deg/h, tau 100 s
        (dict(gm_sd=0.05 * units.DEG_PER_H, gm_tau=100.0), 2.0, 60.0, [10.0, 100.0, 300.0]),
        # rate random walk 0.01 deg/h/sqrt(h)
        (dict(rw=0.01 * units.DEG_PER_H_PER_SQRT_H), 1.0, 200.0, [100.0, 1000.0, 3000.0]),
        # all together, accelerometer-like units
        (dict(white=0.03 * units.M_PER_S_PER_SQRT_H, gm_sd=30 * units.MICRO_G, gm_tau=60.0,
              rw=20 * units.MICRO_G_PER_SQRT_H), 10.0, 40.0, [0.1, 1.0, 30.0, 120.0, 1000.0]),
    ],
)
def test_allan_deviation_of_simulated_noise(spec, rate_hz, hours, taus):
    """Allan deviation of a simulated static record against the analytic Allan variance of the
    configured processes (IEEE 952 Annex C): within 10 % at every listed cluster time, with
    records long enough that the estimate's own relative sd (1/sqrt(2 (N/m - 1)) per axis,
    three axes averaged) is below 3 %."""
    s = sensors.SensorSpec(**spec)
    dt = 1.0 / rate_hz
    n = int(hours * 3600 * rate_hz)
    err = imu.draw_errors(s, n, dt, np.random.default_rng(7))
    meas = imu.corrupt(np.zeros((n, 3)), err, s, dt, np.random.default_rng(8))
    t, ad = imu.allan_deviation(meas / dt, dt, taus=taus)
    model = np.sqrt(imu.allan_variance_model(t, s, dt))
    np.testing.assert_allclose(np.sqrt(np.mean(ad**2, axis=1)), model, rtol=0.10)


def test_arw_read_at_one_second(rng):
    """ARW is the Allan deviation at T = 1 s of white rate noise (within 3 %)."""
    s = sensors.SensorSpec(white=0.05 * units.DEG_PER_SQRT_H)
    n, dt = 720000, 1 / 200
    meas = imu.corrupt(np.zeros((n, 3)), imu.draw_errors(s, n, dt, rng), s, dt, rng)
    _, ad = imu.allan_deviation(meas / dt, dt, taus=[1.0])
    assert np.mean(ad) / units.DEG_PER_SQRT_H == pytest.approx(0.05, rel=0.03)


@pytest.mark.parametrize("rate_hz", [100.0, 250.0, 1000.0])
def test_gauss_markov_variance_independent_of_rate(rate_hz):
    """Var of the exact discrete GM equals sigma^2 at any rate: 2000 independent sequences
    of 30 s (tau = 20 s); the sample variance at the end and the lag-tau correlation are
    within 6 % (four-sigma of their sampling error for 6000 draws)."""
    sd, tau = 2.0, 20.0
    dt = 1.0 / rate_hz
    n = int(30 * rate_hz)
    lag = int(tau * rate_hz)
    x = np.stack([imu.gauss_markov(n, sd, tau, dt, np.random.default_rng(i))[[-1, -1 - lag]]
                  for i in range(2000)])  # (2000, 2, 3): the end and lag-tau before it
    assert np.var(x[:, 0, :]) == pytest.approx(sd**2, rel=0.06)
    corr = np.mean(x[:, 0, :] * x[:, 1, :]) / sd**2
    assert corr == pytest.approx(np.exp(-1.0), abs=0.05)


@pytest.mark.parametrize("rate_hz", [10.0, 250.0])
def test_random_walk_variance_independent_of_rate(rate_hz):
    """Var b_rw(T) = q T whatever the rate (within 6 %, 3000 draws x 3 axes)."""
    q, T = 4.0, 10.0
    n = int(T * rate_hz) + 1
    ends = np.array([imu.random_walk(n, q, 1 / rate_hz, np.random.default_rng(i))[-1]
                     for i in range(3000)])
    assert np.var(ends) == pytest.approx(q * T, rel=0.06)


def test_deterministic_errors_enter_as_specified(rng):
    spec = sensors.SensorSpec(bias_sd=1e-3, scale_sd=1e-3, misalign_sd=1e-4)
    n, dt = 1000, 0.01
    err = imu.draw_errors(spec, n, dt, rng)
    x = rng.normal(size=(n, 3))
    out = imu.corrupt(x, err, spec, dt, rng)
    expected = x @ (np.diag(1 + err.scale) + err.misalign).T + err.bias_const * dt
    np.testing.assert_allclose(out, expected, atol=1e-15)
    assert np.all(np.diag(err.misalign) == 0)


def test_quantisation_keeps_the_residual(rng):
    spec = sensors.SensorSpec(quantum=1e-3)
    x = rng.normal(size=(5000, 3)) * 1e-2
    out = imu.corrupt(x, imu.draw_errors(spec, 5000, 0.01, rng), spec, 0.01, rng)
    assert np.allclose(np.round(out / 1e-3), out / 1e-3)
    assert np.abs(np.cumsum(out, 0) - np.cumsum(x, 0)).max() <= 0.5e-3 + 1e-12


def test_simulate_is_reproducible_and_streams_are_independent():
    g = dict(bias_deg_per_h=0.1, arw_deg_per_sqrt_h=0.02)
    a1 = imu.simulate(np.zeros((100, 3)), np.zeros((100, 3)),
                      sensors.ImuSpec.from_datasheet(g, dict(bias_micro_g=100)), 0.01,
                      np.random.default_rng(3))
    a2 = imu.simulate(np.zeros((100, 3)), np.zeros((100, 3)),
                      sensors.ImuSpec.from_datasheet(g, dict(bias_micro_g=100, scale_ppm=50)), 0.01,
                      np.random.default_rng(3))
    np.testing.assert_array_equal(a1[0], a2[0])  # accelerometer change leaves gyros alone


def test_datasheet_units():
    spec = sensors.ImuSpec.from_datasheet(dict(bias_deg_per_h=1.0, arw_deg_per_sqrt_h=1.0),
                                      dict(bias_micro_g=1.0, scale_ppm=1.0))
    assert spec.gyro.bias_sd == pytest.approx(np.pi / 180 / 3600)
    assert spec.gyro.white == pytest.approx(np.pi / 180 / 60)
    assert spec.accel.bias_sd == pytest.approx(9.80665e-6)
    assert spec.accel.scale_sd == 1e-6


@pytest.mark.parametrize(
    "kwargs, message",
    [(dict(bias_sd=-1.0), r"^`bias_sd` must be finite and non-negative, got -1.0$"),
     (dict(rw=np.nan), r"^`rw` must be finite and non-negative, got nan$"),
     (dict(white=np.inf), r"^`white` must be finite and non-negative, got inf$"),
     (dict(quantum="x"), r"^`quantum` must be finite and non-negative, got 'x'$"),
     (dict(gm_tau=0.0), r"^`gm_tau` must be finite and positive, got 0.0$"),
     (dict(gm_tau=np.inf), r"^`gm_tau` must be finite and positive, got inf$")],
)
def test_bad_spec(kwargs, message):
    with pytest.raises(ValueError, match=message):
        sensors.SensorSpec(**kwargs)


def test_bad_datasheet_names_the_datasheet_key():
    with pytest.raises(ValueError, match=r"^`drift` is not a gyro datasheet key; one of arw_deg_per_sqrt_h"):
        sensors.sensor_from_datasheet("gyro", dict(drift=1.0))
    with pytest.raises(ValueError, match=r"^`scale_ppm` must be a number, got 'abc'$"):
        sensors.sensor_from_datasheet("accel", dict(scale_ppm="abc"))
    with pytest.raises(ValueError, match=r"^`gm_tau` must be finite and positive"):  # range: the SI field
        sensors.sensor_from_datasheet("accel", dict(gm_tau_s=0.0))
