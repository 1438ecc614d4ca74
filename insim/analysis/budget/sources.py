"""The error sources of a simulated truth: their catalogue, the truth's error-state blocks, and
the truth with one source alone.

A source is one independent random process of the truth a :class:`ScenarioSpec` draws
(:mod:`insim.simulation.imu`, :mod:`insim.simulation.gnss`,
:func:`insim.simulation.scenario.build`): per IMU triad the turn-on bias (a random constant),
the rate random walk of the bias, its first-order Gauss-Markov part, the scale factor and the
white noise (angle or velocity random walk); the GNSS white noise and its correlated
(Gauss-Markov) part; the initial navigation errors; the lever-arm error. Their names are
:data:`SOURCES`, their labels :data:`SOURCE_LABELS`.

The truth's sensor errors as error-state blocks (:func:`truth_blocks`) use the filter's own
block types (:class:`insim.navigation.error_state.Block`): a turn-on bias is a
``<sensor>_bias/constant`` block, the rate random walk a ``<sensor>_bias/random_walk`` block,
the Gauss-Markov part a ``<sensor>_bias/gauss_markov`` block with the truth's correlation time,
a scale factor a ``<sensor>_scale/constant`` block and the lever-arm error a
``lever_arm/constant`` block, so the filter's own F builder
(:func:`insim.navigation.error_state.build_FT`) gives the truth's error dynamics too. White
noise has no state, and the GNSS Gauss-Markov error is a measurement state outside F.

:func:`only` gives the truth with every source but one switched off, for the Monte Carlo
ablation (:mod:`insim.analysis.budget.ablation`). The GNSS white noise cannot be zero in a
:class:`~insim.simulation.gnss.GnssSpec` (its sd is positive, and in a simulation it is also
the filter's R): switched off it becomes :data:`OFF_SD_M`, 1 nm, and the ablation gives the
filter its R separately.
"""

from __future__ import annotations

import dataclasses

from ...base.sensors import ImuSpec, SensorSpec
from ...navigation.error_state import Block
from ...simulation.scenario import ScenarioSpec

IMU_PROCESSES = {"bias": "bias_sd", "rw": "rw", "gm": "gm_sd", "scale": "scale_sd",
                 "white": "white"}
"""The IMU sources of a triad (``<sensor>_<key>``) and the :class:`SensorSpec` field that
sets each."""
SOURCES = ("gyro_bias", "gyro_rw", "gyro_gm", "gyro_scale", "gyro_white",
           "accel_bias", "accel_rw", "accel_gm", "accel_scale", "accel_white",
           "gnss_white", "gnss_gm", "init_nav", "lever_arm")
"""Every error source of a simulated truth, in the order of the tables."""
SOURCE_LABELS = {
    "gyro_bias": "gyro turn-on bias", "gyro_rw": "gyro rate random walk",
    "gyro_gm": "gyro Gauss-Markov", "gyro_scale": "gyro scale factor",
    "gyro_white": "gyro angle random walk", "accel_bias": "accel turn-on bias",
    "accel_rw": "accel random walk", "accel_gm": "accel Gauss-Markov",
    "accel_scale": "accel scale factor", "accel_white": "accel velocity random walk",
    "gnss_white": "GNSS white noise", "gnss_gm": "GNSS Gauss-Markov",
    "init_nav": "initial navigation errors", "lever_arm": "lever-arm error",
}
"""A short label of each source (tables and figures)."""
OFF_SD_M = 1e-9
"""The GNSS white-noise sd (m) of a truth with that source switched off (the spec requires a
positive sd): 1 nm, nothing beside centimetres."""
_TRUTH_BLOCK = {"bias": "constant", "rw": "random_walk", "gm": "gauss_markov"}


def split(source: str) -> tuple[str, str]:
    """``(sensor, key)`` of an IMU source name, e.g. ``("gyro", "gm")``; ValueError otherwise."""
    sensor, _, key = source.partition("_")
    if sensor not in ("gyro", "accel") or key not in IMU_PROCESSES:
        raise ValueError(f"`{source}` is not an IMU source")
    return sensor, key


def check_source(source: str) -> None:
    """ValueError naming the choices unless ``source`` is one of :data:`SOURCES`."""
    if source not in SOURCES:
        raise ValueError(f"unknown error source `{source}`; one of {', '.join(SOURCES)}")


def magnitude(spec: ScenarioSpec, source: str) -> float:
    """The size of a source in a truth (its sd or root PSD in SI, the largest axis for the
    GNSS): zero when the truth does not have it (the GNSS white noise: at most
    :data:`OFF_SD_M`)."""
    check_source(source)
    if source == "gnss_white":
        sd = float(max(spec.gnss.sd_ned))
        return sd if sd > OFF_SD_M else 0.0
    if source == "gnss_gm":
        return float(max(spec.gnss.gm_sd_ned))
    if source == "init_nav":
        return float(max(spec.nav_sd))
    if source == "lever_arm":
        return float(spec.lever_arm_sd)
    sensor, key = split(source)
    return float(getattr(getattr(spec.imu, sensor), IMU_PROCESSES[key]))


def check_supported(spec: ScenarioSpec) -> None:
    """ValueError if the truth has an error the budget does not split (misalignment or
    quantisation of either triad; GNSS velocity measurements), rather than leave it silently
    out of the total."""
    if getattr(spec.gnss, "velocity", False):
        raise ValueError("the error budget covers GNSS position updates only (set "
                         "`gnss.velocity` false)")
    for sensor in ("gyro", "accel"):
        s = getattr(spec.imu, sensor)
        for name in ("misalign_sd", "quantum"):
            if getattr(s, name) > 0:
                raise ValueError(f"the error budget does not cover `imu.{sensor}.{name}` "
                                 f"(set it to 0)")


def active_sources(spec: ScenarioSpec) -> list[str]:
    """The sources of :data:`SOURCES` the truth has (non-zero :func:`magnitude`), in order."""
    return [s for s in SOURCES if magnitude(spec, s) > 0]


def truth_blocks(spec: ScenarioSpec) -> list[tuple[str, Block]]:
    """``(source, block)`` of the truth's sensor and lever-arm error states, for the sources
    the truth has: a turn-on bias, a random walk, a Gauss-Markov part (with the truth's
    correlation time) and a scale factor per triad, and the lever arm (module docstring).
    The tuning fields of the blocks are left at zero: a source's initial variance and PSD
    come from :func:`source_statistics`."""
    out = []
    for source in active_sources(spec):
        if source.startswith(("gyro", "accel")):
            sensor, key = split(source)
            if key == "white":
                continue
            if key == "scale":
                out.append((source, Block(f"{sensor}_scale", "constant")))
            else:
                tau = getattr(spec.imu, sensor).gm_tau if key == "gm" else float("inf")
                out.append((source, Block(f"{sensor}_bias", _TRUTH_BLOCK[key], tau=tau)))
        elif source == "lever_arm":
            out.append((source, Block("lever_arm", "constant")))
    return out


def source_statistics(spec: ScenarioSpec, source: str) -> tuple[float, float]:
    """``(variance at the start, PSD)`` of one source's error process per axis (SI), as the
    simulation draws it: a turn-on bias, scale factor or lever-arm error ``(sd^2, 0)``, a rate
    random walk ``(0, rw^2)`` (it starts at zero), a Gauss-Markov part ``(sigma^2, 2 sigma^2 /
    tau)`` (stationary from the start), white noise ``(0, N^2)``. The GNSS sources and the
    initial navigation errors are per axis and handled by the caller (:mod:`.covariance`)."""
    sensor, key = split(source)
    s = getattr(spec.imu, sensor)
    if key == "rw":
        return 0.0, s.rw**2
    if key == "white":
        return 0.0, s.white**2
    if key == "gm":
        return s.gm_sd**2, 2.0 * s.gm_sd**2 / s.gm_tau
    return getattr(s, IMU_PROCESSES[key]) ** 2, 0.0


def only(spec: ScenarioSpec, source: str | None) -> ScenarioSpec:
    """The truth with every error source switched off but ``source`` (``None``: all off).

    Correlation times, rates, the lever arm's nominal value and everything else stay as they
    are; the simulation's random streams do not depend on which processes are on
    (:func:`insim.simulation.imu.simulate`, :func:`insim.simulation.scenario.build`), so the
    ablated truths of one run share their random numbers. The GNSS white noise switched off
    is :data:`OFF_SD_M` (module docstring).
    """
    if source is not None:
        check_source(source)

    def triad(sensor: str) -> SensorSpec:
        s = getattr(spec.imu, sensor)
        zero = {f: 0.0 for f in IMU_PROCESSES.values()}
        if source is not None and source.startswith(sensor + "_"):
            key = IMU_PROCESSES[split(source)[1]]
            zero.pop(key)
        return dataclasses.replace(s, **zero)

    g = spec.gnss
    gnss = dataclasses.replace(
        g, sd_ned=g.sd_ned if source == "gnss_white" else (OFF_SD_M,) * 3,
        gm_sd_ned=g.gm_sd_ned if source == "gnss_gm" else (0.0,) * 3)
    return dataclasses.replace(
        spec, imu=ImuSpec(triad("gyro"), triad("accel")), gnss=gnss,
        nav_sd=spec.nav_sd if source == "init_nav" else (0.0,) * 9,
        lever_arm_sd=spec.lever_arm_sd if source == "lever_arm" else 0.0)
