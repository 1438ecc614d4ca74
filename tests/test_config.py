"""Every config group composes and validates; every bad value names its key."""

import itertools
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_module

from insim.experiments import config
from insim.simulation.survey import SurveyStrips
from insim.simulation.trajectory import write_trajectory_csv

CONF = Path(__file__).resolve().parents[1] / "insim" / "conf"


def _options(group):
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def _compose(overrides):
    with initialize_config_module("insim.conf", version_base="1.3"):
        return compose("config", overrides=overrides)


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    """A 60 s exported scenario to replay."""
    from insim.simulation import replay, scenario

    spec = scenario.ScenarioSpec(scenario.TrajectorySpec("survey_strips", (("duration_s", 60.0),)))
    d = tmp_path_factory.mktemp("log")
    return replay.export_scenario(scenario.build(spec, 0, 0), d)["scenario"]


@pytest.mark.parametrize(
    "imu, gnss, experiment",
    list(itertools.product(_options("imu"), _options("gnss"), _options("experiment"))),
)
def test_every_group_combination_validates(imu, gnss, experiment, small_log):
    extra = [f"data.scenario={small_log}"] if experiment == "replay" else []
    spec = config.validate(_compose([f"imu={imu}", f"gnss={gnss}", f"experiment={experiment}", *extra]))
    assert spec.seeds >= 1 and spec.models
    assert (spec.replay is not None) == (experiment == "replay")


def test_defaults_are_the_paper_study():
    spec = config.validate(_compose([]))
    assert list(spec.models) == ["m6", "m12", "m15"]
    assert [m.n_states for m in spec.models.values()] == [18, 24, 27]
    assert spec.scenario.imu_rate_hz == 250 and spec.scenario.gnss.rate_hz == 1
    assert spec.cov_every == 25 and spec.name == "paper"


def test_tuning_overrides_only_the_filter():
    spec = config.validate(_compose(["tuning.gyro.gm_tau_s=60"]))
    m15 = spec.models["m15"]
    assert m15.slice("gyro_bias", "gauss_markov")
    assert m15.blocks[4].tau == 60.0
    assert spec.scenario.imu.gyro.gm_tau == 600.0


def test_user_model_from_the_command_line():
    spec = config.validate(_compose(
        ["+model.m18=[[gyro_bias,random_walk],[accel_bias,random_walk],[accel_bias,gauss_markov]]",
         "models=[m6,m18]"]))
    assert spec.models["m18"].n_states == 21


def test_file_trajectory(tmp_path):
    tr = SurveyStrips(duration_s=200.0, lead_in_s=10.0)
    t = np.arange(0, 200.0 + 1e-9, 0.1)
    m = tr.motion(t)
    path = tmp_path / "flight.csv"
    write_trajectory_csv(path, t, m.lla, m.vel_n, m.rph)
    spec = config.validate(_compose(["trajectory=file", f"trajectory.path={path}", "metrics.skip_s=10"]))
    assert spec.scenario.trajectory.kind == "file"


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["seeds=0"], r"^`seeds`: must be at least 1"),
        (["seed=-1"], r"^`seed`: must be non-negative"),
        (["models=[m99]"], r"^`models`: unknown model 'm99'"),
        (["models=[]"], r"^`models`: must name at least one"),
        (["gnss.rate_hz=30"], r"^`gnss.rate_hz`: must be 0 \(no GNSS\) or within"),
        (["imu.rate_hz=20"], r"^`imu.rate_hz`: must lie in \[50, 2000\]"),
        (["backend=mpi"], r"^`backend`: must be one of loky, threading, dask"),
        (["n_jobs=0"], r"^`n_jobs`"),
        (["+imu.gyro.drift=1"], r"^`imu.gyro.drift`: Key 'drift' not in 'GyroConf'"),
        (["imu.gyro.bias_deg_per_h=-0.1"], r"^`imu.gyro.bias_deg_per_h`: must be finite and >= 0"),
        (["imu.gyro.bias_deg_per_h=abc"], r"^`imu.gyro.bias_deg_per_h`"),
        (["gnss.sd_n_m=0"], r"^`gnss.sd_n_m`: must be positive"),
        (["gnss.lever_arm_m=[1,2]"], r"^`gnss.lever_arm_m`: must be three numbers"),
        (["gnss.outages=[[10,5]]"], r"^`gnss.outages\[0\]`"),
        (["metrics.skip_s=4000"], r"^`metrics.skip_s`: must lie in"),
        (["filter.cov_rate_hz=1000"], r"^`filter.cov_rate_hz`"),
        (["trajectory.bank_deg=70"], r"^`trajectory.bank_deg`"),
        (["trajectory.duration_s=0"], r"^`trajectory.duration_s`"),
        (["tuning.gyro.scale_ppm=-5"], r"^`tuning.gyro.scale_ppm`"),
        (["+tuning.gyro.nonsense=1"], r"^`tuning.gyro.nonsense`: unknown key"),
        (["+model.bad=[[gyro_bias,brownian]]", "models=[bad]"],
         r"^`model.bad`: model 'bad': unknown process"),
        (["compare=[[m6,m99]]"], r"^`compare\[0\]`: unknown model"),
        (["trajectory=file"], r"^`trajectory.path`"),
        (["trajectory=file", "trajectory.path=/nonexistent.csv"],
         r"^`trajectory.path`: .*no such trajectory file"),
    ],
)
def test_bad_values_name_their_key(overrides, message):
    with pytest.raises(config.ConfigError, match=message) as e:
        config.validate(_compose(overrides))
    assert "\n" not in str(e.value)


def test_plain_dict_config_without_hydra():
    """The library validates a plain dict too (no Hydra needed)."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(_compose([]), resolve=True)
    cfg["seeds"] = 3
    assert config.validate(cfg).seeds == 3
