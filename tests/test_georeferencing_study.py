"""studies/georeferencing.py: the ASPRS class rule on known numbers, the inverse question's
scaling, the study's arguments, and a tiny end-to-end run of the command."""

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
spec_ = importlib.util.spec_from_file_location("georeferencing_study", ROOT / "studies" / "georeferencing.py")
G = importlib.util.module_from_spec(spec_)
spec_.loader.exec_module(G)


def _row(x, y, r, z, **kw):
    base = {"height_m": 1000.0, "model": "m12", "pass": "forward", "gsd_m": 0.04}
    for name, v in (("x", x), ("y", y), ("r", r), ("z", z)):
        base[f"ground_rmse_{name}_m_ci95_hi"] = v
    return {**base, **kw}


def test_the_class_rule_doubles_the_orientation_error():
    """RMSE_x 2 cm, RMSE_y 3 cm, RMSE_r 3.6 cm, RMSE_z 5 cm (upper bounds): as sensor
    orientation, Edition 1 needs X >= 2 max(x, y) = 6 cm and X >= z = 5 cm: class 7.5 cm;
    Edition 2 needs X >= 2 RMSE_H = 7.2 cm: class 7.5 cm; the ground errors themselves are of
    the 5-cm class (Edition 2). A large vertical error sets the class."""
    t = G.asprs_table(pd.DataFrame([_row(0.02, 0.03, 0.036, 0.05), _row(0.01, 0.01, 0.014, 0.30)]))
    a, b = t.iloc[0], t.iloc[1]
    assert (a.x_2014_cm, a.class_2014_cm) == pytest.approx((6.0, 7.5))
    assert (a.x_2023_cm, a.class_2023_cm, a.direct_2023_cm) == pytest.approx((7.2, 7.5, 5.0))
    assert (b.x_2014_cm, b.class_2014_cm, b.class_2023_cm) == pytest.approx((30.0, 30.0, 30.0))
    assert G.class_up(0.5) == 0.63 and G.class_up(10.0) == 10.0 and np.isnan(G.class_up(5000.0))


def _point_runs(src_b, src_t, r_tot):
    """A point's runs table: one smoothed m12 run with these mean squares' roots (m)."""
    return pd.DataFrame([{"model": "m12", "pass": "smoothed", "diverged": False, "status": "ok",
                          "ground_rmse_r_m": r_tot, "ground_rmse_z_m": 0.01,
                          "ground_src_boresight_r_m": src_b, "ground_src_boresight_z_m": 0.001,
                          "ground_src_timing_r_m": src_t, "ground_src_timing_z_m": 0.0}])


def _spec(latency_s=0.0):
    """The parts of a point's spec the inverse question reads."""
    installation = SimpleNamespace(boresight_sd_rad=np.radians([0.001, 0.001, 0.004]), latency_s=latency_s)
    return SimpleNamespace(camera=SimpleNamespace(installation=installation))


def test_the_inverse_question_scales_each_source_with_its_size():
    """Mean squares: total horizontal 4 cm^2 of which the boresight 1 cm^2 at sd s0; a 10-cm
    class allows RMSE_H 5 cm (25 cm^2): the boresight may take 25 - 3 = 22 cm^2, so sqrt(22)
    s0. The latency probe adds 9 cm^2 at 1 ms: sqrt((25 - 4) / 9) ms. Vertical room is ample."""
    done = {"default": {"runs": _point_runs(0.01, 0.0, 0.02), "spec": _spec()},
            "latency_probe": {"runs": _point_runs(0.01, 0.03, 0.02 ** 0.5 * 0.1 + 0.01)}}
    table, checks = G.inverse_table(done, 10.0, "m12", "smoothed")
    assert set(table.target_cm) == {7.5, 10.0, 12.5, 15.0, 20.0, 30.0}
    b = table[table.target_cm == 10.0].set_index("source")
    assert b.loc["boresight", "largest"] == pytest.approx(np.sqrt(22.0) * 0.001, rel=1e-9)
    assert b.loc["timing", "largest"] == pytest.approx(np.sqrt(21.0 / 9.0) * 0.001, rel=1e-9)
    assert set(checks) == {"check_boresight_10cm", "check_latency_10cm"}
    np.testing.assert_allclose(checks["check_boresight_10cm"]["camera.boresight_sd_deg"],
                               np.sqrt(22.0) * np.array([0.001, 0.001, 0.004]))


def test_the_inverse_latency_keeps_the_defaults_jitter():
    """The default flight has a trigger jitter (its timing source 1 cm^2 of the 4 cm^2
    total) and no latency; the 1 ms probe's timing is 9 cm^2, so the latency alone is 8 cm^2
    per ms^2. The jitter stays at any latency (the check point flies with it): a 10-cm class
    (25 cm^2) leaves 25 - 4 = 21 cm^2 for the latency, sqrt(21 / 8) ms, not sqrt(22 / 8). A
    latency of the default flight itself is replaced by the answer, not added to it."""
    def runs(src_t, r_tot=0.02):
        return _point_runs(0.01, src_t, r_tot)

    done = {"default": {"runs": runs(0.01), "spec": _spec()}, "latency_probe": {"runs": runs(0.03)}}
    table, checks = G.inverse_table(done, 10.0, "m12", "smoothed")
    b = table[table.target_cm == 10.0].set_index("source")
    assert b.loc["timing", "largest"] == pytest.approx(np.sqrt(21.0 / 8.0) * 0.001, rel=1e-9)
    assert checks["check_latency_10cm"]["camera.latency_s"] == pytest.approx(np.sqrt(21.0 / 8.0) * 0.001)
    # a default latency of 2 ms (4 x 8 cm^2 of its 33 cm^2 timing, 40 cm^2 in all), replaced by the
    # probe's 1 ms: the rest without it is 8 cm^2, so sqrt(17 / 8) ms
    done = {"default": {"runs": runs(0.01 * np.sqrt(33.0), r_tot=0.01 * np.sqrt(40.0)), "spec": _spec(0.002)},
            "latency_probe": {"runs": runs(0.03)}}
    b = G.inverse_table(done, 10.0, "m12", "smoothed")[0].query("target_cm == 10.0").set_index("source")
    assert b.loc["timing", "largest"] == pytest.approx(np.sqrt(17.0 / 8.0) * 0.001, rel=1e-9)


@pytest.mark.e2e
@pytest.mark.parametrize("arg, message", [
    ("heights=abc", "`heights`: must be comma-separated heights in m"),
    ("heights=10", "`heights`: must be heights above the terrain within [50, 10000] m"),
    ("full=yes", "`full`: must be true or false"),
    ("target_cm=-1", "`target_cm`: must be a class in (0, 1000] cm"),
    ("target_pass=backward", "`target_pass`: must be forward or smoothed"),
])
def test_bad_study_arguments_exit_2_with_one_line(arg, message):
    r = subprocess.run([sys.executable, str(ROOT / "studies" / "georeferencing.py"), arg],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    assert r.stderr.strip().startswith(f"georeferencing: error: {message}")
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.e2e
def test_a_tiny_study_answers_in_one_command(tmp_path):
    out = tmp_path / "geo"
    r = subprocess.run([sys.executable, str(ROOT / "studies" / "georeferencing.py"), "heights=700",
                        "seeds=2", "models=[m12]", "compare=[]", "trajectory.duration_s=420",
                        "metrics.skip_s=100", "progress=false", f"hydra.run.dir={out}"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    for name in ("default", "heights", "asprs", "budget", "inverse", "paper_pos"):
        assert (out / f"{name}.csv").exists(), name
    heights = pd.read_csv(out / "heights.csv")
    assert set(heights["pass"]) == {"forward", "smoothed"} and set(heights.height_m) == {700.0}
    assert heights["gsd_m"].iloc[0] == pytest.approx(0.028, rel=1e-3)
    assert (heights["ground_rmse_r_m_mean"] > 0).all()
    text = (out / "georeferencing.md").read_text()
    assert "ASPRS" in text and "inverse question" in text and "paper's POS class" in text
    for label in ("default", "h700", "latency_probe", "check_boresight_15cm", "check_latency_15cm"):
        assert (out / "points" / label / "runs.csv").exists(), label
        assert (out / "points" / label / "overrides.txt").read_text().startswith("insim ")
    assert (out / "figures" / "ground_height.png").exists()
    paper = pd.read_csv(out / "paper_pos.csv")
    assert (paper["pred_r_cm"] > 0).all() and list(paper["heading_sd_deg"]) == [0.008, 0.010]


@pytest.mark.e2e
def test_a_fixed_boresight_error_is_refused_in_one_line(tmp_path):
    """The inverse question scales the drawn boresight residual's sd: a fixed boresight error
    (``camera.boresight_error_deg``) has none, so the study refuses it before any run."""
    out = tmp_path / "geo"
    r = subprocess.run([sys.executable, str(ROOT / "studies" / "georeferencing.py"),
                        "camera.boresight_error_deg=[0.001,0.001,0.004]", f"hydra.run.dir={out}"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "`camera.boresight_error_deg`: the study scales the drawn boresight" in lines[0]
    assert not (out / "points").exists()
