"""Chunked IMU error simulation and exact increments: results independent of the chunk size,
truth kept at chosen rows, bounded transient memory. Seeded; each test states its bound."""

import tracemalloc

import numpy as np
import pytest
import scipy.signal  # noqa: F401  imported before any memory is traced

from insim.base import sensors, units
from insim.simulation import imu
from insim.simulation.survey import SurveyStrips
from insim.simulation.trajectory import exact_imu

DT = 1 / 250
FULL = sensors.ImuSpec(  # every process on, quantised, both triads
    sensors.SensorSpec(bias_sd=10 * units.DEG_PER_H, rw=0.5 * units.DEG_PER_H_PER_SQRT_H,
                       gm_sd=5 * units.DEG_PER_H, gm_tau=30.0, scale_sd=1e-4, misalign_sd=1e-4,
                       white=0.1 * units.DEG_PER_SQRT_H, quantum=1e-7),
    sensors.SensorSpec(bias_sd=1e-3, rw=1e-4, gm_sd=5e-4, gm_tau=60.0, scale_sd=1e-4,
                       misalign_sd=1e-4, white=1e-3, quantum=1e-5),
)
FIELDS = ("bias_const", "bias_rw", "bias_gm", "scale", "misalign")


def _motion(n, seed=0):
    r = np.random.default_rng(seed)
    return r.normal(size=(n, 3)) * 1e-3, r.normal(size=(n, 3)) * 4e-2


def _assert_same(a, b):
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    for triad in ("gyro", "accel"):
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(getattr(a[2], triad), f),
                                          getattr(getattr(b[2], triad), f), err_msg=f"{triad}.{f}")


@pytest.mark.parametrize("n, chunk", [(10_001, 1000), (10_001, 10_000), (301, 7), (301, 1)])
def test_result_does_not_depend_on_the_chunk_size(n, chunk):
    """Exact equality (bit for bit) of the outputs and every error against one chunk."""
    x, y = _motion(n)
    one = imu.simulate(x, y, FULL, DT, np.random.default_rng(11), chunk=1 << 20)
    _assert_same(imu.simulate(x, y, FULL, DT, np.random.default_rng(11), chunk=chunk), one)
    assert one[2].gyro.rows is None and one[2].gyro.bias_rw.shape == (n, 3)


def test_keep_holds_the_full_run_rows():
    """Kept rows equal the full run at those intervals exactly; the outputs are unchanged."""
    n = 20_000
    x, y = _motion(n, 1)
    full = imu.simulate(x, y, FULL, DT, np.random.default_rng(4), chunk=999)
    keep = np.unique(np.r_[0, np.random.default_rng(5).integers(0, n, 300), 998, 999, n - 1])
    kept = imu.simulate(x, y, FULL, DT, np.random.default_rng(4), keep=keep, chunk=999)
    np.testing.assert_array_equal(kept[0], full[0])
    np.testing.assert_array_equal(kept[1], full[1])
    for triad in ("gyro", "accel"):
        e, f = getattr(kept[2], triad), getattr(full[2], triad)
        np.testing.assert_array_equal(e.rows, keep)
        assert e.bias_rw.shape == e.bias_gm.shape == (len(keep), 3)
        np.testing.assert_array_equal(e.bias_rw, f.bias_rw[keep])
        np.testing.assert_array_equal(e.bias_gm, f.bias_gm[keep])
        np.testing.assert_array_equal(e.bias, f.bias[keep])
        for name in ("bias_const", "scale", "misalign"):
            np.testing.assert_array_equal(getattr(e, name), getattr(f, name))
        np.testing.assert_array_equal(e.index(keep[[3, 1, -1]]), [3, 1, len(keep) - 1])
        np.testing.assert_array_equal(f.index([5, 7]), [5, 7])
        with pytest.raises(ValueError, match="not held"):
            e.index([keep[1], np.setdiff1d(np.arange(n), keep)[0]])
    empty = imu.simulate(x, y, FULL, DT, np.random.default_rng(4), keep=np.array([], int))
    assert empty[2].gyro.bias_rw.shape == (0, 3)
    np.testing.assert_array_equal(empty[0], full[0])


@pytest.mark.parametrize("keep", [[3, 2], [1, 1], [-1, 4], [0, 100], [[1, 2]], [0.5]])
def test_bad_keep_and_chunk(keep):
    x, y = _motion(100)
    with pytest.raises(ValueError, match="`keep`"):
        imu.simulate(x, y, FULL, DT, np.random.default_rng(0), keep=np.array(keep))
    with pytest.raises(ValueError, match="`chunk`"):
        imu.simulate(x, y, FULL, DT, np.random.default_rng(0), chunk=0)


def test_streams_are_the_documented_children():
    """simulate = draw_errors + corrupt on the documented streams: rng.spawn(2) gives the
    gyro and accelerometer generators, each spawning (constants, random walk, Gauss-Markov,
    white noise). Exact equality."""
    n = 5000
    x, y = _motion(n, 2)
    meas_g, meas_a, errs = imu.simulate(x, y, FULL, DT, np.random.default_rng(9), chunk=512)
    for i, (spec, inc, meas, err) in enumerate(((FULL.gyro, x, meas_g, errs.gyro),
                                                (FULL.accel, y, meas_a, errs.accel))):
        ref = imu.draw_errors(spec, n, DT, np.random.default_rng(9).spawn(2)[i])
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(ref, f), getattr(err, f), err_msg=f)
        white = np.random.default_rng(9).spawn(2)[i].spawn(4)[3]
        np.testing.assert_array_equal(imu.corrupt(inc, ref, spec, DT, white), meas)


def test_switching_a_process_leaves_the_others_draws_unchanged():
    """Within a triad and across triads: turning the Gauss-Markov process and the white noise
    off changes nothing else (exact equality of the other processes; outputs to 1e-15)."""
    n = 3000
    x, y = _motion(n, 3)
    base = imu.simulate(x, y, FULL, DT, np.random.default_rng(6), chunk=700)
    gyro = sensors.SensorSpec(**{**vars(FULL.gyro), "gm_sd": 0.0, "white": 0.0})
    off = imu.simulate(x, y, sensors.ImuSpec(gyro, FULL.accel), DT, np.random.default_rng(6), chunk=700)
    for f in ("bias_const", "bias_rw", "scale", "misalign"):
        np.testing.assert_array_equal(getattr(off[2].gyro, f), getattr(base[2].gyro, f))
    assert not off[2].gyro.bias_gm.any()
    np.testing.assert_array_equal(off[1], base[1])  # the accelerometers untouched
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(off[2].accel, f), getattr(base[2].accel, f))
    # unquantised gyros: the measurement moves by exactly the removed GM bias and white noise
    g_q0 = sensors.SensorSpec(**{**vars(FULL.gyro), "quantum": 0.0})
    g_off = sensors.SensorSpec(**{**vars(g_q0), "gm_sd": 0.0, "white": 0.0})
    a = imu.simulate(x, y, sensors.ImuSpec(g_q0, FULL.accel), DT, np.random.default_rng(6))
    b = imu.simulate(x, y, sensors.ImuSpec(g_off, FULL.accel), DT, np.random.default_rng(6))
    r_white = np.random.default_rng(6).spawn(2)[0].spawn(4)[3]
    white = r_white.standard_normal((n, 3)) * (g_q0.white * np.sqrt(DT))
    np.testing.assert_allclose(a[0] - b[0], a[2].gyro.bias_gm * DT + white, rtol=0, atol=1e-15)


def test_quantisation_residual_is_carried_across_chunks():
    """With 100-sample chunks the outputs are whole LSBs, the running sum of the outputs is the
    quantised running sum of the unquantised increments (to 1e-12 of rounding) and never more
    than half an LSB from it, chunk boundaries included."""
    q, n = 1e-3, 5000
    spec = sensors.ImuSpec(sensors.SensorSpec(white=2e-3, quantum=q, bias_sd=1e-2, rw=1e-3),
                           sensors.SensorSpec(quantum=q))
    x, y = _motion(n, 4)
    x *= 10
    meas = imu.simulate(x, y, spec, 0.01, np.random.default_rng(2), chunk=100)
    raw_spec = sensors.ImuSpec(sensors.SensorSpec(**{**vars(spec.gyro), "quantum": 0.0}), spec.accel)
    raw = imu.simulate(x, y, raw_spec, 0.01, np.random.default_rng(2), chunk=100)[0]
    out = meas[0]
    np.testing.assert_allclose(out / q, np.round(out / q), rtol=0, atol=1e-9)
    total = np.cumsum(out, axis=0)
    np.testing.assert_allclose(total, np.round(np.cumsum(raw, axis=0) / q) * q, rtol=0, atol=1e-12)
    assert np.abs(total - np.cumsum(raw, axis=0)).max() <= q / 2 + 1e-12
    np.testing.assert_allclose(out.sum(0), np.round(raw.sum(0) / q) * q, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(out, imu.simulate(x, y, spec, 0.01, np.random.default_rng(2))[0])


def test_statistics_across_chunks():
    """A 2000 s record at 100 Hz in 1000-sample chunks, kept every 10th interval, both triads
    (six axes): the GM variance is sigma^2 within 5 % (its sampling sd is ~1.3 % for 20000
    rows per axis with lag-one correlation e^-0.1) and its lag-tau correlation e^-1 within
    0.05; the random-walk increments over 10 intervals have variance 10 q dt within 2 %
    (120000 independent values, sd 0.4 %)."""
    dt, n, sd, K = 0.01, 200_000, 1e-3, 1e-4
    spec = sensors.SensorSpec(gm_sd=sd, gm_tau=1.0, rw=K)
    keep = np.arange(0, n, 10)
    _, _, e = imu.simulate(np.zeros((n, 3)), np.zeros((n, 3)), sensors.ImuSpec(spec, spec), dt,
                           np.random.default_rng(12), keep=keep, chunk=1000)
    gm = np.concatenate([e.gyro.bias_gm, e.accel.bias_gm], axis=1)
    assert np.var(gm) == pytest.approx(sd**2, rel=0.05)
    lag = 10  # kept rows 10 intervals apart: lag 100 intervals = tau
    assert np.mean(gm[lag:] * gm[:-lag]) / sd**2 == pytest.approx(np.exp(-1.0), abs=0.05)
    rw = np.concatenate([e.gyro.bias_rw, e.accel.bias_rw], axis=1)
    assert np.var(np.diff(rw, axis=0)) == pytest.approx(10 * K**2 * dt, rel=0.02)


def _traced_peak(fn):
    """(result, peak bytes above the start, bytes still held by the result) under tracemalloc."""
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        start = tracemalloc.get_traced_memory()[0]
        result = fn()
        held, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return result, peak - start, held - start


@pytest.mark.parametrize("keep_every", [None, 25])
def test_simulate_transient_memory_is_bounded(keep_every):
    """n = 2e6 samples, every process on: the traced peak is at most the outputs (2 n 3 x 8
    bytes) plus the kept errors (4 r 3 x 8 bytes and the r row indices) plus 40 MB (measured
    ~8 MB with the default chunk; the unchunked version peaked ~144 MB above them)."""
    n = 2_000_000
    x = np.zeros((n, 3))
    keep = None if keep_every is None else np.arange(0, n, keep_every)
    imu.simulate(x[:10], x[:10], FULL, DT, np.random.default_rng(0))  # warm up
    out, peak, held = _traced_peak(lambda: imu.simulate(x, x, FULL, DT, np.random.default_rng(0), keep=keep))
    rows = n if keep is None else len(keep)
    expected = 2 * n * 3 * 8 + 4 * rows * 3 * 8 + (0 if keep is None else rows * 8)  # + `rows`
    assert held == pytest.approx(expected, abs=1e6)
    assert peak < expected + 40e6, (peak - expected) / 1e6


def test_exact_imu_is_chunked_without_changing_a_bit():
    """Chunks of 1000 intervals, and chunks whose last holds a single interval, give
    bit-identical truth and increments to a single chunk."""
    tr = SurveyStrips(duration_s=600.0, lead_in_s=30.0, strip_length_m=3000.0)
    one = exact_imu(tr, 250.0, chunk=1 << 30)
    n = len(one.dtheta)
    for chunk in (1000, n - 1):
        t = exact_imu(tr, 250.0, chunk=chunk)
        for f in ("time", "lla", "vel_n", "rph", "dtheta", "dv"):
            np.testing.assert_array_equal(getattr(t, f), getattr(one, f), err_msg=f"{chunk} {f}")


def test_exact_imu_transient_memory_is_bounded():
    """A 2 h survey at 250 Hz (n = 1.8e6): the traced peak is at most the Truth (230 MB) plus
    100 MB (measured ~55 MB; the unchunked version peaked at ~1250 MB above it). Arrays numba
    allocates inside the trajectory's kernels are not traced; they are chunk-sized too."""
    tr = SurveyStrips(duration_s=7200.0)
    exact_imu(SurveyStrips(duration_s=60.0), 250.0)  # warm up (numba)
    truth, peak, held = _traced_peak(lambda: exact_imu(tr, 250.0))
    n = len(truth.dtheta)
    size = (n + 1) * 8 + 3 * (n + 1) * 3 * 8 + 2 * n * 3 * 8
    assert held == pytest.approx(size, abs=1e6)
    assert peak < size + 100e6, (peak - size) / 1e6
