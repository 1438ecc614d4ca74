"""A camera study end to end (``insim camera=...``): the contract additions (runs.csv and
summary.csv columns, photos.csv, eo/ and its OpenDroneMap geo.txt, the figures), nothing of
it without a camera, every camera key's bad values as one line naming the key, SBET
trajectories flown and refused, and SBET solutions read back against their CSV."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import insim
from insim.analysis.georef import scoring
from insim.experiments import cli, compose, config, tabulate
from insim.experiments.study import fingerprint
from insim.formats import sbet

TINY = ["seeds=2", "trajectory.duration_s=150", "trajectory.lead_in_s=10", "imu.rate_hz=100",
        "metrics.skip_s=30", "progress=false", "models=[m6,m12]", "compare=[[m12,m6]]"]
LEEWARD = Path(__file__).parent / "data" / "leeward_sbet.out"
GROUND_COLUMNS = ["ground_rmse_r_m", "ground_rmse_z_m", "ground_rmse_r_px", "ground_pred_r_m",
                  "ground_pred_z_m"]


def insim_command(*args):
    exe = Path(sys.executable).with_name("insim")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "insim.experiments.cli"]
    return subprocess.run(cmd + list(args), capture_output=True, text=True, timeout=600,
                          env={**os.environ, "HYDRA_FULL_ERROR": "0"})


@pytest.fixture(scope="module")
def camera_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cam") / "out"
    r = insim_command(*TINY, "camera=large_format", "smoother=true", "solutions.format=sbet",
                      f"hydra.run.dir={out}")
    assert r.returncode == 0, r.stderr
    return out, r


@pytest.mark.e2e
def test_the_camera_columns_photos_and_eo_files(camera_run):
    out, r = camera_run
    runs = pd.read_csv(out / "runs.csv")
    cols = list(runs.columns)
    assert cols[-2:] == ["status", "reason"]
    assert cols[cols.index(GROUND_COLUMNS[0]):cols.index(GROUND_COLUMNS[0]) + 5] == GROUND_COLUMNS
    assert list(runs.columns[:len(tabulate.RUN_COLUMNS)]) == tabulate.RUN_COLUMNS
    assert runs[GROUND_COLUMNS].notna().all().all() and (runs["ground_rmse_r_m"] > 0).all()
    summary = pd.read_csv(out / "summary.csv")
    for c in GROUND_COLUMNS:
        assert {f"{c}_mean", f"{c}_ci95_lo", f"{c}_ci95_hi"} <= set(summary)
    photos = pd.read_csv(out / "photos.csv")
    assert list(photos.columns) == [*tabulate.PHOTO_KEYS, *scoring.PHOTO_COLUMNS]
    n_photos = int(runs["ground_photos"].iloc[0])
    assert n_photos >= 10 and len(photos) == 2 * 2 * 2 * n_photos       # models x passes x seeds
    assert {"centre_err_e_m", "centre_err_n_m"} <= set(photos)
    # per run, the images' centre errors are those the run's RMSE of the centres says
    g = photos[(photos.model == "m12") & (photos["pass"] == "forward") & (photos.seed == 1)]
    row = runs[(runs.model == "m12") & (runs["pass"] == "forward") & (runs.seed == 1)].iloc[0]
    assert np.sqrt(np.mean(g.centre_err_e_m ** 2 + g.centre_err_n_m ** 2)) == pytest.approx(
        row["ground_centre_rmse_r_m"], rel=1e-6)
    # eo/: the figure run's EO of every model and pass, CSV and ODM geo.txt
    eo = pd.read_csv(out / "eo" / "m12_smoothed_00000.csv")
    assert list(eo.columns) == tabulate.EO_COLUMNS and len(eo) == n_photos
    assert set(eo["crs"]) == {"EPSG:32650"} and eo["photo"].iloc[0] == "photo_00000.jpg"
    assert (eo["sd_easting_m"] > 0).all() and eo["height_m"].between(900, 1100).all()
    lines = (out / "eo" / "m12_smoothed_00000_geo.txt").read_text().splitlines()
    assert lines[0] == "EPSG:32650" and len(lines) == n_photos + 1
    fields = lines[1].split()
    assert len(fields) == 9 and fields[0] == "photo_00000.jpg"
    first = eo.iloc[0]
    np.testing.assert_allclose([float(f) for f in fields[1:7]],
                               [float(first[c]) for c in ("easting_m", "northing_m", "height_m", "yaw_deg",
                                                          "pitch_deg", "roll_deg")], atol=1e-4)
    assert {p.name for p in (out / "eo").iterdir()} == {f"{m}_{p}_00000{s}" for m in ("m6", "m12")
                                                        for p in ("forward", "smoothed")
                                                        for s in (".csv", "_geo.txt")}
    for name in ("ground_image", "ground_sources"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 10_000
    assert "ground error, mono-plotting RMSE_r" in r.stdout and "camera: " in r.stdout


@pytest.mark.e2e
def test_sbet_solutions_read_back_as_the_csv(camera_run):
    out, _ = camera_run
    for stem in ("m12_forward_00000", "m6_smoothed_00000"):
        s = sbet.read_sbet(out / "solutions" / f"{stem}.out")
        csv = pd.read_csv(out / "solutions" / f"{stem}.csv")
        assert len(s.time) == len(csv)
        np.testing.assert_allclose(s.time, csv["time_s"], atol=1e-6)
        np.testing.assert_allclose(np.degrees(s.lla[:, :2]), csv[["lat_deg", "lon_deg"]], atol=1e-11)
        np.testing.assert_allclose(s.lla[:, 2], csv["height_m"], atol=1e-6)
        np.testing.assert_allclose(s.vel_n, csv[["vel_n_mps", "vel_e_mps", "vel_d_mps"]], atol=1e-8)
        heading = np.degrees(s.rph[:, 2]) - csv["heading_deg"].to_numpy()
        np.testing.assert_allclose((heading + 180) % 360 - 180, 0.0, atol=1e-9)
        np.testing.assert_allclose(np.degrees(s.rph[:, :2]), csv[["roll_deg", "pitch_deg"]], atol=1e-9)


def test_without_a_camera_nothing_of_it():
    """The default study has no ground column, no photos table and the fingerprint it had
    before cameras existed (measured on the branch before: these values)."""
    spec = insim.study(seeds=1, trajectory={"duration_s": 150.0, "lead_in_s": 10.0}, imu={"rate_hz": 100.0},
                       metrics={"skip_s": 30.0}, models=["m12"], compare=[], progress=False, figures=False)
    assert spec.camera is None and "camera" not in spec.config
    res = insim.run_study(spec)
    assert res.photos is None and "photos" not in res.tables()
    assert not [c for c in res.runs.columns if c.startswith("ground_")]
    assert not [c for c in res.summary.columns if c.startswith("ground_")]
    assert not res.series("m12").has_photos
    default = insim.study()
    assert {m: fingerprint(default, m) for m in default.models} == {
        "m6": "ee7326da31ae2837", "m12": "9a5eec7fb168dfe6", "m15": "d786667eff8c3c8d"}
    short = insim.study(trajectory={"duration_s": 600.0}, seeds=3)
    assert fingerprint(short, "m12") == "607c1f9b80961930"
    assert fingerprint(insim.study(experiment="consistency"), "m15") == "7dab9df00fee272c"
    # the solutions' format changes no result; a camera changes the fingerprint
    assert fingerprint(insim.study(solutions={"format": "sbet"}), "m12") == fingerprint(default, "m12")
    assert fingerprint(insim.study(camera="large_format"), "m12") != fingerprint(default, "m12")


def test_the_camera_presets_are_the_library_cameras():
    from insim.simulation.camera import PRESETS

    for name, spec in PRESETS.items():
        c = insim.study(camera=name).camera.camera
        assert c == spec, name
    assert compose.DEFAULTS["camera"] == "none" and compose.GROUPS["camera"]["none"] == {}


@pytest.mark.parametrize("keys, message", [
    ({"camera.kind": "pinhole"}, r"^`camera.kind`: must be none or frame, got 'pinhole'$"),
    ({"camera.kind": "frame"}, r"^`camera.focal_length_mm`: is required with camera.kind=frame"),
    ({"camera": "large_format", "camera.focal_length_mm": 0},
     r"^`camera.focal_length_mm`: must lie in \(0, 2000\] mm"),
    ({"camera.focal_length_mm": 5000}, r"^`camera.focal_length_mm`: must lie in \(0, 2000\] mm, got 5000"),
    ({"camera.pixel_pitch_um": -1}, r"^`camera.pixel_pitch_um`: must lie in \(0, 100\] um, got -1"),
    ({"camera": "large_format", "camera.width_px": 0},
     r"^`camera.width_px`: must be an integer in \[1, 1000000\]"),
    ({"camera.height_px": 2_000_000}, r"^`camera.height_px`: must be an integer in \[1, 1000000\]"),
    ({"camera": "large_format", "camera.principal_point_px": [20000, 0]},
     r"^`camera.principal_point_px`: must lie inside the image"),
    ({"camera.principal_point_px": [1.0]},
     r"^`camera.principal_point_px`: must be 2 finite numbers, got \[1.0\]$"),
    ({"camera.lever_arm_m": [200, 0, 0]}, r"^`camera.lever_arm_m`: must be at most 100 m long"),
    ({"camera.lever_arm_m": [0, "a", 0]}, r"^`camera.lever_arm_m`"),
    ({"camera.boresight_deg": [0, 90, 0]}, r"^`camera.boresight_deg`: must be roll, pitch, yaw with"),
    ({"camera.forward_overlap_pct": 99}, r"^`camera.forward_overlap_pct`: must lie in \[0, 95\] %, got 99"),
    ({"camera.interval_s": 0}, r"^`camera.interval_s`: must lie in \[0.1, 3600\] s, got 0"),
    ({"camera.interval_s": 0.0001}, r"^`camera.interval_s`: must lie in \[0.1, 3600\] s, got 0.0001"),
    ({"camera": "large_format", "camera.width_px": 1, "camera.height_px": 1},
     r"^`camera`: the camera would expose every 0.00023 s on strip 0 .* faster than one image per 0.1 s"),
    ({"camera.terrain_height_m": 20000}, r"^`camera.terrain_height_m`: must lie in \[-1000, 9000\] m"),
    ({"camera": "large_format", "camera.terrain_height_m": 1500},
     r"^`camera.terrain_height_m`: strip 0 at .* flies -50\d.\d m above the terrain: the terrain must lie"),
    ({"camera.boresight_sd_deg": [0, 0, -1]},
     r"^`camera.boresight_sd_deg`: must lie in \[0, 5\] deg, got -1"),
    ({"camera.boresight_error_deg": [10, 0, 0]}, r"^`camera.boresight_error_deg`: must lie in \[-5, 5\] deg"),
    ({"camera.boresight_error_deg": [0, 0]}, r"^`camera.boresight_error_deg`: must be 3 finite numbers"),
    ({"camera.lever_arm_sd_m": 2}, r"^`camera.lever_arm_sd_m`: must lie in \[0, 1\] m, got 2"),
    ({"camera.latency_s": 5}, r"^`camera.latency_s`: must lie in \[-1, 1\] s, got 5"),
    ({"camera.jitter_sd_s": -0.1}, r"^`camera.jitter_sd_s`: must lie in \[0, 0.1\] s, got -0.1"),
    ({"camera.image_grid": [1, 5]}, r"^`camera.image_grid`: must be two integers in \[2, 51\]"),
    ({"camera.image_grid": [5.5, 5]}, r"^`camera.image_grid`: must be 2 integers"),
    ({"camera.crs": 12}, r"^`camera.crs`: must be an EPSG code"),
    ({"camera.crs": 1234}, r"^`camera.crs`: EPSG:1234 is not a coordinate reference system PROJ knows$"),
    ({"camera.crs": 4326}, r"^`camera.crs`: EPSG:4326 \(WGS 84\) is not a projected grid"),
    ({"camera": "large_format", "camera.crs": 27700},
     r"^`camera.crs`: EPSG:27700 \(OSGB36 / British National Grid\) is for -9.01 to 2.01 deg E"),
    ({"camera": "large_format", "trajectory.duration_s": 400, "metrics.skip_s": 350},
     r"^`camera`: gives no exposure in the scored window \(a forward overlap of 60 %, after "
     r"metrics.skip_s = 350 s"),
    ({"camera": "large_format", "camera.interval_s": 4000},
     r"^`camera.interval_s`: must lie in \[0.1, 3600\] s"),
    ({"solutions.format": "kml"}, r"^`solutions.format`: must be text or sbet, got 'kml'$"),
    ({"camera": "pinhole"}, r"^`camera`: no option 'pinhole'; one of none, large_format, medium_format$"),
])
def test_bad_camera_values_name_their_key(keys, message):
    with pytest.raises(config.ConfigError, match=message) as e:
        insim.study(keys=keys)
    assert "\n" not in str(e.value)


def test_every_camera_key_is_checked_without_a_camera():
    """Every value of the group is checked with camera=none too, as every other group's."""
    with pytest.raises(config.ConfigError, match=r"^`camera.focal_length_mm`: must lie in"):
        insim.study(keys={"camera.focal_length_mm": float("nan")})
    with pytest.raises(config.ConfigError, match=r"^`camera.latency_s`"):
        insim.study(experiment="replay", keys={"camera.latency_s": float("inf")})


def test_a_replay_refuses_a_camera(tmp_path):
    from insim.simulation import replay, scenario

    spec = scenario.ScenarioSpec(scenario.TrajectorySpec("survey_strips", (("duration_s", 60.0),)))
    log = replay.export_scenario(scenario.build(spec, 0, 0), tmp_path)["scenario"]
    with pytest.raises(config.ConfigError, match=r"^`camera\.\w+`: is not used by a replay \(it simulates"):
        cli.compose_spec(["experiment=replay", f"data.scenario={log}", "camera=large_format"])


@pytest.mark.e2e
def test_a_bad_camera_value_exits_2_with_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    r = insim_command(*TINY, "camera=large_format", "camera.jitter_sd_s=nan", f"hydra.run.dir={out}")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "insim: error: `camera.jitter_sd_s`: must lie in [0, 0.1] s, got nan"]
    assert not out.exists()


# --- SBET trajectories -------------------------------------------------------------------------
def test_a_real_sbet_flies_with_a_camera(tmp_path):
    """trajectory=file reads the public SBET (1 s at 7 km, 200 Hz): flown with GNSS at 10 Hz
    and the large-format camera every 0.1 s; its ground accuracy is the initial attitude
    uncertainty's (there is no time to learn), and the prediction says so."""
    res = insim.run_study(insim.study(keys={
        "trajectory": "file", "trajectory.path": str(LEEWARD), "metrics.skip_s": 0.0, "gnss.rate_hz": 10.0,
        "seeds": 3, "models": ["m12"], "compare": [], "camera": "large_format", "camera.interval_s": 0.1,
        "progress": False, "figures": False}))
    r = res.runs
    assert (r["ground_photos"] == 10).all() and r["status"].eq("ok").all()
    assert r["ground_gsd_m"].iloc[0] == pytest.approx(0.28, abs=0.01)         # 7 km above the ellipsoid
    assert (r["ground_rmse_r_m"] > 0.3).all() and (r["ground_rmse_r_m"] < 20).all()
    assert res.series("m12").photo_epsg == 32611                                # UTM 11N
    assert np.isnan(r["ground_rmse_z_m"]).all()          # 1 s of images seconds apart: no stereo model


@pytest.mark.parametrize("damage, message", [
    (lambda b: b[:-5],
     r"record 200 \(byte 27064\): truncated: the file's 27195 bytes are not a whole number"),
    (lambda b: b"", r"empty \(an SBET file holds records of 136 bytes\)"),
    (lambda b: b[:136 * 3], r"needs at least 6 records, has 3"),
    (lambda b: _record_set(b, 5, "lat_rad", 2.0), r"record 6 \(byte 680\): latitude 2 rad outside"),
    (lambda b: _record_set(b, 9, "time_s", 0.0),
     r"record 10 \(byte 1224\): time 0.000000 s does not increase"),
    (lambda b: _record_set(b, 2, "roll_rad", np.nan), r"record 3 \(byte 272\): roll_rad is not finite"),
])
def test_a_damaged_sbet_is_refused_naming_the_key_and_the_record(tmp_path, damage, message):
    path = tmp_path / "flight.out"
    path.write_bytes(damage(LEEWARD.read_bytes()))
    with pytest.raises(config.ConfigError, match=r"^`trajectory.path`: .*flight.out: " + message):
        insim.study(keys={"trajectory": "file", "trajectory.path": str(path), "metrics.skip_s": 0.0})


def _record_set(raw: bytes, k: int, field: str, value: float) -> bytes:
    rec = np.frombuffer(raw, dtype=sbet.RECORD_DTYPE).copy()
    rec[field][k] = value
    return rec.tobytes()


def test_a_renamed_sbet_is_read_by_its_content(tmp_path):
    path = tmp_path / "flight.bin"
    path.write_bytes(LEEWARD.read_bytes())
    spec = insim.study(keys={"trajectory": "file", "trajectory.path": str(path), "metrics.skip_s": 0.0})
    assert spec.scenario.trajectory.kind == "file"
