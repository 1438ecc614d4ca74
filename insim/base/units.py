"""Named unit constants.

Inside insim every quantity is SI with angles in radians. Datasheet units appear only in
``conf/``, plots and tables, and are converted by multiplying with (or dividing by) these
constants, e.g. ``bias = 0.1 * DEG_PER_H`` gives rad/s.
"""

import math

DEG = math.pi / 180.0
"""One degree in radians."""

HOUR = 3600.0
"""One hour in seconds."""

DEG_PER_H = DEG / HOUR
"""Angular rate of 1 deg/h in rad/s."""

DEG_PER_SQRT_H = DEG / math.sqrt(HOUR)
"""Angle random walk of 1 deg/sqrt(h) in rad/sqrt(s)."""

DEG_PER_H_PER_SQRT_H = DEG_PER_H / math.sqrt(HOUR)
"""Rate random walk of 1 deg/h/sqrt(h) in rad/s/sqrt(s)."""

G0 = 9.80665
"""Standard gravity in m/s^2 (used only to express accelerometer specs in g)."""

MICRO_G = 1e-6 * G0
"""One micro-g in m/s^2."""

MILLI_G = 1e-3 * G0
"""One milli-g in m/s^2."""

MICRO_G_PER_SQRT_HZ = MICRO_G
"""Velocity random walk of 1 micro-g/sqrt(Hz) in m/s/sqrt(s)."""

M_PER_S_PER_SQRT_H = 1.0 / math.sqrt(HOUR)
"""Velocity random walk of 1 m/s/sqrt(h) in m/s/sqrt(s)."""

MICRO_G_PER_SQRT_H = MICRO_G / math.sqrt(HOUR)
"""Acceleration random walk of 1 micro-g/sqrt(h) in m/s^2/sqrt(s)."""

PPM = 1e-6
"""One part per million (dimensionless)."""

ARCSEC = DEG / 3600.0
"""One arc second in radians."""
