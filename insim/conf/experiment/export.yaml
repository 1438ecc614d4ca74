# @package _global_
# Export a simulated scenario (run export.run of the base seed) as a log for other tools:
# imu, gnss and reference files (KF-GINS text or CSV) and scenario.yaml (sensor spec, lever
# arm, the filter's initial state). Takes every scenario override (imu=, gnss=, trajectory.*).
#   insim experiment=export
#   insim experiment=export export.format=csv trajectory.duration_s=1800
# Keys and defaults: export.run: 0, export.format: text (or csv), export.reference_rate_hz: 10.
kind: export
name: export
seeds: 1
