# No sensor errors at all (zero test): the schema's defaults, every datasheet value 0
# (gm_tau_s 3600), rate_hz 250. The filter needs some process noise to stay well-posed, so
# pair it with gnss=none or give a tuning override.
