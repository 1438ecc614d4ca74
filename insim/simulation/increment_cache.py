"""The exact IMU increments of a flight, kept on disk between commands.

The exact increments of a trajectory (:func:`insim.simulation.trajectory.exact_imu`) depend
on neither the seed nor the run, and computing them costs every new process about 1.2 s per
flight hour at 250 Hz; a study's worker processes compute them once each, and so does every
later command on the same flight. This cache keeps them in files, like numba keeps its
compiled kernels, so that a warm command reads them instead (about 50 MB per flight hour at
250 Hz, read in a few tens of milliseconds).

A file's name is a SHA-256 key of everything the increments depend on: the trajectory's
description and IMU rate, the bytes of a trajectory file, the source of the modules that
compute them (every module of :mod:`insim.base` and :mod:`insim.simulation`), and the versions
of numpy and numba. So a changed trajectory, file or code never reads another's
increments: a file read back holds the bits a fresh computation gives. Files are written
atomically (a concurrent reader or writer sees a whole file or none), a file that cannot be
read is computed again and replaced, and the directory keeps the :data:`MAX_ENTRIES` files
used last.

The directory is ``$INSIM_CACHE_DIR``, else ``$XDG_CACHE_HOME/insim``, else
``~/.cache/insim``; ``INSIM_CACHE_DIR=off`` (or empty) turns the cache off.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import time as _time
from pathlib import Path

import numpy as np

from ..base.files import TEMPORARY_SUFFIX, atomic_write

ENV = "INSIM_CACHE_DIR"
"""The environment variable naming the cache directory (``off`` or empty: no cache)."""
MAX_ENTRIES = 8
"""Files kept (the ones used last): at most about 400 MB for flights of up to 1.1 h."""
FORMAT = 1
"""Layout of a cache file (part of every key)."""
STALE_TEMPORARY_S = 3600.0
"""Age after which a temporary file that a killed writer left is removed."""
_SUFFIX = ".increments.npz"
_FIELDS = ("time", "dtheta", "dv")


def directory() -> Path | None:
    """The cache directory, or None when the cache is off (see the module docstring)."""
    value = os.environ.get(ENV)
    if value is not None:
        value = value.strip()
        return None if value.lower() in ("", "off", "0", "false", "none") else Path(value)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "insim"


@functools.lru_cache(maxsize=1)
def _code_digest() -> bytes:
    """SHA-256 of the source of :mod:`insim.base` and :mod:`insim.simulation`, and of the
    versions of numpy and numba."""
    import numba

    h = hashlib.sha256(f"{FORMAT} {np.__version__} {numba.__version__}".encode())
    root = Path(__file__).resolve().parents[1]
    for package in ("base", "simulation"):
        for path in sorted((root / package).glob("*.py")):
            h.update(path.name.encode())
            h.update(path.read_bytes())
    return h.digest()


def key(description: str, rate_hz: float, files: tuple = ()) -> str:
    """The cache key of the increments of the trajectory ``description`` (its exact,
    deterministic repr) at ``rate_hz``, whose truth also depends on the bytes of ``files``."""
    h = hashlib.sha256(_code_digest())
    h.update(f"{description}\0{float(rate_hz)!r}".encode())
    for path in files:
        h.update(Path(path).read_bytes())
    return h.hexdigest()


def load(k: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(time (n+1,), dtheta (n, 3), dv (n, 3))`` stored under key ``k``, or None (no cache,
    no such file, or a file that cannot be read, which is then removed)."""
    d = directory()
    if d is None:
        return None
    path = d / f"{k}{_SUFFIX}"
    try:
        with np.load(path, allow_pickle=False) as z:
            time, dtheta, dv = (z[f] for f in _FIELDS)
    except FileNotFoundError:
        return None
    except Exception:  # damaged (truncated, empty, foreign): computed again
        with contextlib.suppress(OSError):
            path.unlink()
        return None
    n = len(time) - 1
    if not (time.ndim == 1 and n >= 1 and dtheta.shape == (n, 3) and dv.shape == (n, 3)
            and all(a.dtype == np.float64 for a in (time, dtheta, dv))):
        with contextlib.suppress(OSError):
            path.unlink()
        return None
    with contextlib.suppress(OSError):
        os.utime(path)  # used now: kept over the older files
    return time, dtheta, dv


def store(k: str, time: np.ndarray, dtheta: np.ndarray, dv: np.ndarray) -> None:
    """Store increments under key ``k`` (atomically, with the user's umask), then keep the
    :data:`MAX_ENTRIES` files used last. Does nothing when the cache is off; a directory that
    cannot be written only means no cache (the computation never fails for it)."""
    d = directory()
    if d is None:
        return
    try:
        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:  # a file object: savez would add ".npz" to a name
                np.savez(f, time=time, dtheta=dtheta, dv=dv)

        atomic_write(d / f"{k}{_SUFFIX}", write)
        _prune(d)
    except OSError:
        return


def _prune(d: Path) -> None:
    """Remove all but the :data:`MAX_ENTRIES` cache files used last, and the temporary files
    of writers killed more than :data:`STALE_TEMPORARY_S` ago."""
    entries, now = [], _time.time()
    for p in d.glob(f"*{_SUFFIX}"):
        with contextlib.suppress(OSError):
            entries.append((p.stat().st_mtime, p))
    for p in d.glob(f".*{_SUFFIX}.*{TEMPORARY_SUFFIX}"):
        with contextlib.suppress(OSError):
            if now - p.stat().st_mtime > STALE_TEMPORARY_S:
                p.unlink()
    entries.sort(reverse=True)
    for _, p in entries[MAX_ENTRIES:]:
        with contextlib.suppress(OSError):
            p.unlink()
