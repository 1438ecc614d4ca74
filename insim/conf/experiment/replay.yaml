# @package _global_
# Replay a recorded log (i2Nav/KF-GINS text, or CSV with named columns; see insim.formats.logs)
# through the chosen models. The imu group gives the sensor's datasheet values as the filter
# tuning; gnss.lever_arm_m the antenna lever arm. Errors against data.reference when given;
# NIS, innovations and residuals always.
#   insim experiment=replay data.imu=imu.txt data.gnss=gnss.txt data.reference=ref.txt
#   insim experiment=replay data.scenario=outputs/export/<time>/scenario.yaml   # an insim export
# Keys (all null by default): data.imu, data.gnss, data.reference, data.scenario,
# data.start_s, data.end_s, data.init.
kind: replay
name: replay
seeds: 1
figure_runs: 1
compare: [[m12, m6], [m15, m12]]
metrics:
  skip_s: 0
