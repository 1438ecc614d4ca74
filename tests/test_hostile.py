"""What a user can type or hand over, checked before any work with one line naming the key,
file or line (the hostile battery of the "front door" issue): logs, scenario.yaml, your own
experiment files, Hydra's settings, run directories, signals and pipes, the studies' own
arguments, the Python API."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from insim.base.records import GnssMeasurements, Measurements
from insim.experiments import cli, montecarlo, rundir
from insim.experiments.config import ConfigError
from insim.formats import logs

ROOT = Path(__file__).resolve().parents[1]
TINY = ["seeds=1", "trajectory.duration_s=150", "trajectory.lead_in_s=10", "imu.rate_hz=100",
        "metrics.skip_s=30", "progress=false", "figures=false", "models=[m6]", "compare=[]"]


def insim(*args, cwd=None, stdout=subprocess.PIPE, timeout=600):
    exe = Path(sys.executable).with_name("insim")
    return subprocess.run([str(exe), *args], stdout=stdout, stderr=subprocess.PIPE, text=True, cwd=cwd,
                          timeout=timeout, env={**os.environ, "HYDRA_FULL_ERROR": "0"})


def _one_line(r, status=2) -> str:
    lines = r.stderr.strip().splitlines()
    assert r.returncode == status and len(lines) == 1, (r.returncode, r.stderr)
    return lines[0]


# --- logs --------------------------------------------------------------------------------------
def _imu(path, n=1000, rate=200.0):
    t = np.arange(1, n + 1) / rate
    data = np.column_stack([t, np.full((n, 3), 1e-4), np.tile([0.0, 0.0, -9.8 / rate], (n, 1))])
    logs.write_table(path, "imu", data)
    return data


def test_a_huge_increment_is_refused_with_its_line(tmp_path):
    data = _imu(tmp_path / "ok.txt")
    data[500, 1] = 1e10
    logs.write_table(tmp_path / "imu.txt", "imu", data)
    with pytest.raises(logs.DataError, match=r"imu.txt:501: an angular rate of 1.146e\+14 deg/s \(at most "
                                             r"2000 deg/s; are the increments in rad and m/s"):
        logs.read_table(tmp_path / "imu.txt", "imu")
    data[500, 1], data[20, 6] = 1e-4, 100.0
    logs.write_table(tmp_path / "imu.txt", "imu", data)
    with pytest.raises(logs.DataError, match=r"imu.txt:21: an specific force of 2e\+04 m/s\^2"):
        logs.read_table(tmp_path / "imu.txt", "imu")


def test_a_doubled_imu_record_is_refused(tmp_path):
    data = _imu(tmp_path / "ok.txt")
    data = np.insert(data, 300, data[299] + [1e-6, 0, 0, 0, 0, 0, 0], axis=0)
    logs.write_table(tmp_path / "imu.txt", "imu", data)
    with pytest.raises(logs.DataError, match=r"imu.txt:301: an IMU record 1e-06 s after the one before it "
                                             r"\(median interval 0.005000 s\): a doubled record\?"):
        logs.read_table(tmp_path / "imu.txt", "imu")


@pytest.mark.parametrize("sd, shown", [(1e300, "1e\\+300"), (0.0, "0"), (-2.0, "-2")])
def test_a_gnss_sd_outside_its_range_is_refused(tmp_path, sd, shown):
    rows = np.array([[t, 30.5, 114.3, 1000.0, 0.03, 0.03, 0.05] for t in range(1, 6)], float)
    rows[3, 5] = sd
    logs.write_table(tmp_path / "gnss.txt", "gnss", rows)
    with pytest.raises(logs.DataError, match=rf"gnss.txt:4: a GNSS standard deviation of {shown} m "
                                             r"\(must lie in \(0, 1000\] m\)"):
        logs.read_table(tmp_path / "gnss.txt", "gnss")


def _log(n=2000, rate=100.0, f_z=-9.8, heading_deg=0.0):
    t = np.arange(n + 1) / rate
    dv = np.tile([0.0, 0.0, f_z / rate], (n, 1))
    ref_t = np.arange(0, n / rate, 0.1)
    vel = np.tile([70.0, 0.0, 0.0], (len(ref_t), 1))
    rph = np.tile([0.0, 0.0, np.radians(heading_deg)], (len(ref_t), 1))
    return logs.Log(t, np.zeros((n, 3)), dv, np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)),
                    ref_time=ref_t, ref_lla=np.zeros((len(ref_t), 3)), ref_vel_n=vel, ref_rph=rph)


def test_data_that_look_wrong_get_a_warning_with_the_likely_cause():
    assert logs.plausibility(_log(), "imu.txt", "ref.txt") == []
    (up,) = logs.plausibility(_log(f_z=9.8), "imu.txt", "ref.txt")
    assert up.startswith("imu.txt: the accelerometer's z axis reads +9.8 m/s^2") and "z axis up?" in up
    radians = _log(heading_deg=np.degrees(np.radians(0.0)))  # a north course
    radians.ref_vel_n[:] = [0.0, 70.0, 0.0]                 # east: 90 deg, written as 1.5708
    radians.ref_rph[:, 2] = np.radians(np.radians(90.0))
    (w,) = logs.plausibility(radians, "imu.txt", "ref.txt")
    assert w.startswith("ref.txt: its heading column follows the course of its velocity only if read as "
                        "radians")
    (w,) = logs.plausibility(_log(), "imu.txt", "ref.txt", init_heading_rad=np.radians(180.0))
    assert w.startswith("`data.init`: its heading is -180 deg from the reference's") or \
        w.startswith("`data.init`: its heading is +180 deg from the reference's")


# --- scenario.yaml -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scenario_text(tmp_path_factory):
    from insim.simulation import replay, scenario

    d = tmp_path_factory.mktemp("scenario")
    spec = scenario.ScenarioSpec(scenario.TrajectorySpec("survey_strips", (("duration_s", 60.0),)))
    path = replay.export_scenario(scenario.build(spec, 0, 0), d, imu_datasheet={
        "rate_hz": 250.0, "gyro": {"bias_deg_per_h": 0.1}, "accel": {}})["scenario"]
    return path


@pytest.mark.parametrize("edit, message", [
    (("gyro:\n    bias_deg_per_h: 0.1", "gyro: [1, 2, 3]"), r"`imu.gyro` must be a mapping of gyro datasheet "
                                                          r"keys, got \[1, 2, 3\]$"),
    (("bias_deg_per_h: 0.1", "bias_deg_per_h: abc"), r"`imu.gyro.bias_deg_per_h` must be a finite number, "
                                                     r"got 'abc'$"),
    (("bias_deg_per_h: 0.1", "bias_deg_per_h: -1"), r"`imu.gyro.bias_deg_per_h` must be finite and "
                                                    r"non-negative, got -1$"),
    (("bias_deg_per_h: 0.1", "bias_deg_per_h: 0.1\n    colour: 2"),
     r"`imu.gyro.colour` is not a gyro datasheet"),
    (("bias_deg_per_h: 0.1", "bias_deg_per_h: 0.1\n    bias_deg_per_h: 0.2"),
     r":\d+: not valid YAML \(duplicate key `bias_deg_per_h`\)"),
    (("  rate_hz: 250.0\n", "  rate_hz: 250.0\n  colour: 1\n"),
     r"`imu.colour` is not a key of the IMU datasheet"),
])
def test_a_bad_scenario_yaml_names_its_file_and_key(scenario_text, tmp_path, edit, message):
    text = scenario_text.read_text()
    assert edit[0] in text
    path = scenario_text.parent / f"scenario_{abs(hash(edit)) % 10**8}.yaml"
    path.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(ConfigError, match=rf"^`data.scenario`: {path}.*{message}") as e:
        cli.compose_spec(["experiment=replay", f"data.scenario={path}"])
    assert "\n" not in str(e.value)


# --- your own experiment files -------------------------------------------------------------------
@pytest.fixture(scope="module")
def user_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("user")
    (d / "experiment").mkdir()
    pkg = "# @package _global_\n"
    files = {"noname": "seeds: 2\n", "badkind": "kind: montecarl\n", "seedz": "seedz: 2\n",
             "syntax": "seeds: [2\n", "nopackage": None, "rundir": "hydra:\n  run:\n    dir: {run}\n"}
    for name, body in files.items():
        text = "seeds: 2\n" if body is None else pkg + body
        (d / "experiment" / f"{name}.yaml").write_text(text.replace("{run}", str(d / "run_from_file")))
    return d


def test_an_experiment_file_without_a_name_takes_the_files_name(user_dir):
    assert cli.compose_spec(["experiment=noname"], config_dir=str(user_dir)).name == "noname"
    from insim.experiments import compose

    assert compose.study(experiment="noname", config_dir=user_dir).name == "noname"


@pytest.mark.parametrize("name, message", [
    ("badkind", r"badkind.yaml: `kind`: must be one of montecarlo, replay, export, got 'montecarl'$"),
    ("seedz", r"experiment/seedz.yaml: `seedz`: is not a key of insim \(did you mean `seeds`\?\)$"),
    ("syntax", r"experiment/syntax.yaml:3: not valid YAML \(expected ',' or '\]', but got '<stream end>'\)$"),
    ("nopackage", r"nopackage.yaml: an experiment file must start with the line `# @package _global_`"),
])
def test_a_bad_experiment_file_names_the_file_and_key(user_dir, name, message):
    with pytest.raises(ConfigError, match=message) as e:
        cli.compose_spec([f"experiment={name}"], config_dir=str(user_dir))
    assert "\n" not in str(e.value)


@pytest.mark.e2e
def test_a_run_directory_set_in_an_experiment_file_is_claimed(user_dir, tmp_path):
    r = insim("-cd", str(user_dir), "experiment=rundir", *TINY, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (user_dir / "run_from_file" / "runs.csv").is_file()


# --- Hydra's settings ----------------------------------------------------------------------------
@pytest.mark.parametrize("overrides, message", [
    (["imu=../gnss/ppk"], r"^`imu`: must be the name of an option of the group imu .*got '../gnss/ppk'$"),
    (["hydra.job_logging.handlers.file.filename=/tmp/victim.txt"],
     r"^`hydra.job_logging.handlers.file.filename`: a log file must be written inside the run directory"),
    (["hydra.output_subdir=../../x"], r"^`hydra.output_subdir`: must be a directory name inside the run "
                                      r"directory"),
    (["seeds=${oc.env:INSIM_TEST_SURELY_MISSING}"], r"^`seeds`:.*INSIM_TEST_SURELY_MISSING"),
])
def test_hydra_settings_that_run_or_write_elsewhere_are_one_line(overrides, message):
    with pytest.raises(ConfigError, match=message) as e:
        cli.compose_spec(overrides)
    assert "\n" not in str(e.value)


def test_shell_completion_without_a_shell_and_slurm_without_slurm(capsys, monkeypatch):
    with pytest.raises(SystemExit) as e:
        cli.prevalidate(["--shell-completion"])
    assert e.value.code == 2
    assert capsys.readouterr().err.startswith("insim: error: `--shell-completion`: give install=bash")
    monkeypatch.setattr(cli.shutil, "which", lambda name: None)  # no sbatch on this machine
    from omegaconf import OmegaConf

    with cli._composing():
        cfg = OmegaConf.create(OmegaConf.to_container(cli._compose([]), resolve=False))
    cfg.hydra.runtime.choices["hydra/launcher"] = "submitit_slurm"
    with pytest.raises(ConfigError, match=r"^`hydra/launcher`: submitit_slurm submits jobs to Slurm, but "):
        cli.check_hydra(cfg)


# --- run directories -----------------------------------------------------------------------------
def test_a_dangling_or_looping_runs_link_is_one_line(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "runs").symlink_to(tmp_path / "nowhere")
    with pytest.raises(rundir.RunDirError, match=r"^`runs`: .* is a symbolic link to nothing"):
        rundir.check_run_dir(out)
    (out / "runs").unlink()
    (out / "runs").symlink_to(out / "runs")  # a loop
    with pytest.raises(rundir.RunDirError, match=r"^`runs`: .* is a symbolic link to nothing"):
        rundir.check_run_dir(out)


def test_a_read_only_table_is_found_before_any_work(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "runs.csv").write_text("x\n")
    real = os.access
    monkeypatch.setattr(rundir.os, "access",  # as a user without write permission (tests may run as root)
                        lambda p, mode: False if Path(p).name == "runs.csv" else real(p, mode))
    with pytest.raises(rundir.RunDirError, match=r"runs.csv is read-only"):
        rundir.check_run_dir(out)


@pytest.mark.e2e
def test_a_full_disk_is_one_line_and_keeps_what_was_written(tmp_path, monkeypatch, capsys):
    spec = cli.compose_spec(TINY + ["seeds=2"])
    out = tmp_path / "out"
    calls = []

    def full(path, result, fp):
        if calls:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        calls.append(path)
        return real(path, result, fp)

    real = montecarlo.save_result
    monkeypatch.setattr(montecarlo, "save_result", full)
    with pytest.raises(SystemExit) as e, cli.one_line_errors():
        montecarlo.run_study(spec, out, note=None)
    assert e.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("insim: error: cannot write ") and "No space left" in err[0]
    assert [p.name for p in (out / "runs").iterdir()] == [calls[0].name]


def test_figures_are_written_atomically(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from insim.experiments.plots import style

    fig = Figure()
    fig.add_subplot().plot([0, 1], [0, 1])
    style.save(fig, tmp_path / "ok")
    assert {p.name for p in tmp_path.iterdir()} == {"ok.png", "ok.pdf"}

    def killed(*a, **k):  # dies half-way through the PDF
        Path(a[0]).write_bytes(b"%PDF-1.4 partial")
        raise KeyboardInterrupt

    fig.savefig = killed
    with pytest.raises(KeyboardInterrupt):
        style.save(fig, tmp_path / "cut", pdf=True)
    assert {p.name for p in tmp_path.iterdir()} == {"ok.png", "ok.pdf"}  # no part of a file


# --- signals and pipes ---------------------------------------------------------------------------
@pytest.mark.e2e
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_stop_as_a_ctrl_c_does(tmp_path, sig):
    out = tmp_path / "out"
    exe = Path(sys.executable).with_name("insim")
    args = [*TINY[1:], "seeds=40", "n_jobs=2", "models=[m6,m12]", f"hydra.run.dir={out}"]
    run = subprocess.Popen([str(exe), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           start_new_session=True)
    t0 = time.time()
    while not (out / "runs").is_dir() or len(list((out / "runs").glob("*.npz"))) < 2:
        assert time.time() - t0 < 300 and run.poll() is None, run.stderr.read()
        time.sleep(0.05)
    children = subprocess.run(["pgrep", "-s", str(run.pid)], capture_output=True, text=True).stdout.split()
    run.send_signal(sig)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 128 + sig
    assert err.strip().splitlines()[-1] == (f"insim: terminated ({signal.Signals(sig).name}): rerun the "
                                            "same command to resume")
    assert not list((out / "runs").glob(".*.tmp"))
    time.sleep(1.0)
    alive = [p for p in children if p != str(run.pid) and Path(f"/proc/{p}").exists()
             and "insim" in Path(f"/proc/{p}/cmdline").read_text(errors="replace") + "insim"
             and Path(f"/proc/{p}/stat").read_text().split()[2] != "Z"]
    assert alive == [], "worker processes left behind"


@pytest.mark.e2e
def test_a_closed_output_pipe_ends_quietly(tmp_path):
    exe = Path(sys.executable).with_name("insim")
    cmd = f"{exe} {' '.join(TINY)} hydra.run.dir={tmp_path / 'out'} | head -1"
    r = subprocess.run(["bash", "-c", f"set -o pipefail; {cmd}"], capture_output=True, text=True, timeout=600)
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr
    assert r.stdout.startswith("insim paper:")
    # a reader gone before the job prints (unbuffered: the write happens inside Hydra's job,
    # which would report it with a traceback): quiet, exit 0
    cmd = f"PYTHONUNBUFFERED=1 {exe} {' '.join(TINY)} hydra.run.dir={tmp_path / 'out2'} | true"
    r = subprocess.run(["bash", "-c", f"{cmd}; exit ${{PIPESTATUS[0]}}"], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0 and r.stderr == "", r.stderr


@pytest.mark.e2e
def test_a_sweep_is_refused_before_hydra_touches_another_studys_directory(tmp_path):
    """Every job's directory is checked before Hydra writes the sweep: a job landing on the
    results of another configuration stops the command (the job named), and that study's
    record is left as it was; a sweep directory that is a file is one line too."""
    sweep = tmp_path / "sw"
    assert insim(*TINY, f"hydra.run.dir={sweep / '0'}").returncode == 0
    record = {p.name: p.read_bytes() for p in (sweep / "0" / ".hydra").iterdir()}
    line = _one_line(insim("-m", *TINY, "seed=3,4", f"hydra.sweep.dir={sweep}"))
    assert line.startswith("insim: error: sweep job 1 of 2 (seed=3): `hydra.run.dir`: ")
    assert "holds results of another configuration" in line
    assert {p.name: p.read_bytes() for p in (sweep / "0" / ".hydra").iterdir()} == record
    assert not (sweep / "multirun.yaml").exists()
    (tmp_path / "afile").write_text("")
    line = _one_line(insim("-m", *TINY, "seed=1,2", f"hydra.sweep.dir={tmp_path / 'afile'}"))
    assert line == f"insim: error: `hydra.sweep.dir`: {tmp_path / 'afile'} is a file, not a directory"


@pytest.mark.e2e
@pytest.mark.parametrize("sweep", [False, True])
def test_an_unreachable_dask_scheduler_is_one_line_quick_and_writes_nothing(tmp_path, sweep):
    """The scheduler is asked before Hydra makes the run (or sweep) directory."""
    t0 = time.time()
    out = tmp_path / "out"
    where = ["seeds=2,3", f"hydra.sweep.dir={out}"] if sweep else ["seeds=2", f"hydra.run.dir={out}"]
    r = insim(*["-m"] * sweep, *TINY, *where, "backend=dask", "dask_address=tcp://127.0.0.1:9")
    line = _one_line(r)
    assert line.startswith("insim: error: `dask_address`: no dask scheduler answers at tcp://127.0.0.1:9")
    assert time.time() - t0 < 60
    assert not out.exists()


# --- the studies' own arguments -----------------------------------------------------------------
@pytest.mark.e2e
@pytest.mark.parametrize("script, args, message", [
    ("benchmark.py", ["repeats=abc"], "benchmark: error: `repeats`: must be an integer, got 'abc'"),
    ("benchmark.py", ["repeats=0"], "benchmark: error: `repeats`: must lie in [2, 1000], got 0"),
    ("memory.py", ["abc"], "memory: error: `hours`: each must be a number of hours in (0, 48], got 'abc'"),
    ("memory.py", ["-1"], "memory: error: `hours`: each must be a number of hours in (0, 48], got '-1'"),
    ("memory.py", ["49"], "memory: error: `hours`: each must be a number of hours in (0, 48], got '49'"),
    ("smoother_outages.py", ["lengths=abc"], "insim: error: `lengths`: must be a comma-separated list"),
    ("smoother_outages.py", ["seeds=-1"], "insim: error: `seeds`: must be at least 1, got -1"),
    ("smoother_outages.py", ["lengths=500", "trajectory.duration_s=600"],
     "insim: error: `lengths`: the flight has no room for outages"),
    ("bundle_timing.py", ["repeats=x"], "bundle_timing: error: `repeats`: must be an integer, got 'x'"),
    ("bundle_timing.py", ["repeats=-5"], "bundle_timing: error: `repeats`: must lie in [1, 1000], got -5"),
    ("bundle_timing.py", ["seedz=1"], "bundle_timing: error: `seedz=1`: expected key=value with a key of"),
    ("smoother.py", ["smoother=false"], "insim: error: `smoother`: the study compares the smoothed pass"),
    ("georeferencing.py", ["target_model=m99"], "insim: error: `target_model`: 'm99' is not among `models`"),
])
def test_the_studies_refuse_bad_arguments_in_one_line(script, args, message):
    r = subprocess.run([sys.executable, str(ROOT / "studies" / script), *args], capture_output=True,
                       text=True, timeout=120)
    assert _one_line(r).startswith(message)


# --- the Python API ------------------------------------------------------------------------------
def _measurements(**change):
    g = GnssMeasurements(np.arange(1.0, 4.0), np.zeros((3, 3)), np.ones((3, 3)))
    kw = dict(time=np.arange(5.0), dtheta=np.zeros((4, 3)), dv=np.zeros((4, 3)), gnss=g,
              lever_arm_b=np.zeros(3), nav0=np.r_[0.5, 0.1, 100.0, 0, 0, 0, 1, 0, 0, 0])
    kw.update(change)
    return Measurements(**kw)


def test_the_python_api_refuses_what_the_kernel_cannot_run():
    _measurements()
    bad = np.zeros((4, 3))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"^`dtheta` must be finite: element \[2, 1\] is nan$"):
        _measurements(dtheta=bad)
    with pytest.raises(ValueError, match=r"^`nav0` must be finite"):
        _measurements(nav0=np.full(10, np.nan))
    with pytest.raises(ValueError, match=r"^`sd_ned` must be finite and positive: element \[0, 0\] is -1.0$"):
        GnssMeasurements(np.arange(3.0), np.zeros((3, 3)), -np.ones((3, 3)))
    with pytest.raises(TypeError, match=r"^`gnss` must be a GnssMeasurements, got NoneType$"):
        _measurements(gnss=None)
    with pytest.raises(TypeError, match=r"^`dv` must be an array of numbers, got str$"):
        _measurements(dv="abc")


# --- the Python front door -------------------------------------------------------------------
TINY_KEYS = {"seeds": 1, "trajectory": {"duration_s": 150, "lead_in_s": 10}, "imu.rate_hz": 100,
             "metrics.skip_s": 30, "progress": False, "figures": False, "models": ["m6"], "compare": []}


@pytest.mark.parametrize("keys, message", [
    ({"gnss.lever_arm_m.0": 1.0}, r"^`gnss.lever_arm_m`: must be a list, got a mapping \{'0': 1.0\}$"),
    ({"models": {"m6": 1}}, r"^`models`: must be a list, got a mapping"),
    ({"metrics": 5}, r"^`metrics`: must be a mapping of keys, got 5$"),
    ({"imu": 3}, r"^`imu`: must be the name of an option of the group imu \(ideal, tactical, navigation, "
                 r"mems\) or a mapping of its keys, got 3$"),
    ({"model": {"m77": [["nope", "constant"]]}}, r"^`model.m77`: model 'm77': unknown block quantity `nope`"),
])
def test_python_keys_of_the_wrong_shape_name_the_key(keys, message):
    """OmegaConf's merge names no key for these (`config`: Cannot merge DictConfig with
    ListConfig); a model of the library that no run uses is checked too."""
    import insim

    with pytest.raises(ConfigError, match=message):
        insim.study(keys=keys)


@pytest.mark.parametrize("override, message", [
    ("imu=3", "`imu`: must be the name of an option of the group imu (a file of conf/imu/), got 3"),
    ("+model.m77=[[gyro_bias,nope]]", "`model.m77`: model 'm77': unknown process `nope`"),
])
def test_the_command_names_the_key_of_a_group_or_an_unused_model(override, message):
    with pytest.raises(ConfigError) as e:
        cli.compose_spec([override])
    assert str(e.value).startswith(message)


def test_the_front_doors_arguments_are_checked(tmp_path):
    import insim
    from insim.experiments import compose
    from insim.experiments.results import RunSeries

    with pytest.raises(TypeError, match=r"^`spec` must be a StudySpec \(insim.study\(...\)\), got dict$"):
        insim.run_study({"seeds": 1})
    with pytest.raises(TypeError, match=r"^`keys` must be a mapping of keys to values, got 'seeds=1'$"):
        insim.study(keys="seeds=1")
    with pytest.raises(TypeError, match=r"^`config_dir` must be a directory or a list of them, got 5$"):
        insim.study(config_dir=5)
    with pytest.raises(TypeError, match=r"^`spec` must be a StudySpec"):
        compose.derive(5, {})
    spec = insim.study(keys=TINY_KEYS)
    with pytest.raises(TypeError, match=r"^`out_dir` must be a path or None, got 5$"):
        insim.run_study(spec, out_dir=5)
    (tmp_path / "figures").write_text("")  # in the way of the figures: refused before any run
    with pytest.raises(rundir.RunDirError, match=r"^`figures`: .* is a file, not a directory$"):
        insim.run_study(spec, out_dir=tmp_path, figures=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figures"]
    res = insim.run_study(spec)
    with pytest.raises(ValueError, match=r"^no result for model 'm12', run 0; models m6, runs 0-0$"):
        res.series("m12")
    with pytest.raises(TypeError, match=r"^`run` must be an integer, got '0'$"):
        res.series("m6", run="0")
    (tmp_path / "bad.npz").write_bytes(b"xx")
    np.save(tmp_path / "a.npy", np.zeros(3))
    np.savez(tmp_path / "foreign.npz", x=np.zeros(2))
    for name in ("bad.npz", "a.npy", "foreign.npz"):
        with pytest.raises(ValueError, match=rf"^{tmp_path / name}: not a series saved by RunSeries.save"):
            RunSeries.load(tmp_path / name)
    res.series("m6").save(tmp_path / "ok.npz")
    assert np.array_equal(RunSeries.load(tmp_path / "ok.npz").t_s, res.series("m6").t_s)
    arrays = res.series("m6").arrays()
    np.savez(tmp_path / "cut.npz", **{**arrays, "t_s": arrays["t_s"][:3]})
    np.savez(tmp_path / "text.npz", **{**arrays, "t_s": arrays["t_s"].astype(str)})
    with pytest.raises(ValueError, match=r"\(ValueError: `nees_nav` has \d+ records, `t_s` 3\)$"):
        RunSeries.load(tmp_path / "cut.npz")
    with pytest.raises(ValueError, match=r"\(ValueError: `t_s` holds <U\d+ values, not numbers\)$"):
        RunSeries.load(tmp_path / "text.npz")
