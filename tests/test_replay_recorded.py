"""A scenario replays as it was recorded: its IMU rate and datasheet are the replay's
defaults (given keys win, and the console says which), the export writes exact rates, and a
reference that does not belong to the log is refused."""

import subprocess
import sys
from pathlib import Path

import pytest

from insim.experiments import cli
from insim.formats import logs


def insim(*args):
    exe = Path(sys.executable).with_name("insim")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def mems_export(tmp_path_factory):
    d = tmp_path_factory.mktemp("mems")
    r = insim("experiment=export", "imu=mems", "trajectory.duration_s=240", "trajectory.lead_in_s=10",
              "metrics.skip_s=0",
              f"hydra.run.dir={d}")
    assert r.returncode == 0, r.stderr
    return d


def test_the_export_writes_the_exact_rate(mems_export):
    assert logs.read_scenario_yaml(mems_export / "scenario.yaml")["imu_rate_hz"] == 250.0
    assert "imu_rate_hz: 250.0\n" in (mems_export / "scenario.yaml").read_text()


def test_the_recorded_imu_is_the_replays_tuning(mems_export):
    """Replayed without imu keys, a mems export is tuned with the mems datasheet it recorded
    (before, the default tactical tuning gave NEES/9 of 560-720); given keys win."""
    scen = f"data.scenario={mems_export / 'scenario.yaml'}"
    spec = cli.compose_spec(["experiment=replay", scen])
    mems = cli.compose_spec(["imu=mems", "seeds=1"])
    assert spec.scenario.imu_rate_hz == 250.0
    assert spec.config["imu"] == mems.config["imu"]
    for name in spec.models:
        assert spec.models[name].blocks == mems.models[name].blocks
    assert any("tuned with the IMU datasheet it recorded" in n for n in spec.notes)
    tactical = cli.compose_spec(["experiment=replay", scen, "imu=tactical"])
    assert tactical.config["imu"]["gyro"] != spec.config["imu"]["gyro"]
    assert any("not the one the scenario recorded" in n for n in tactical.notes)
    r = insim("experiment=replay", scen, "imu.rate_hz=200", "hydra.run.dir=/dev/null/x")
    assert r.returncode == 2 and "`imu.rate_hz`: must match the exported scenario's 250 Hz" in r.stderr


def test_a_replay_of_the_mems_export_is_consistent(mems_export, tmp_path):
    r = insim("experiment=replay", f"data.scenario={mems_export / 'scenario.yaml'}",
              "models=[m12]", "compare=[]", "figures=false", "progress=false",
              f"hydra.run.dir={tmp_path}")
    assert r.returncode == 0, r.stderr
    assert "tuned with the IMU datasheet it recorded" in r.stderr
    import pandas as pd

    runs = pd.read_csv(tmp_path / "runs.csv")
    assert runs.nees_nav.iloc[0] < 3 and runs.status.iloc[0] == "ok"


def test_a_foreign_reference_is_refused(mems_export, tmp_path):
    ref = tmp_path / "foreign.txt"
    rows = []
    for line in (mems_export / "reference.txt").read_text().splitlines():
        f = line.split()
        f[2] = f"{float(f[2]) + 0.1:.12f}"  # 11 km north: another place
        rows.append(" ".join(f))
    ref.write_text("\n".join(rows) + "\n")
    r = insim("experiment=replay", f"data.scenario={mems_export / 'scenario.yaml'}",
              f"data.reference={ref}", f"hydra.run.dir={tmp_path / 'out'}")
    assert r.returncode == 2
    line = r.stderr.strip()
    assert len(line.splitlines()) == 1 and line.startswith("insim: error: `data.reference`:")
    assert "does not belong to the log" in line and not (tmp_path / "out").exists()
