# @package _global_
# Replay a recorded log (i2Nav/KF-GINS text, or CSV with named columns; see insim.formats.logs)
# through the chosen models. The imu group gives the sensor's datasheet values as the filter
# tuning (imu.rate_hz must be the log's IMU rate); gnss.lever_arm_m the antenna lever arm
# (a data.scenario's unless given); init.* and gnss.lever_arm_sd_m the filter's initial sds.
# Errors against data.reference when given; NIS, innovations and residuals always.
#   insim experiment=replay data.imu=imu.txt data.gnss=gnss.txt data.reference=ref.txt
#   insim experiment=replay data.scenario=outputs/export/<time>/scenario.yaml   # an insim export
# Keys (all null by default): data.imu, data.gnss, data.reference, data.scenario,
# data.start_s, data.end_s, data.init.
#
# The window: data.start_s / data.end_s (log time, s) select it. It starts at the last IMU
# sample at or before data.start_s (KF-GINS takes the first at or after) and ends at the last
# at or before data.end_s; it must lie inside the reference's span. Every time below counts
# from its first sample, as a simulated flight's from its start; metrics.skip_s must be
# shorter than the window.
#
# The log's GNSS, as a simulation's keys would shape it ("given": on the command line or in
# your own experiment file):
#   gnss.outages=[[a,b],...]  removes the epochs t with a <= t - start < b (the rule of a
#                             simulated outage); they are scored as outages (outages.csv)
#   gnss.rate_hz=R   (given)  decimates: keeps the first epoch at or after each start + k/R,
#                             k >= 1; not above the log's own rate
#   gnss.sd_n_m / sd_e_m / sd_d_m (each given) replace the file's sd of that axis
#   gnss.sd_scale=F           multiplies the sds used: R = (F sd)^2, F in (0, 1000]
# Simulation keys given to a replay are errors naming the key: seed, trajectory.*,
# gnss.gm_sd_*, gnss.gm_tau_s, gnss.offset_s, export.*.
kind: replay
name: replay
seeds: 1
figure_runs: 1
compare: [[m12, m6], [m15, m12]]
metrics:
  skip_s: 0
