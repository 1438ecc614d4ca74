"""Every config group composes and validates; every bad value names its key; presets set
only what differs from the schema."""

import dataclasses
import itertools
import os
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from insim.experiments import cli, config, config_groups
from insim.experiments.study import fingerprint
from insim.formats.logs import write_reference
from insim.simulation.survey import SurveyStrips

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


@pytest.mark.e2e
def test_file_trajectory(tmp_path):
    tr = SurveyStrips(duration_s=200.0, lead_in_s=10.0)
    t = np.arange(0, 200.0 + 1e-9, 0.1)
    m = tr.motion(t)
    path = tmp_path / "flight.csv"
    write_reference(path, t, m.lla, m.vel_n, m.rph)
    overrides = ["trajectory=file", f"trajectory.path={path}", "metrics.skip_s=10"]
    spec = config.validate(_compose(overrides))
    assert spec.scenario.trajectory.kind == "file"
    # the file's stamp is in the fingerprint: an edited file is not mistaken for the old one
    before = fingerprint(spec, "m12")
    write_reference(path, t, m.lla + [1e-7, 0.0, 0.0], m.vel_n, m.rph)
    os.utime(path, (1.0, 1.0))
    assert fingerprint(config.validate(_compose(overrides)), "m12") != before


@pytest.mark.parametrize(
    "overrides, message",
    [
        # run options (the root schema)
        (["seeds=0"], r"^`seeds`: must be at least 1"),
        (["seed=-1"], r"^`seed`: must be non-negative"),
        (["kind=simulate"], r"^`kind`: must be one of montecarlo, replay, export"),
        (["backend=mpi"], r"^`backend`: must be one of loky, threading, dask"),
        (["n_jobs=0"], r"^`n_jobs`"),
        (["figure_runs=-1"], r"^`figure_runs`: must be non-negative, got -1$"),
        (["+colour=red"], r"^`colour`: is not a key of insim$"),
        (["seeds=abc"], r"^`seeds`: Value 'abc' of type 'str' could not be converted to Integer"),
        # trajectory (ranges: insim.simulation.survey.SurveyParams)
        (["trajectory.speed_mps=400"], r"^`trajectory.speed_mps`: must lie in \[50, 300\] m/s, got 400.0$"),
        (["trajectory.bank_deg=70"], r"^`trajectory.bank_deg`: must lie in \(0, 60\) deg, got 70.0$"),
        (["trajectory.duration_s=0"], r"^`trajectory.duration_s`: must lie in \(0, 172800\] s, got 0.0$"),
        (["trajectory.lon_deg=nan"], r"^`trajectory.lon_deg`: must lie in \[-180, 180\] deg, got nan$"),
        (["trajectory.height_m=inf"], r"^`trajectory.height_m`: must be finite, got inf$"),
        (["trajectory.n_strips=0"], r"^`trajectory.n_strips`: must be at least 1, got 0$"),
        (["trajectory.n_strips=2.5"], r"^`trajectory.n_strips`: Value '2.5' of type 'float' could not be"),
        (["trajectory.climb_m=10"], r"^`trajectory.climb_m`: must be at least 10 s x `climb_rate_mps`"),
        (["trajectory.climb_m=300", "trajectory.climb_rate_mps=25"],
         r"^`trajectory.climb_rate_mps`: must lie in \[0, 20\) m/s, got 25.0$"),
        (["trajectory.climb_m=300", "trajectory.climb_rate_mps=0"],
         r"^`trajectory.climb_rate_mps`: must lie in \(0, 20\) m/s when `climb_m` is set, got 0.0$"),
        (["trajectory.height_m=40000"],
         r"^`trajectory.height_m`: must lie in \[-1000, 30000\] m, got 40000.0$"),
        (["trajectory.strip_length_m=3e5"],
         r"^`trajectory.strip_length_m`: must be at most 200000 m, got 300000.0$"),
        (["trajectory.n_strips=5000"], r"^`trajectory.n_strips`: must be at most 1000, got 5000$"),
        (["trajectory.strip_heading_deg=720"],
         r"^`trajectory.strip_heading_deg`: must lie in \[-360, 360\] deg"),
        (["trajectory.kind=spiral"], r"^`trajectory.kind`: must be survey_strips or file, got 'spiral'$"),
        (["trajectory=file"], r"^`trajectory.path`: is required with trajectory=file$"),
        (["trajectory=file", "trajectory.path=/nonexistent.csv"],
         r"^`trajectory.path`: .*no such trajectory file"),
        # imu (ranges: insim.base.sensors.SensorSpec; the value shown is the datasheet value)
        (["imu.rate_hz=20"], r"^`imu.rate_hz`: must lie in \[50, 2000\] Hz, got 20.0$"),
        (["imu.rate_hz=nan"], r"^`imu.rate_hz`: must lie in \[50, 2000\] Hz, got nan$"),
        (["imu.gyro.bias_deg_per_h=-0.1"],
         r"^`imu.gyro.bias_deg_per_h`: must be finite and non-negative, got -0.1$"),
        (["imu.accel.vrw_m_per_s_per_sqrt_h=inf"],
         r"^`imu.accel.vrw_m_per_s_per_sqrt_h`: must be finite and non-negative, got inf$"),
        (["imu.gyro.gm_tau_s=0"], r"^`imu.gyro.gm_tau_s`: must be finite and positive, got 0.0$"),
        (["imu.gyro.bias_deg_per_h=1e5"],
         r"^`imu.gyro.bias_deg_per_h`: must be at most 36000 deg/h, got 100000.0$"),
        (["imu.accel.bias_micro_g=2e6"],
         r"^`imu.accel.bias_micro_g`: must be at most 1e\+06 micro-g, got 2000000.0$"),
        (["+imu.gyro.drift=1"], r"^`imu.gyro.drift`: is not a key of insim$"),
        (["imu.gyro.bias_deg_per_h=abc"], r"^`imu.gyro.bias_deg_per_h`: Value 'abc' of type 'str'"),
        # tuning (ranges: SensorSpec; the key named is the tuning key)
        (["tuning.gyro.scale_ppm=-5"], r"^`tuning.gyro.scale_ppm`: must be finite and non-negative, got -5$"),
        (["tuning.accel.gm_tau_s=0"], r"^`tuning.accel.gm_tau_s`: must be finite and positive, got 0$"),
        (["tuning.gyro.arw_deg_per_sqrt_h=nan"], r"^`tuning.gyro.arw_deg_per_sqrt_h`: must be finite"),
        (["tuning.gyro.scale_ppm=abc"], r"^`tuning.gyro.scale_ppm`: must be a number, got 'abc'$"),
        (["+tuning.gyro.nonsense=1"], r"^`tuning.gyro.nonsense`: is not a key of insim$"),
        # gnss (ranges: insim.simulation.gnss.GnssSpec)
        (["gnss.rate_hz=30"], r"^`gnss.rate_hz`: must be 0 \(no GNSS\) or within \[0.1, 20\] Hz, got 30.0$"),
        (["gnss.sd_n_m=0"], r"^`gnss.sd_n_m`: must be finite and positive, got 0.0$"),
        (["gnss.sd_e_m=nan"], r"^`gnss.sd_e_m`: must be finite and positive, got nan$"),
        (["gnss.gm_sd_d_m=-1"], r"^`gnss.gm_sd_d_m`: must be finite and non-negative, got -1.0$"),
        (["gnss.gm_tau_s=0"], r"^`gnss.gm_tau_s`: must be finite and positive, got 0.0$"),
        (["gnss.lever_arm_m=[1,2]"], r"^`gnss.lever_arm_m`: must be three finite numbers .*, got \[1, 2\]$"),
        (["gnss.lever_arm_m=[0,0,nan]"], r"^`gnss.lever_arm_m`: must be three finite numbers"),
        (["gnss.lever_arm_sd_m=-0.1"], r"^`gnss.lever_arm_sd_m`: must be finite and non-negative, got -0.1$"),
        (["gnss.outages=[[10,5]]"], r"^`gnss.outages\[0\]`: must be \[start_s, end_s\], finite, with 0 <="),
        (["gnss.outages=[[0,10],[20,inf]]"], r"^`gnss.outages\[1\]`: must be"),
        (["gnss.sd_d_m=5000"], r"^`gnss.sd_d_m`: must be at most 1000 m, got 5000.0$"),
        (["gnss.outages=[[0,2e6]]"],
         r"^`gnss.outages\[0\]`: must be \[start_s, end_s\], .* <= 1e\+06, got \[0, 2"),
        (["gnss.offset_s=4000"], r"^`gnss.offset_s`: must be at most 3600 s, got 4000.0$"),
        (["gnss.lever_arm_sd_m=20"], r"^`gnss.lever_arm_sd_m`: must lie in \[0, 10\] m, got 20.0$"),
        (["gnss.offset_s=nan"], r"^`gnss.offset_s`: must be finite and non-negative, got nan$"),
        # initial errors, filter, metrics
        (["init.pos_sd_m=inf"], r"^`init.pos_sd_m`: must be finite and non-negative, got inf$"),
        (["init.heading_sd_deg=-1"], r"^`init.heading_sd_deg`: must be finite and non-negative, got -1.0$"),
        (["init.roll_pitch_sd_deg=20"], r"^`init.roll_pitch_sd_deg`: must be at most 10 deg, got 20.0$"),
        (["seed=10000000000000000000"], r"^`seed`: must be at most 2\*\*63 - 1, got 10000000000000000000$"),
        (["figure_runs=1000"], r"^`figure_runs`: must be at most 100, got 1000$"),
        (["filter.cov_rate_hz=0"], r"^`filter.cov_rate_hz`: must be finite and positive, got 0.0$"),
        (["metrics.skip_s=-1"], r"^`metrics.skip_s`: must be finite and non-negative, got -1.0$"),
        # models and compare
        (["models=[m99]"], r"^`models`: unknown model 'm99'"),
        (["models=[]"], r"^`models`: must name at least one"),
        (["models=[m6,m6]"], r"^`models`: lists a model twice$"),
        (["+model.bad=[[gyro_bias,brownian]]", "models=[bad]"],
         r"^`model.bad`: model 'bad': unknown process"),
        (["compare=[[m6,m99]]"], r"^`compare\[0\]`: unknown model"),
        (["compare=[[m6]]"], r"^`compare\[0\]`: must be a pair"),
        # export
        (["experiment=export", "export.format=xml"], r"^`export.format`: must be text or csv, got 'xml'$"),
        (["experiment=export", "export.run=-1"], r"^`export.run`: must be non-negative, got -1$"),
        (["experiment=export", "export.reference_rate_hz=nan"],
         r"^`export.reference_rate_hz`: must be finite and positive, got nan$"),
        # replay data
        (["experiment=replay"], r"^`data.imu`: is required for a replay"),
        (["experiment=replay", "data.start_s=nan"],
         r"^`data.start_s`: must be a finite time within \+-1e\+10 s \(or null\), got nan$"),
        (["data.start_s=nan"], r"^`data.start_s`: must be a finite time"),  # checked in every experiment
        # rules between groups
        (["filter.cov_rate_hz=1000"],
         r"^`filter.cov_rate_hz`: must not exceed imu.rate_hz \(250.0\), got 1000"),
        (["metrics.skip_s=4000"], r"^`metrics.skip_s`: must be less than trajectory.duration_s \(3600.0\)"),
        (["experiment=export", "export.run=3"], r"^`export.run`: must be less than seeds \(1\), got 3$"),
        (["experiment=export", "export.reference_rate_hz=300"],
         r"^`export.reference_rate_hz`: must not exceed imu.rate_hz \(250.0\), got 300.0$"),
        (["experiment=replay", "seeds=2"], r"^`seeds`: must be 1 for a replay"),
    ],
)
def test_bad_values_name_their_key(overrides, message):
    with pytest.raises(config.ConfigError, match=message) as e:
        cli.compose_spec(overrides)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("plus", ["", "+"])
@pytest.mark.parametrize("key, message", [
    ("seedz", r"^`seedz`: is not a key of insim \(did you mean `seeds`\?\)$"),
    ("gnss.rat_hz", r"^`gnss.rat_hz`: is not a key of insim \(did you mean `gnss.rate_hz`\?\)$"),
    ("imu.gyro.bias_deg_per_hh", r"^`imu.gyro.bias_deg_per_hh`: is not a key of insim "
                                 r"\(did you mean `imu.gyro.bias_deg_per_h`\?\)$"),
    ("zzzzzzzz", r"^`zzzzzzzz`: is not a key of insim$"),
])
def test_an_unknown_key_suggests_the_nearest_of_its_level(plus, key, message):
    """On the command line (with and without ``+``) and from Python the same line: the key of
    the same level at most two edits away suggested, none when there is none."""
    import insim

    with pytest.raises(config.ConfigError, match=message):
        cli.compose_spec([f"{plus}{key}=1"])
    with pytest.raises(config.ConfigError, match=message):
        insim.study(keys={key: 1})


@pytest.mark.parametrize("plus", ["", "+"])
def test_replay_init_from_the_command_line(small_log, plus):
    init = ("{lat_deg: 30, lon_deg: 114, height_m: 1000, vel_n_mps: 70, vel_e_mps: 0, vel_d_mps: 0, "
            "roll_deg: 0, pitch_deg: 2, heading_deg: 0}")
    spec = cli.compose_spec(["experiment=replay", f"data.scenario={small_log}", f"{plus}data.init={init}"])
    assert spec.replay.init[2] == 1000.0
    with pytest.raises(config.ConfigError, match=r"^`data.init.height_m`: must be a finite number, got nan$"):
        cli.compose_spec(["experiment=replay", f"data.scenario={small_log}",
                          f"{plus}data.init={init.replace('1000', 'nan')}"])


def _leaves(node, prefix=""):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, f"{prefix}{k}.")
    else:
        yield prefix[:-1], node


@pytest.mark.parametrize("group, schema", [("imu", config_groups.ImuConf), ("gnss", config_groups.GnssConf),
                                           ("trajectory", config_groups.TrajectoryConf)])
def test_presets_set_only_what_differs_from_the_schema(group, schema):
    defaults = dict(_leaves(OmegaConf.to_container(OmegaConf.structured(schema))))
    for name in _options(group):
        preset = OmegaConf.to_container(OmegaConf.load(CONF / group / f"{name}.yaml")) or {}
        for key, value in _leaves(preset):
            assert key in defaults, f"{group}/{name}.yaml: unknown key {key}"
            assert value != defaults[key], f"{group}/{name}.yaml: {key} repeats the schema default"


def test_the_schema_gives_every_key_of_the_composed_config():
    """The schema is the first entry of the defaults list: the composed config has every key,
    typed, even those no YAML file sets."""
    cfg = _compose(["imu=ideal", "gnss=ppk"])
    assert OmegaConf.get_type(cfg) is config.Config
    assert cfg.imu.gyro.gm_tau_s == 3600.0 and cfg.imu.rate_hz == 250.0
    assert cfg.gnss.lever_arm_sd_m == 0.02 and cfg.data.scenario is None and cfg.export.format == "text"
    assert dict(cfg.tuning.gyro) == dict.fromkeys(config_groups.GyroTuningConf.__dataclass_fields__)


def test_survey_schema_is_derived_from_survey_params():
    from insim.simulation.survey import SurveyParams

    names = [f.name for f in dataclasses.fields(config_groups.TrajectoryConf)]
    assert names == ["kind", *(f.name for f in dataclasses.fields(SurveyParams)), "path"]
    spec = config.validate(_compose(["trajectory.duration_s=600"]))
    expected = {**dataclasses.asdict(SurveyParams()), "duration_s": 600.0}
    assert dict(spec.scenario.trajectory.params) == expected


def test_hydra_settings_are_a_group():
    with initialize_config_module("insim.conf", version_base="1.3"):
        cfg = compose("config", return_hydra_config=True)
    h = cfg.hydra
    assert h.runtime.choices.hydra == "default"
    assert h.job.name == "insim" and h.job.chdir is False and h.help.app_name == "insim"
    dirs = OmegaConf.to_container(h, resolve=False)
    assert dirs["run"]["dir"].startswith("outputs/${name}/")
    assert dirs["sweep"]["dir"].startswith("multirun/${name}/")
    assert dirs["sweep"]["subdir"] == "${hydra.job.num}"
    assert h.help.header.startswith("insim: simulate aerial GPS/INS survey flights")


def test_plain_dict_config_without_hydra():
    """The library validates a plain dict too (no Hydra needed)."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(_compose([]), resolve=True)
    cfg["seeds"] = 3
    assert config.validate(cfg).seeds == 3
