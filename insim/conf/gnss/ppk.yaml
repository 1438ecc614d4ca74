# Post-processed kinematic (or DGPS) antenna positions: a few cm horizontal, more vertical.
# These are the schema's defaults (insim.experiments.config_groups.GnssConf):
#   rate_hz: 1
#   sd_n_m: 0.03, sd_e_m: 0.03, sd_d_m: 0.05
#   gm_sd_n_m: 0, gm_sd_e_m: 0, gm_sd_d_m: 0, gm_tau_s: 300   # optional first-order Gauss-Markov (correlated) error
#   lever_arm_m: [0.3, 0.1, -1.2]   # antenna from the IMU, body forward-right-down
#   lever_arm_sd_m: 0.02            # true lever arm = nominal + this sd (filter starts at nominal)
#   outages: []                     # [[start_s, end_s], ...] from the start of the flight
#   offset_s: 0                     # epoch offset; epochs need not fall on IMU samples
#   sd_scale: 1                     # replays only: multiplies the sigmas the filter uses
#   velocity: null                  # true: antenna velocities too (replay: null uses a file's velocity columns)
#   sd_vel_n_mps: 0.02, sd_vel_e_mps: 0.02, sd_vel_d_mps: 0.04   # their sds (Doppler velocity; also R)
