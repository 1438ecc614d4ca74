"""Base layer: units, the WGS84 Earth, rotations, datasheet types and cross-layer records.

Holds what every other layer needs and nothing that knows about simulation, filtering or
experiments: :mod:`~insim.base.units` (named unit constants), :mod:`~insim.base.earth`
(radii, normal gravity, Earth and transport rate, coordinates; numba kernels and numpy
wrappers), :mod:`~insim.base.rotations` (DCMs, quaternions, Euler angles, rotation vectors,
angle wrapping), :mod:`~insim.base.sensors` (the IMU datasheet types shared by the truth
simulator and the filter tuning), :mod:`~insim.base.records` (the navigation-state array
and the :class:`~insim.base.records.Measurements` a filter may see) and
:mod:`~insim.base.files` (atomic writes with the user's umask).

May import: nothing else of insim.
"""
