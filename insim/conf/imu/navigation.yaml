# Navigation grade (ring-laser gyro class); values typical of Groves (2013), Table 4.1
# (gyro bias ~0.003-0.01 deg/h, accelerometer bias ~30-100 micro-g), our assumptions. Keys
# not set are 0 (gm_sd_micro_g, misalign_arcsec, quantum_*; gm_tau_s 3600); rate_hz is 250.
gyro:
  bias_deg_per_h: 0.005
  rw_deg_per_h_per_sqrt_h: 0.0005
  gm_sd_deg_per_h: 0.002
  scale_ppm: 5
  arw_deg_per_sqrt_h: 0.002
accel:
  bias_micro_g: 30
  rw_micro_g_per_sqrt_h: 2
  scale_ppm: 20
  vrw_m_per_s_per_sqrt_h: 0.005
