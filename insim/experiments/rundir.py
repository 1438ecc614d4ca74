"""The run directory: checked before any work, locked while a study writes into it.

A study writes only into its run directory (``hydra.run.dir``). Before anything is computed,
:func:`check_run_dir` makes sure it can hold the results: a directory (or one that can be
created), writable by this process (``os.access``, the kernel's own answer: root passes where
the permission bits do not bind root, a read-only file system fails for everybody), with
``runs/`` and, when figures are drawn, ``figures/`` directories too. :class:`RunDirLock` then
takes an exclusive ``flock`` on ``<run dir>/.insim.lock``, a file holding the holder's pid (it
stays behind, meaningless once the process ended: the lock is the kernel's and dies with the
process); a second process finding the directory locked stops with one line instead of mixing
its results with the first one's. :func:`insim.experiments.storage.check_results` refuses
stored results of another configuration.

:func:`insim.experiments.montecarlo.claim_run_dir` (before Hydra creates anything, when the
command line names the run directory) and :func:`~insim.experiments.montecarlo.guard_run_dir`
(around the task, for every run and multirun job) do all of it; a problem is a
:class:`RunDirError` of one line naming the key. The lock is re-entrant within one process, so
claiming and guarding the same directory nest.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

LOCK_NAME = ".insim.lock"
TABLE_NAMES = ("runs.csv", "summary.csv", "compare.csv", "nees.csv", "outages.csv")


class RunDirError(ValueError):
    """A run directory that cannot take this study's results (one line, naming the key)."""


def _key(path: Path, key: str = "hydra.run.dir") -> str:
    return f"`{key}`: {path}"


def check_run_dir(out_dir: Path, figures: bool = True, key: str = "hydra.run.dir") -> None:
    """Check, writing nothing, that ``out_dir`` (which need not exist yet) can take a study's
    results: a :class:`RunDirError` naming ``key`` when it or a parent of it is a file, it
    (or, before it exists, its nearest existing parent) is not writable, or ``runs``,
    ``figures`` (with ``figures``: it will be written) or a table is in the way."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise RunDirError(f"{_key(out_dir, key)} is a file, not a directory")
    if not out_dir.exists():
        parent = out_dir.parent
        while not parent.exists():
            parent = parent.parent
        if not parent.is_dir():
            raise RunDirError(f"{_key(out_dir, key)} cannot be created: {parent} is a file")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise RunDirError(f"{_key(out_dir, key)} cannot be created: {parent} is not writable")
        return
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise RunDirError(f"{_key(out_dir, key)} is not writable")
    for name in ["runs"] + (["figures"] if figures else []):
        p = out_dir / name
        if p.is_symlink() and not p.exists():  # dangling, or a loop
            raise RunDirError(f"`{name}`: {p} is a symbolic link to nothing (or a loop of links); "
                              "remove it or point it at a directory")
        if p.exists() and not p.is_dir():
            raise RunDirError(f"`{name}`: {p} is a file, not a directory")
        if p.is_dir() and not os.access(p, os.W_OK | os.X_OK):
            raise RunDirError(f"`{name}`: {p} is not writable")
    for name in TABLE_NAMES:
        p = out_dir / name
        if p.is_dir():
            raise RunDirError(f"{_key(out_dir, key)}: {name} is a directory, not a table")
        if p.exists() and not os.access(p, os.W_OK):
            raise RunDirError(f"{_key(out_dir, key)}: {name} is read-only (the study would replace it); "
                              "make it writable or choose another run directory")


class RunDirLock:
    """An exclusive, non-blocking ``flock`` on ``<out_dir>/.insim.lock``, re-entrant within
    one process (a count per directory). Creates ``out_dir`` if needed."""

    _held: dict[str, tuple[int, int]] = {}   # realpath -> (fd, count)

    def __init__(self, out_dir: Path):
        self.out_dir = Path(out_dir)

    def acquire(self) -> None:
        """Take the lock; :class:`RunDirError` if another process holds it or the directory
        cannot be written."""
        key = os.path.realpath(self.out_dir)
        if key in self._held:
            fd, n = self._held[key]
            self._held[key] = (fd, n + 1)
            return
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.out_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        except OSError as e:
            raise RunDirError(f"{_key(self.out_dir)} cannot be written ({e.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise RunDirError(f"{_key(self.out_dir)} is in use by another insim process (pid "
                              f"{pid}); wait for it to finish or choose another run "
                              "directory") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._held[key] = (fd, 1)

    def release(self) -> None:
        """Release one hold of the lock; the last one closes the file, releasing the flock."""
        key = os.path.realpath(self.out_dir)
        fd, n = self._held[key]
        if n > 1:
            self._held[key] = (fd, n - 1)
            return
        del self._held[key]
        os.close(fd)  # the file stays (unlinking it would race)

    def __enter__(self) -> RunDirLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()
