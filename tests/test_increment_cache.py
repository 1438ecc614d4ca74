"""The on-disk cache of a flight's exact IMU increments: the same bits as computing them, a
key of everything they depend on, damaged files computed again, bounded, and off on request."""

import os
import time

import numpy as np
import pytest

from insim.simulation import increment_cache as cache
from insim.simulation import scenario as S
from insim.simulation.trajectory import exact_imu


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv(cache.ENV, str(d))
    S._cached_increments.cache_clear()
    yield d
    S._cached_increments.cache_clear()


def _traj(speed=60.0):
    return S.TrajectorySpec("survey_strips", tuple(sorted({"duration_s": 120.0, "lead_in_s": 10.0,
                                                           "speed_mps": speed}.items())))


def test_increments_read_back_are_the_bits_of_a_fresh_computation(cache_dir, monkeypatch):
    traj = _traj()
    first = S._cached_increments(traj, 100.0)             # computed, then stored
    assert len(list(cache_dir.glob("*.increments.npz"))) == 1
    S._cached_increments.cache_clear()

    def never(*a):
        raise AssertionError("computed again instead of read back")

    monkeypatch.setattr(S, "_increments", never)
    again = S._cached_increments(traj, 100.0)              # read back
    fresh = exact_imu(traj.build(), 100.0, states=False)
    for a, b, c in ((first.time, again.time, fresh.time), (first.dtheta, again.dtheta, fresh.dtheta),
                    (first.dv, again.dv, fresh.dv)):
        assert a.tobytes() == b.tobytes() == c.tobytes()


def test_a_cache_file_takes_the_users_umask(cache_dir):
    old = os.umask(0o027)
    try:
        cache.store(cache.key("umask", 100.0), np.zeros(3), np.zeros((2, 3)), np.zeros((2, 3)))
    finally:
        os.umask(old)
    (path,) = cache_dir.iterdir()
    assert path.stat().st_mode & 0o777 == 0o640


def test_the_key_changes_with_the_trajectory_the_rate_and_a_trajectory_file(tmp_path):
    assert cache.key(repr(_traj()), 100.0) == cache.key(repr(_traj()), 100.0)
    assert cache.key(repr(_traj()), 100.0) != cache.key(repr(_traj(61.0)), 100.0)
    assert cache.key(repr(_traj()), 100.0) != cache.key(repr(_traj()), 200.0)
    f = tmp_path / "flight.txt"
    f.write_text("1 2 3\n")
    k = cache.key("file", 100.0, (f,))
    f.write_text("1 2 4\n")
    assert cache.key("file", 100.0, (f,)) != k


@pytest.mark.parametrize("damage", [b"", b"PK\x03\x04 cut", b"not an npz at all"])
def test_a_damaged_file_is_computed_again_and_replaced(cache_dir, damage):
    traj = _traj()
    ref = S._cached_increments(traj, 100.0)
    (path,) = cache_dir.glob("*.increments.npz")
    path.write_bytes(damage)
    S._cached_increments.cache_clear()
    again = S._cached_increments(traj, 100.0)
    assert again.dv.tobytes() == ref.dv.tobytes()
    assert cache.load(path.name.split(".")[0]) is not None  # replaced by a whole file


def test_a_file_of_the_wrong_shape_is_not_used(cache_dir):
    k = cache.key("shape", 100.0)
    cache.store(k, np.zeros(5), np.zeros((3, 3)), np.zeros((4, 3)))  # time is one too long
    assert cache.load(k) is None and not list(cache_dir.glob("*.increments.npz"))


def test_off_writes_nothing_and_an_unwritable_directory_only_means_no_cache(tmp_path, monkeypatch):
    S._cached_increments.cache_clear()
    for value in ("off", ""):
        monkeypatch.setenv(cache.ENV, value)
        assert cache.directory() is None
        S._cached_increments(_traj(), 100.0)
        S._cached_increments.cache_clear()
    blocker = tmp_path / "a file"
    blocker.write_text("")
    monkeypatch.setenv(cache.ENV, str(blocker / "cache"))  # cannot be made
    inc = S._cached_increments(_traj(), 100.0)
    assert inc.dv.shape == (len(inc.time) - 1, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a file"]
    S._cached_increments.cache_clear()


def test_the_directory_keeps_the_files_used_last(cache_dir):
    keys = [cache.key(f"flight {i}", 100.0) for i in range(cache.MAX_ENTRIES + 3)]
    now = time.time()
    cache_dir.mkdir()
    for i, k in enumerate(keys):  # written directly: storing prunes
        np.savez(cache_dir / f"{k}.increments.npz", time=np.zeros(3), dtheta=np.zeros((2, 3)),
                 dv=np.zeros((2, 3)))
        os.utime(cache_dir / f"{k}.increments.npz", (now - 1000 + i, now - 1000 + i))
    assert cache.load(keys[0]) is not None  # used now: the newest
    stale = cache_dir / f".{keys[0]}.increments.npz.0123abcd.tmp"
    stale.write_bytes(b"partial")
    os.utime(stale, (now - 2 * cache.STALE_TEMPORARY_S,) * 2)
    cache.store(keys[-1], np.zeros(3), np.zeros((2, 3)), np.zeros((2, 3)))
    kept = {p.name.split(".")[0] for p in cache_dir.glob("*.increments.npz")}
    assert len(kept) == cache.MAX_ENTRIES and keys[0] in kept and keys[-1] in kept
    assert not kept & set(keys[1:4]) and not stale.exists()


def test_the_default_directory_is_the_users_cache(monkeypatch, tmp_path):
    monkeypatch.delenv(cache.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cache.directory() == tmp_path / "insim"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache.directory() == cache.Path(os.path.expanduser("~")) / ".cache" / "insim"
