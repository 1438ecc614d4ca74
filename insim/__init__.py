"""insim: simulation and Monte Carlo evaluation of loosely-coupled GPS/INS integration.

Conventions (the contract every module follows)
-----------------------------------------------
Frames
    ``i`` inertial, ``e`` ECEF, ``n`` local NED, ``b`` body forward-right-down. Names carry
    the frame: ``vel_n``, ``omega_ib_b``, ``lever_arm_b``; ``C_bn`` maps b to n.
Units
    SI and radians everywhere inside the package; datasheet units (deg/h, micro-g, ppm, ...)
    only in ``conf/``, plots and tables, converted through :mod:`insim.units`.
Position
    geodetic ``lla = (lat, lon, h)`` in rad, rad, m (WGS84, :mod:`insim.earth`).
Arrays
    time-major: ``(n, 3)``, ``(n, 3, 3)``; recursive loops are numba kernels.
Errors
    navigation: estimate minus truth (``dr_n`` NED metres, ``dv_n``, and ``phi`` with
    ``C_bn_est = (I - [phi x]) C_bn``); sensor and lever-arm errors: truth minus estimate.
    Written once in :mod:`insim.error_state`.
Randomness
    every draw takes a ``numpy.random.Generator``; run r of base seed s uses
    ``SeedSequence(s, spawn_key=(r,))`` split into IMU, GNSS and initial-error streams.

Modules
-------
units, earth, rotations            foundations
trajectory, imu, gnss, scenario    simulation (truth, exact increments, sensor errors)
strapdown, error_state, kalman,    the loosely-coupled error-state EKF
filter
metrics, montecarlo, report, plots evaluation
config, cli                        configuration (Hydra only in cli)

Plain-Python use::

    from insim import scenario, error_state, filter, metrics
    sc = scenario.build(scenario.ScenarioSpec(), seed=0, run=0)
    model = error_state.build_model("m12", error_state.PAPER_MODELS["m12"], sc.spec.imu,
                                    sc.spec.nav_sd, sc.spec.lever_arm_sd)
    sol = ekf.run(model, sc.measurements)
    row, _ = metrics.run_metrics(sol, sc, skip_s=300)
"""

__version__ = "0.1.0"
