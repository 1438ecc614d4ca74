# Consumer/industrial MEMS IMU; values typical of Groves (2013), Table 4.1 (gyro bias
# 10-1000 deg/h, accelerometer bias 1-10 milli-g), our assumptions. Keys not set are 0
# (misalign_arcsec, quantum_*); rate_hz is 250.
gyro:
  bias_deg_per_h: 10
  rw_deg_per_h_per_sqrt_h: 1
  gm_sd_deg_per_h: 5
  gm_tau_s: 300
  scale_ppm: 1000
  arw_deg_per_sqrt_h: 0.2
accel:
  bias_micro_g: 2000
  rw_micro_g_per_sqrt_h: 100
  gm_sd_micro_g: 500
  gm_tau_s: 300
  scale_ppm: 1000
  vrw_m_per_s_per_sqrt_h: 0.1
