"""Camera exposures along the strips of a flight, and the truth of the camera's installation.

Triggering (:func:`trigger_times`): along every strip (:func:`insim.simulation.phases.strip_spans`;
none in the turns or the lead-in) one exposure at the start of the strip and then one every
*base* of ground track, ``B = (1 - forward_overlap) L`` with ``L`` the along-track footprint
of a nadir image at the strip's height above the terrain (for the default 60 % forward
overlap, the usual value of aerial photogrammetric blocks [1]_); or, with ``interval_s``, one
every ``interval_s`` along the strips. The terrain is flat, at the ellipsoidal height
``terrain_height_m``.

Installation truth (:func:`draw_installation`), drawn per run from its own generator as
the IMU's errors are: a residual boresight error (a rotation vector in camera body axes,
:meth:`insim.simulation.camera.CameraMount.perturbed`; sd per axis, default 0.001, 0.001,
0.004 deg about the camera's forward, right and down axes), a lever-arm error (sd per axis,
m), a constant trigger latency (s) and a per-exposure timing jitter (sd, s). An image is
*recorded* at the trigger time ``time`` (what a navigation solution is interpolated at) and
*taken* at ``true_time = time + latency + jitter``; :func:`simulate` returns the true pose of
the IMU at the true times, from the trajectory itself (no interpolation). Errors are truth
minus nominal (:mod:`insim`). The draws are made in a fixed order (boresight 3, lever arm 3,
jitter one per planned exposure) whatever the options, so fixing one error leaves the others
unchanged.

References
----------
.. [1] K. Kraus, *Photogrammetry: Geometry from Images and Laser Scans*, 2nd ed., de Gruyter,
       Berlin 2007, sec. on flight planning (60 % forward overlap of a block).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .camera import CameraMount, CameraSpec
from .phases import strip_spans

SAMPLE_HZ = 10.0
"""Rate (Hz) at which a strip's truth is sampled for its along-track distance."""
MIN_INTERVAL_S = 0.1
"""Shortest time between two exposures, s: far below the cycle time of an aerial mapping
camera (of the order of a second), it keeps a mistyped camera (a footprint of centimetres,
an interval of microseconds) from asking for millions of images."""


def _finite(name: str, value, lo=None, hi=None, lo_open=False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer) \
            or not math.isfinite(value):
        raise ValueError(f"`{name}` must be a finite number, got {value!r}")
    v = float(value)
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ValueError(f"`{name}` must be {'above' if lo_open else 'at least'} {lo:g}, got {v}")
    if hi is not None and v > hi:
        raise ValueError(f"`{name}` must be at most {hi:g}, got {v}")
    return v


@dataclass(frozen=True)
class TriggerSpec:
    """When the camera fires.

    ``forward_overlap`` in [0, 0.95]: the along-track overlap of consecutive images (the
    base is ``(1 - overlap)`` times the along-track footprint); ``interval_s`` (s, at least
    :data:`MIN_INTERVAL_S`) or None: fire every ``interval_s`` along the strips instead;
    ``terrain_height_m`` the ellipsoidal height of the flat terrain, m, within [-1000, 9000].
    Either way the exposures are at least :data:`MIN_INTERVAL_S` apart.
    """

    forward_overlap: float = 0.6
    interval_s: float | None = None
    terrain_height_m: float = 0.0

    def __post_init__(self):
        _finite("forward_overlap", self.forward_overlap, 0.0, 0.95)
        if self.interval_s is not None:
            _finite("interval_s", self.interval_s, MIN_INTERVAL_S, 3600.0)
        _finite("terrain_height_m", self.terrain_height_m, -1000.0, 9000.0)


@dataclass(frozen=True)
class InstallationSpec:
    """The truth of a camera's installation errors, drawn per run.

    ``boresight_sd_rad`` (3,) sd of the boresight error about the camera's forward, right
    and down axes, rad (default 0.001, 0.001, 0.004 deg); ``boresight_error_rad`` (3,) rad
    or None: a fixed boresight error instead of a drawn one (for known-answer checks);
    ``lever_arm_sd_m`` sd per axis of the lever-arm error, m (default 5 mm, an assumed
    survey of the lever arm, not a sourced value); ``latency_s`` the constant delay from
    the recorded trigger time to the exposure, s; ``jitter_sd_s`` the sd of the
    per-exposure timing jitter, s.
    """

    boresight_sd_rad: tuple = (math.radians(0.001), math.radians(0.001), math.radians(0.004))
    boresight_error_rad: tuple | None = None
    lever_arm_sd_m: float = 0.005
    latency_s: float = 0.0
    jitter_sd_s: float = 0.0

    def __post_init__(self):
        for name in ("boresight_sd_rad", "boresight_error_rad"):
            v = getattr(self, name)
            if v is None and name == "boresight_error_rad":
                continue
            a = np.asarray(v, float) if np.ndim(v) == 1 else None
            if a is None or a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(np.abs(a) > 0.1) \
                    or (name == "boresight_sd_rad" and np.any(a < 0)):
                raise ValueError(f"`{name}` must be three finite angles of at most 0.1 rad"
                                 f"{' (non-negative)' if name == 'boresight_sd_rad' else ''}, got {v!r}")
            object.__setattr__(self, name, tuple(float(x) for x in a))
        _finite("lever_arm_sd_m", self.lever_arm_sd_m, 0.0, 1.0)
        _finite("latency_s", self.latency_s, -1.0, 1.0)
        _finite("jitter_sd_s", self.jitter_sd_s, 0.0, 0.1)


@dataclass(frozen=True)
class InstallationErrors:
    """One run's installation truth: ``boresight_error_rad`` (3,) rad (rotation vector,
    camera body axes), ``lever_arm_error_m`` (3,) m (body axes), ``latency_s`` s and
    ``jitter_s`` (k,) s per exposure; all truth minus nominal."""

    boresight_error_rad: np.ndarray
    lever_arm_error_m: np.ndarray
    latency_s: float
    jitter_s: np.ndarray


def draw_installation(spec: InstallationSpec, n_exposures: int, rng: np.random.Generator
                      ) -> InstallationErrors:
    """Draw a run's installation errors (module docstring) for ``n_exposures`` exposures
    from ``rng``, in the fixed order boresight, lever arm, jitter."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"`rng` must be a numpy.random.Generator, got {type(rng).__name__}")
    if isinstance(n_exposures, bool) or not isinstance(n_exposures, int | np.integer) or n_exposures < 0:
        raise ValueError(f"`n_exposures` must be a non-negative integer, got {n_exposures!r}")
    bore = rng.standard_normal(3) * np.asarray(spec.boresight_sd_rad)
    if spec.boresight_error_rad is not None:
        bore = np.asarray(spec.boresight_error_rad, float)
    lever = rng.standard_normal(3) * spec.lever_arm_sd_m
    jitter = rng.standard_normal(int(n_exposures)) * spec.jitter_sd_s
    return InstallationErrors(bore, lever, float(spec.latency_s), jitter)


def along_track_footprint_m(camera: CameraSpec, mount: CameraMount, height_above_ground_m: float) -> float:
    """Along-track (body forward) extent (m) of a nadir image at ``height_above_ground_m``:
    the sensor's extent along the body forward axis, ``|C_cb[0, 0]| w + |C_cb[0, 1]| h``
    (exact for a camera yawed by 0 or 90 deg), times ``H / f``."""
    w, h = camera.sensor_size_m
    C = mount.C_cb
    return (abs(C[0, 0]) * w + abs(C[0, 1]) * h) * height_above_ground_m / camera.focal_length_m


def trigger_times(trajectory, camera: CameraSpec, mount: CameraMount, trigger: TriggerSpec
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The recorded exposure times ``(k,)`` s and their strip numbers ``(k,)`` of a flight
    (module docstring). ValueError if a strip is not above the terrain."""
    times, strips = [], []
    for i, (a, b) in enumerate(strip_spans(trajectory)):
        if trigger.interval_s is not None:
            t = a + trigger.interval_s * np.arange(int(np.floor((b - a) / trigger.interval_s + 1e-9)) + 1)
        else:
            ts = np.linspace(a, b, max(2, int(np.ceil((b - a) * SAMPLE_HZ)) + 1))
            m = trajectory.motion(ts)
            height = float(np.mean(m.lla[:, 2])) - trigger.terrain_height_m
            if height <= 0:
                raise ValueError(f"strip {i} at {a:.1f}-{b:.1f} s flies {height:.1f} m above the "
                                 f"terrain: `terrain_height_m` must lie below the flight")
            base = (1.0 - trigger.forward_overlap) * along_track_footprint_m(camera, mount, height)
            speed = np.hypot(m.vel_n[:, 0], m.vel_n[:, 1])
            s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(ts))])
            n = int(np.floor(s[-1] / base + 1e-9)) + 1
            if n > 1 and (b - a) / (n - 1) < MIN_INTERVAL_S:
                raise ValueError(f"the camera would expose every {(b - a) / (n - 1):.2g} s on strip {i} (a "
                                 f"base of {base:.3g} m at {s[-1] / (b - a):.3g} m/s), faster than one image "
                                 f"per {MIN_INTERVAL_S:g} s: check its footprint (focal length, pixel "
                                 "pitch, image size) and its forward overlap")
            t = np.interp(base * np.arange(n), s, ts)
        times.append(t)
        strips.append(np.full(len(t), i))
    if not times:
        return np.zeros(0), np.zeros(0, np.int64)
    return np.concatenate(times), np.concatenate(strips).astype(np.int64)


@dataclass
class Exposures:
    """The images of one run.

    ``time`` (k,) recorded trigger times, s; ``true_time`` (k,) the instants the images were
    taken, s; ``strip`` (k,) strip numbers; the true IMU pose at ``true_time``: ``lla`` (k,
    3) rad/rad/m, ``vel_n`` (k, 3) m/s, ``rph`` (k, 3) rad; ``camera``; ``mount`` the
    nominal mount (what processing uses), ``true_mount`` the mount with the installation
    errors; ``errors`` the installation truth; ``terrain_height_m`` the flat terrain's
    ellipsoidal height, m.
    """

    time: np.ndarray
    true_time: np.ndarray
    strip: np.ndarray
    lla: np.ndarray
    vel_n: np.ndarray
    rph: np.ndarray
    camera: CameraSpec
    mount: CameraMount
    true_mount: CameraMount
    errors: InstallationErrors
    terrain_height_m: float

    def __len__(self) -> int:
        return len(self.time)


def simulate(trajectory, camera: CameraSpec, mount: CameraMount, trigger: TriggerSpec,
             installation: InstallationSpec, rng: np.random.Generator) -> Exposures:
    """One run's exposures of a trajectory: the trigger times (:func:`trigger_times`), the
    installation errors drawn from ``rng`` (:func:`draw_installation`) and the true IMU pose
    at the true exposure times. Exposures whose recorded or true time falls outside the
    flight are dropped (after the draws, so the draws do not depend on it)."""
    time, strip = trigger_times(trajectory, camera, mount, trigger)
    errors = draw_installation(installation, len(time), rng)
    true_time = time + errors.latency_s + errors.jitter_s
    t0, t1 = trajectory.start_time, trajectory.end_time
    keep = (time >= t0) & (time <= t1) & (true_time >= t0) & (true_time <= t1)
    errors = InstallationErrors(errors.boresight_error_rad, errors.lever_arm_error_m, errors.latency_s,
                                errors.jitter_s[keep])
    time, true_time, strip = time[keep], true_time[keep], strip[keep]
    if len(time):
        m = trajectory.motion(true_time)
        lla, vel_n, rph = m.lla, m.vel_n, m.rph
    else:
        lla = vel_n = rph = np.zeros((0, 3))
    true_mount = mount.perturbed(errors.boresight_error_rad, errors.lever_arm_error_m)
    return Exposures(time, true_time, strip, lla, vel_n, rph, camera, mount, true_mount, errors,
                     float(trigger.terrain_height_m))
