"""Atomic file writes with the user's umask (:func:`atomic_write`)."""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Callable
from pathlib import Path

TEMPORARY_SUFFIX = ".tmp"
"""Suffix of the temporary file that :func:`atomic_write` writes beside its target."""


def atomic_write(path: Path, write: Callable[[Path], object]) -> None:
    """Write ``path`` atomically: ``write(tmp)`` into a new temporary file beside it
    (``.<name>.<random>.tmp``), then ``os.replace``, so a reader sees the old file or the
    new one, never part of one; the temporary file is gone afterwards whatever happened.
    It is created with mode 0666, which the kernel reduces by the umask as for any new
    file (``tempfile.mkstemp`` would leave 0600)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}{TEMPORARY_SUFFIX}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            break
        except FileExistsError:
            continue
    os.close(fd)
    try:
        write(tmp)  # opens the existing file by name: its mode stays
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
