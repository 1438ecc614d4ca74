"""Speed benchmark of the simulator and the filter (issues 2 and 3).

Reports medians of several runs, after a warm-up run that compiles the numba kernels:

* truth + exact IMU increments for the survey flight (trajectory build included);
* free-inertial strapdown over the same increments;
* IMU error simulation (the tactical preset's processes);
* each filter model (m6, m12, m15) on one scenario: microseconds per IMU sample per model,
  with the covariance propagated at 10 Hz (the default) and at every sample;
* the RTS smoother of each model (:mod:`insim.navigation.smoother`): the forward run keeping
  the smoother's store, the backward pass alone, their sum as a fraction of the plain forward
  run, and the store's size;
* reading one hour of 200 Hz IMU increments in the KF-GINS text format (720 000 lines).

Usage: ``python studies/benchmark.py [duration_s=3600] [rate_hz=250] [repeats=5]``.
It prints a Markdown table and writes nothing.
"""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from functools import partial

import numpy as np

from insim.base import rotations, sensors
from insim.experiments import cli
from insim.navigation import ekf, error_state, smoother, strapdown
from insim.simulation import gnss, imu, scenario
from insim.simulation.survey import SurveyStrips
from insim.simulation.trajectory import exact_imu

TACTICAL = sensors.imu_grade("tactical")


def _median(fn, repeats):
    """Median, min and max time (s) of ``repeats`` calls of ``fn``, after an untimed warm-up
    call (numba compilation, caches)."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), min(times), max(times)


def _row(step: str, times: tuple, n: int) -> float:
    """Print a step's row (median, min, max s, us per IMU sample); returns the median."""
    med, lo, hi = times
    print(f"| {step} | {med:.3f} | {lo:.3f} | {hi:.3f} | {med / n * 1e6:.3f} |")
    return med



def _smooth_next(stores: list) -> None:
    """The backward pass on the next of ``stores`` (a fresh store for every timed call)."""
    smoother.smooth(stores.pop())

def main(duration_s: float = 3600.0, rate_hz: float = 250.0, repeats: int = 5) -> None:
    """The simulator's, filters' and smoother's rows of the table."""
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}; one core; "
          f"{duration_s:.0f} s at {rate_hz:.0f} Hz; median (min-max) of {repeats} runs\n")

    def truth():
        return exact_imu(SurveyStrips(duration_s=duration_s), rate_hz)

    rows = [("truth + exact IMU (incl. trajectory)", _median(truth, repeats))]
    tr = truth()
    C0 = rotations.euler_to_dcm(tr.rph[0])
    rows.append(("strapdown (free inertial)", _median(
        lambda: strapdown.mechanize(tr.lla[0], tr.vel_n[0], C0, tr.dtheta, tr.dv, tr.dt), repeats)))
    rng = np.random.default_rng(0)
    rows.append(("IMU errors (tactical)", _median(
        lambda: imu.simulate(tr.dtheta, tr.dv, TACTICAL, tr.dt, rng), repeats)))
    spec = scenario.ScenarioSpec(
        scenario.TrajectorySpec("survey_strips", (("duration_s", duration_s),)), rate_hz, TACTICAL,
        gnss.GnssSpec(lever_arm_b=(0.3, 0.1, -1.2)))
    sc = scenario.build(spec, 0, 0)
    n = len(sc.measurements.dtheta)
    print("| step | median s | min s | max s | us per IMU sample |")
    print("|---|---|---|---|---|")
    for step, times in rows:
        _row(step, times, n)
    every = int(rate_hz / 10)
    for name in ("m6", "m12", "m15"):
        model = error_state.build_model(name, error_state.PAPER_MODELS[name], TACTICAL, spec.nav_sd,
                                        spec.lever_arm_sd)
        run = partial(ekf.run, model, sc.measurements)
        plain = _row(f"filter {name} ({model.n_states} states, P at 10 Hz)",
                     _median(partial(run, cov_every=every), repeats), n)
        keep = _row(f"filter {name} keeping the smoother's store",
                    _median(partial(run, cov_every=every, smoother=True), repeats), n)
        stores = [run(cov_every=every, smoother=True) for _ in range(repeats + 1)]   # one per call
        size_mb = stores[0].nodes.nbytes / 1e6
        back = _row(f"smoother {name} backward pass ({size_mb:.0f} MB store)",
                    _median(partial(_smooth_next, stores), repeats), n)
        print(f"| smoother {name}: extra cost, (store + backward) / forward - 1 | "
              f"{100 * ((keep + back) / plain - 1):.0f} % | | | |")
        _row(f"filter {name} ({model.n_states} states, P every sample)",
             _median(partial(run, cov_every=1), repeats), n)


def reader(repeats: int = 5) -> None:
    import tempfile
    from pathlib import Path

    from insim.formats import logs

    n = 720_000
    rng = np.random.default_rng(0)
    data = np.column_stack([np.arange(1, n + 1) / 200.0, rng.normal(size=(n, 3)) * 1e-4,
                            rng.normal(size=(n, 3)) * 1e-2])
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "imu.txt"
        logs.write_table(p, "imu", data)
        med, lo, hi = _median(lambda: logs.read_table(p, "imu"), repeats)
        print(f"| read 1 h of 200 Hz IMU text ({p.stat().st_size / 1e6:.0f} MB, {n} lines) | "
              f"{med:.3f} | {lo:.3f} | {hi:.3f} | |")


KEYS = {"duration_s": (float, 60.0, 48 * 3600.0, 3600.0), "rate_hz": (float, 50.0, 2000.0, 250.0),
        "repeats": (int, 2, 1000, 5)}
"""The benchmark's keys: type, smallest, largest, default (``repeats``: the first run, which
compiles or warms, is not timed, so at least 2)."""


if __name__ == "__main__":
    kw = cli.numeric_options("benchmark", KEYS, sys.argv[1:])
    main(kw["duration_s"], kw["rate_hz"], kw["repeats"])
    reader(kw["repeats"])
