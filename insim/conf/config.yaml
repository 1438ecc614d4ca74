# insim: one Monte Carlo experiment (default: the paper's three-model comparison).
#   insim                                  # the default experiment (about 1-2 min on 2 cores)
#   insim seeds=100 n_jobs=8               # larger
#   insim experiment=consistency           # matched m15 consistency check
#   insim -m imu=tactical,navigation gnss.rate_hz=1,10   # a sweep (Hydra multirun)
defaults:
  - trajectory: survey_strips
  - imu: tactical
  - gnss: ppk
  - model: table1
  - _self_
  - experiment: paper

kind: montecarlo
name: paper
seed: 0                   # base seed: run r uses SeedSequence(seed, spawn_key=(r,))
seeds: 20                 # number of Monte Carlo runs (each runs every model)
models: [m6, m12, m15]    # names from the model library (conf/model/)
compare: [[m12, m6], [m15, m12]]   # paired comparisons written to compare.csv
n_jobs: 2                 # parallel workers (joblib); -1 = all cores
backend: loky             # loky | threading | dask
dask_address: null        # dask scheduler address; null starts a local cluster
figures: true             # write figures/ (PNG and PDF)
progress: true            # progress bar on stderr
figure_runs: 1            # runs whose full per-epoch series are kept for figures

tuning:                   # filter tuning = the imu spec, with any non-null value here instead
  gyro: {bias_deg_per_h: null, rw_deg_per_h_per_sqrt_h: null, gm_sd_deg_per_h: null,
         gm_tau_s: null, scale_ppm: null, arw_deg_per_sqrt_h: null, misalign_arcsec: null,
         quantum_arcsec: null}
  accel: {bias_micro_g: null, rw_micro_g_per_sqrt_h: null, gm_sd_micro_g: null, gm_tau_s: null,
          scale_ppm: null, vrw_m_per_s_per_sqrt_h: null, misalign_arcsec: null,
          quantum_m_per_s: null}

init:                     # initial navigation errors (truth is perturbed; P0 matches)
  pos_sd_m: 0.1
  vel_sd_mps: 0.05
  roll_pitch_sd_deg: 0.01
  heading_sd_deg: 0.05

filter:
  cov_rate_hz: 10         # covariance propagation rate (and at every update)

metrics:
  skip_s: 300             # RMS and mean NEES over the records after this time

hydra:
  run:
    dir: outputs/${name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: insim
    chdir: false
  help:
    app_name: insim
    header: |-
      insim: simulate aerial GPS/INS survey flights and compare loosely-coupled EKF models
      over many seeds (see README.md). Default: the paper comparison (m6, m12, m15).
