"""Navigation layer: strapdown, error-state models, measurement models, Kalman steps, the EKF.

:mod:`~insim.navigation.strapdown` (WGS84 NED mechanization on increments),
:mod:`~insim.navigation.error_state` (the error-state layout, filter models as data, F),
:mod:`~insim.navigation.measurements` (measurement models returning ``(z, H, R)``),
:mod:`~insim.navigation.kalman` (generic Kalman kernels, no navigation terms) and
:mod:`~insim.navigation.ekf` (the closed-loop EKF loop, returning a ``Solution``).

May import: :mod:`insim.base`. Never the simulation layer: a filter sees
:class:`~insim.base.records.Measurements`, never how the truth was made.
"""
