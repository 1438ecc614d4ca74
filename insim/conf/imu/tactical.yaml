# Tactical grade, the class of the paper's Applanix POS AV 510: gyro drift ~0.1 deg/h and
# accelerometer bias ~100 micro-g (Sun et al. 2008, the POS AV 510 of the study); scale factors of a few hundred
# ppm (residual after factory calibration). Noise densities, random walks and the Gauss-Markov
# part are our assumptions within the tactical range of Groves (2013), sec. 4.4 and Table 4.1.
# Keys not set are 0 (the schema's defaults): gm_sd_micro_g, quantum_*, and misalign_arcsec
# (no model estimates it; set it to study the effect). rate_hz is 250.
gyro:
  bias_deg_per_h: 0.1            # turn-on bias (random constant), sd per axis
  rw_deg_per_h_per_sqrt_h: 0.01  # rate random walk
  gm_sd_deg_per_h: 0.05          # first-order Gauss-Markov drift
  gm_tau_s: 600
  scale_ppm: 300
  arw_deg_per_sqrt_h: 0.02       # angle random walk
accel:
  bias_micro_g: 100
  rw_micro_g_per_sqrt_h: 10
  gm_tau_s: 600
  scale_ppm: 300
  vrw_m_per_s_per_sqrt_h: 0.03   # velocity random walk
