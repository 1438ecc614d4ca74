"""Speed of the bundle adjustment (insim.analysis.bundle) against the number of exposures.

Blocks of straight 6 km strips at 1000 m above the terrain (the medium-format camera, 60 %
forward and 30 % side overlap, the default tie grid of a sixth of the footprint, 9 control
points) with 2 to 20 strips, i.e. about 50 to 520 exposures at a fixed tie-point density;
then the insim default flight (1 h, six 6 km strips flown back and forth, 419 exposures)
at the default tie density and at a 50 m tie grid. For each: the median (min-max) wall time
of ``repeats`` runs of the adjustment alone (the block and its image points are simulated
once): ISO (GNSS/INS poses, boresight, no control; the calibration's covariance) and AT
(control only); with ``full=1`` also ISO with every covariance (dense inverse of the reduced
system: cubic in the exposures) and ISO without the preconditioner (``x_scale="jac"``). The
slope of log(time) against log(exposures) over the strip blocks is printed, of the wall and
of the process's CPU time (the machine may be shared): 1 is linear.

Usage: ``python studies/bundle_timing.py [repeats=3] [full=0]``. One core (BLAS threads set
to 1 before numpy is imported). It prints a Markdown table and writes nothing.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy  # noqa: E402

from insim.analysis.bundle import adjust, local, modes  # noqa: E402
from insim.experiments import cli  # noqa: E402
from insim.simulation import block as bl  # noqa: E402
from insim.simulation import camera as cam  # noqa: E402
from insim.simulation import exposures as ex  # noqa: E402
from insim.simulation.survey import SurveyStrips  # noqa: E402

STRIPS = (2, 4, 8, 12, 16, 20)
LENGTH_M = 6000.0
HEIGHT_M = 1000.0


def _median(fn, repeats):
    """(median, min, max) wall time of ``repeats`` calls, the last result's nfev, and the
    median CPU time of the process (on a shared host the wall time carries the others' load)."""
    times, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        result = fn()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(times), min(times), max(times), result.nfev, statistics.median(cpu)


def strip_block(n_strips: int, seed: int = 0) -> local.LocalBlock:
    """A block of ``n_strips`` strips of LENGTH_M (module docstring)."""
    spec = bl.BlockSpec(heights_m=(HEIGHT_M,), block_length_m=LENGTH_M, n_control=9)
    Fa = bl.across_track_footprint_m(spec.camera, spec.mount, HEIGHT_M)
    A = (1 - spec.side_overlap) * Fa
    spec = bl.replace(spec, block_width_m=Fa + (n_strips - 1) * A)
    rng = np.random.default_rng(seed)
    return local.simulate_photos(bl.calibration_block(spec, rng), rng)


def flight_block(tie_spacing_m=None, seed: int = 0) -> local.LocalBlock:
    """The insim default survey flight's exposures over a block (module docstring)."""
    mount = cam.CameraMount(np.array([0.1, -0.05, -0.25]))
    inst = ex.InstallationSpec(boresight_sd_rad=tuple(np.radians([0.05, 0.05, 0.1])),
                               lever_arm_sd_m=0.0)
    exposures = ex.simulate(SurveyStrips(), cam.MEDIUM_FORMAT, mount, ex.TriggerSpec(0.6), inst,
                            np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 1)
    block = bl.flight_block(exposures, rng, n_control=9, tie_spacing_m=tie_spacing_m)
    return local.simulate_photos(block, rng)


def _row(name, lb, repeats, full):
    iso, _ = modes.problem(lb, "iso")
    at, _ = modes.problem(lb, "at")
    out = {"block": name, "exposures": lb.n_exposures, "points": len(iso.points0),
           "image points": len(iso.point)}
    out["iso"] = _median(lambda: adjust.adjust(iso, covariance="calibration"), repeats)
    out["at"] = _median(lambda: adjust.adjust(at, covariance="none"), repeats)
    if full:
        out["iso full cov"] = _median(lambda: adjust.adjust(iso, covariance="full"), repeats)
        out["iso plain"] = _median(lambda: adjust.adjust(iso, covariance="calibration", precondition=False),
                                   repeats)
    return out


def _fmt(t):
    return f"{t[0]:.2f} ({t[1]:.2f}-{t[2]:.2f}) [{t[3]}] cpu {t[4]:.2f}"


def main(repeats: int = 3, full: int = 0) -> None:
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}; "
          f"one core; load average {os.getloadavg()[0]:.1f}; median (min-max) s of {repeats} runs "
          f"[solver's residual evaluations], then the median CPU s of the process\n")
    rows = [_row(f"{n} strips x 6 km", strip_block(n), repeats, full) for n in STRIPS]
    flight = [_row("1 h flight", flight_block(), repeats, full),
              _row("1 h flight, 50 m ties", flight_block(50.0), repeats, full)]
    keys = [k for k in rows[0] if k not in ("block", "exposures", "points", "image points")]
    print("| block | exposures | points | image points | " + " | ".join(f"{k} (s)" for k in keys) + " |")
    print("|---" * (4 + len(keys)) + "|")
    for r in rows + flight:
        print(f"| {r['block']} | {r['exposures']} | {r['points']} | {r['image points']} | "
              + " | ".join(_fmt(r[k]) for k in keys) + " |")
    k = np.log([r["exposures"] for r in rows])
    half = len(rows) // 2
    print()
    for key in keys:
        for what, i in (("wall", 0), ("cpu", 4)):
            t = np.log([r[key][i] for r in rows])
            slope = float(np.polyfit(k, t, 1)[0])
            tail = float(np.polyfit(k[half:], t[half:], 1)[0])
            print(f"{key}: {what} time ~ exposures^{slope:.2f} over {rows[0]['exposures']}-"
                  f"{rows[-1]['exposures']} exposures (^{tail:.2f} over the larger half); "
                  f"{1e3 * rows[-1][key][i] / rows[-1]['exposures']:.1f} ms per exposure at the largest")
    worst = max(r[key][0] for r in flight for key in ("iso", "at"))
    verdict = "ok" if worst < 30 else "TOO SLOW"
    print(f"\n1 h blocks: slowest adjustment {worst:.1f} s (bound 30 s): {verdict}")
    if not math.isfinite(worst):
        raise SystemExit(1)


KEYS = {"repeats": (int, 1, 1000, 3), "full": (int, 0, 1, 0)}
"""The timing's keys: type, smallest, largest, default."""


if __name__ == "__main__":
    kw = cli.numeric_options("bundle_timing", KEYS, sys.argv[1:])
    main(kw["repeats"], kw["full"])
