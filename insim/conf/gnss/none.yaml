# No GNSS: free-inertial navigation (zero test). Records are kept every second.
rate_hz: 0
sd_n_m: 1
sd_e_m: 1
sd_d_m: 1
lever_arm_sd_m: 0
