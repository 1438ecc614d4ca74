# @package _global_
# Matched-model consistency: the truth's IMU processes are exactly m15's (no accelerometer
# Markov part, no misalignment), the filter is tuned to the truth; ANEES and NIS must stay
# inside their 95 % chi-square bands at >= 90 % of epochs.
#   insim experiment=consistency
name: consistency
seeds: 50
models: [m15]
compare: []
metrics:
  skip_s: 0
imu:
  gyro: {gm_sd_deg_per_h: 0.1, gm_tau_s: 300, rw_deg_per_h_per_sqrt_h: 0.02, misalign_arcsec: 0, quantum_arcsec: 0}
  accel: {gm_sd_micro_g: 0, rw_micro_g_per_sqrt_h: 20, misalign_arcsec: 0, quantum_m_per_s: 0}
