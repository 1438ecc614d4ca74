# No sensor errors at all (zero test). The filter needs some process noise to stay
# well-posed, so pair it with gnss=none or give a tuning override.
rate_hz: 250
gyro: {bias_deg_per_h: 0, rw_deg_per_h_per_sqrt_h: 0, gm_sd_deg_per_h: 0, gm_tau_s: 3600,
       scale_ppm: 0, arw_deg_per_sqrt_h: 0, misalign_arcsec: 0, quantum_arcsec: 0}
accel: {bias_micro_g: 0, rw_micro_g_per_sqrt_h: 0, gm_sd_micro_g: 0, gm_tau_s: 3600,
        scale_ppm: 0, vrw_m_per_s_per_sqrt_h: 0, misalign_arcsec: 0, quantum_m_per_s: 0}
