# No GNSS: free-inertial navigation (zero test). Records are kept every second.
rate_hz: 0
sd_n_m: 1
sd_e_m: 1
sd_d_m: 1
gm_sd_n_m: 0
gm_sd_e_m: 0
gm_sd_d_m: 0
gm_tau_s: 300
lever_arm_m: [0.3, 0.1, -1.2]
lever_arm_sd_m: 0
outages: []
offset_s: 0
