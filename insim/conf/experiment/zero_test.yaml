# @package _global_
# Zero test: exact increments, no sensor errors, no GNSS, no initial errors. The navigation
# errors are the mechanization's own (1 h at 250 Hz: about 2 mm).
#   insim experiment=zero_test
defaults:
  - override /imu: ideal
  - override /gnss: none
name: zero_test
seeds: 1
models: [m6]
compare: []
metrics:
  skip_s: 0
init: {pos_sd_m: 0, vel_sd_mps: 0, roll_pitch_sd_deg: 0, heading_sd_deg: 0}
tuning:   # the filter still needs a (tiny) noise model to propagate a covariance
  gyro: {bias_deg_per_h: 0.1, arw_deg_per_sqrt_h: 0.02}
  accel: {bias_micro_g: 100, vrw_m_per_s_per_sqrt_h: 0.03}
