"""Datasheet types: the error specification of an IMU's gyro and accelerometer triads (SI).

The same spec describes the truth the simulator draws (:mod:`insim.simulation.imu`) and the
tuning the filter models take (:mod:`insim.navigation.error_state`), so it lives here, below
both. Datasheet units (deg/h, micro-g, ppm, ...) appear only in :data:`DATASHEET_KEYS` and
are converted through :mod:`insim.base.units`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from . import units


@dataclass
class SensorSpec:
    """Error spec of one sensor triad in SI units (rad, s, m). Zero switches a process off.

    Gyros: ``bias_sd`` rad/s, ``rw`` rad/s/sqrt(s), ``gm_sd`` rad/s, ``white`` rad/sqrt(s).
    Accelerometers: ``bias_sd`` m/s^2, ``rw`` m/s^2/sqrt(s), ``gm_sd`` m/s^2,
    ``white`` m/s/sqrt(s). ``gm_tau`` s, ``scale_sd`` and ``misalign_sd`` dimensionless,
    ``quantum`` rad or m/s per increment LSB.
    """

    bias_sd: float = 0.0
    rw: float = 0.0
    gm_sd: float = 0.0
    gm_tau: float = 3600.0
    scale_sd: float = 0.0
    white: float = 0.0
    misalign_sd: float = 0.0
    quantum: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"`{f.name}` must be finite and non-negative, got {v}")
        if self.gm_tau <= 0:
            raise ValueError("`gm_tau` must be positive")


@dataclass
class ImuSpec:
    """Gyro and accelerometer error specs (SI) of an IMU."""

    gyro: SensorSpec = field(default_factory=SensorSpec)
    accel: SensorSpec = field(default_factory=SensorSpec)

    @classmethod
    def from_datasheet(cls, gyro: dict, accel: dict) -> ImuSpec:
        """Build from datasheet units: the keys of :data:`DATASHEET_KEYS` (those of
        ``conf/imu/*.yaml``); missing keys are zero (``gm_tau_s`` 3600 s)."""
        return cls(sensor_from_datasheet("gyro", gyro), sensor_from_datasheet("accel", accel))


DATASHEET_KEYS = {
    "gyro": {
        "bias_sd": ("bias_deg_per_h", units.DEG_PER_H),
        "rw": ("rw_deg_per_h_per_sqrt_h", units.DEG_PER_H_PER_SQRT_H),
        "gm_sd": ("gm_sd_deg_per_h", units.DEG_PER_H),
        "gm_tau": ("gm_tau_s", 1.0),
        "scale_sd": ("scale_ppm", units.PPM),
        "white": ("arw_deg_per_sqrt_h", units.DEG_PER_SQRT_H),
        "misalign_sd": ("misalign_arcsec", units.ARCSEC),
        "quantum": ("quantum_arcsec", units.ARCSEC),
    },
    "accel": {
        "bias_sd": ("bias_micro_g", units.MICRO_G),
        "rw": ("rw_micro_g_per_sqrt_h", units.MICRO_G_PER_SQRT_H),
        "gm_sd": ("gm_sd_micro_g", units.MICRO_G),
        "gm_tau": ("gm_tau_s", 1.0),
        "scale_sd": ("scale_ppm", units.PPM),
        "white": ("vrw_m_per_s_per_sqrt_h", units.M_PER_S_PER_SQRT_H),
        "misalign_sd": ("misalign_arcsec", units.ARCSEC),
        "quantum": ("quantum_m_per_s", 1.0),
    },
}
"""Datasheet key and SI conversion factor of each :class:`SensorSpec` field, per triad."""


def sensor_from_datasheet(kind: str, values: dict) -> SensorSpec:
    """A triad's SensorSpec from datasheet values (``kind`` ``gyro`` or ``accel``)."""
    keys = DATASHEET_KEYS[kind]
    known = {k for k, _ in keys.values()}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown {kind} key `{unknown[0]}`; one of {', '.join(sorted(known))}")
    default = {"gm_tau_s": SensorSpec.gm_tau}
    return SensorSpec(**{f: float(values.get(k, default.get(k, 0.0))) * u
                         for f, (k, u) in keys.items()})
