"""The Python front door: insim.study and insim.run_study give what the command gives, without
Hydra; the presets are library objects that conf/ repeats; typed run results."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

import insim
from insim.experiments import compose, config, rundir, study
from insim.experiments.config import ConfigError

pytestmark = pytest.mark.e2e  # end to end: the command, its files, whole studies

KEYS = {"seeds": 2, "trajectory": {"duration_s": 150.0, "lead_in_s": 10.0}, "imu": {"rate_hz": 100.0},
        "metrics": {"skip_s": 30.0}, "progress": False, "figures": False, "models": ["m6", "m12"],
        "compare": [["m12", "m6"]]}
ARGS = ["seeds=2", "trajectory.duration_s=150", "trajectory.lead_in_s=10", "imu.rate_hz=100",
        "metrics.skip_s=30", "progress=false", "figures=false", "models=[m6,m12]", "compare=[[m12,m6]]"]


def test_the_command_and_the_python_call_give_byte_identical_tables(tmp_path):
    spec = insim.study(**KEYS)
    result = insim.run_study(spec, out_dir=tmp_path / "python", note=None)
    exe = Path(sys.executable).with_name("insim")
    r = subprocess.run([str(exe), *ARGS, f"hydra.run.dir={tmp_path / 'command'}"], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    for name in rundir.TABLE_NAMES:
        assert (tmp_path / "python" / name).read_bytes() == (tmp_path / "command" / name).read_bytes(), name
    assert {p.name for p in (tmp_path / "python" / "solutions").iterdir()} == \
        {p.name for p in (tmp_path / "command" / "solutions").iterdir()}
    # in memory: the same tables as those files
    memory = insim.run_study(spec)
    assert memory.out_dir is None
    for name in memory.TABLES:
        a, b = getattr(memory, name), getattr(result, name)
        assert a.to_csv(index=False, float_format="%.10g") == b.to_csv(index=False, float_format="%.10g")
    s = memory.series("m12", 0)
    assert isinstance(s, insim.RunSeries) and s.full and s.track is not None
    assert not memory.series("m12", 1).full
    with pytest.raises(ValueError, match="no result for model 'm15'"):
        memory.series("m15", 0)
    with pytest.raises(ValueError, match="`pass_` must be one of forward"):
        memory.series("m12", 0, "smoothed")


def test_running_a_study_from_python_imports_no_hydra(tmp_path):
    code = ("import sys, insim\n"
            f"spec = insim.study(**{KEYS!r})\n"
            "res = insim.run_study(spec)\n"
            "print(len(res.runs), [m for m in sys.modules if m == 'hydra' or m.startswith('hydra.')])\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                       cwd=tmp_path)
    assert r.stdout.split(maxsplit=1) == ["4", "[]\n"] or r.stdout.strip() == "4 []", r.stdout + r.stderr


def test_study_takes_nested_or_dotted_keys_and_group_options():
    a = insim.study(trajectory={"duration_s": 1200})
    b = insim.study(keys={"trajectory.duration_s": 1200})
    assert a.config == b.config and a.scenario.trajectory == b.scenario.trajectory
    nav = insim.study(imu="navigation")
    assert nav.scenario.imu != insim.study().scenario.imu
    assert insim.study(experiment="zero_test").name == "zero_test"
    with pytest.raises(ConfigError, match=r"^`seeds`: must be at least 1, got 0$"):
        insim.study(seeds=0)
    with pytest.raises(ConfigError, match=r"^`imu`: no option 'quantum'; one of ideal, tactical"):
        insim.study(imu="quantum")
    with pytest.raises(ConfigError, match=r"^`experiment`: no experiment 'nope'"):
        insim.study(experiment="nope")
    assert isinstance(ConfigError("x"), ValueError)


def test_derive_changes_keys_and_the_fingerprint():
    base = insim.study(**KEYS)
    other = compose.derive(base, {"tuning.gyro.gm_tau_s": 60.0})
    assert other.config["tuning"]["gyro"]["gm_tau_s"] == 60.0
    assert study.fingerprint(other, "m12") != study.fingerprint(base, "m12")
    assert study.fingerprint(compose.derive(base, {}), "m12") == study.fingerprint(base, "m12")
    assert compose.overrides({"a": {"b": [1, 2]}, "c": True, "d": 0.5}) == ["a.b=[1,2]", "c=true", "d=0.5"]


@pytest.mark.parametrize("group", sorted(compose.GROUPS))
def test_the_yaml_presets_are_the_library_objects(group):
    """conf/<group>/*.yaml hold exactly the library's presets (compose.GROUPS), no more."""
    assert compose.group_file_options(group) == sorted(compose.GROUPS[group])
    for option, preset in compose.GROUPS[group].items():
        tree = OmegaConf.to_container(OmegaConf.load(compose.CONF / group / f"{option}.yaml"), resolve=False)
        assert (tree or {}) == preset, (group, option)


def test_config_yaml_chooses_the_library_defaults():
    assert compose.config_defaults() == {"hydra": "default", **compose.DEFAULTS,
                                         "experiment": compose.DEFAULT_EXPERIMENT}


def test_the_library_defaults_are_the_commands():
    from insim.simulation import scenario

    spec = insim.study()
    lib = scenario.ScenarioSpec()
    cli_spec = spec.scenario
    assert (lib.imu, lib.gnss.lever_arm_b, lib.imu_rate_hz) == (cli_spec.imu, cli_spec.gnss.lever_arm_b,
                                                              cli_spec.imu_rate_hz)
    np.testing.assert_allclose(lib.nav_sd, spec.scenario.nav_sd, rtol=1e-15)


def test_a_run_series_saves_and_loads(tmp_path):
    res = insim.run_study(insim.study(**{**KEYS, "seeds": 1, "models": ["m12"], "compare": []}))
    s = res.series("m12")
    s.save(tmp_path / "s.npz")
    back = insim.RunSeries.load(tmp_path / "s.npz")
    assert back.arrays().keys() == s.arrays().keys()
    for k, v in s.arrays().items():
        np.testing.assert_array_equal(back.arrays()[k], v)
    assert back.sensor_estimate.keys() == s.sensor_estimate.keys() == {
        "gyro_bias", "accel_bias", "gyro_scale", "accel_scale", "lever_arm"}


def test_plain_dicts_validate_without_hydra():
    tree, given = compose.compose({"seeds": 3})
    assert given == ["seeds"]
    spec = config.validate(tree, given)
    assert spec.seeds == 3 and os.environ.get("HYDRA_FULL_ERROR") in (None, "0", "1")
