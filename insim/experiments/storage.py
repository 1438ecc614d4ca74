"""Stored results of a study: one file per (model, run), ``runs/<model>_run<r>.npz``, written
atomically (with the user's umask, which ``tempfile.mkstemp`` alone would make 0600) and
checked when read.

Each file carries its configuration's fingerprint (:func:`insim.experiments.study.fingerprint`),
the result layout's version (:data:`RESULTS_VERSION`) and the code's digest. A run directory
holding another configuration's results is refused (:func:`check_results`, a
:class:`~insim.experiments.rundir.RunDirError`), never overwritten; a damaged file (empty,
truncated, not an insim result: :func:`load_result` returns None), one of an older layout or
of other code is recomputed, with a note on stderr (:func:`scan_results` sorts them); the
tables check every fingerprint again when they are built.
:func:`insim.experiments.montecarlo.run_study` holds the run directory's lock
(:class:`~insim.experiments.rundir.RunDirLock`) while it writes.
"""

from __future__ import annotations

import json
import re
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..base.files import atomic_write
from .results import PassResult, RunResult, RunSeries, save_npz
from .rundir import RunDirError
from .study import StudySpec, fingerprint

if TYPE_CHECKING:
    import pandas as pd

RESULTS_VERSION = 6
"""Layout of the stored results; a stored result of another version is recomputed (2: rows
carry ``status`` and ``reason``; 3: records at ``metrics.rate_hz`` with outages scored; 4:
the figure runs carry the navigation solution; 5: rows carry their ``pass``, and a smoothed
pass may be stored beside the forward one; 6: rows carry ``nis_vel``, the verdict tests the
velocity innovations).
Bump it whenever ``run_task``'s rows or series change."""
Note = Callable[[str], None]
CODE_MODULE = "insim.experiments.tasks"
"""The module that computes a result: the digest of its code and of every insim module it
imports (:func:`insim.base.source.digest`) is stored with each result, and a result of other
code is recomputed, with a note (a release, an edit, a ``git pull``)."""


def code_digest() -> str:
    """The digest of the code that computes results in this process ("changed" if one of
    its files changed since it was imported: such a result is recomputed next time)."""
    from ..base.source import digest

    return digest(CODE_MODULE) or "changed"

RUN_FILE = re.compile(r"^(?P<model>.+)_run(?P<run>\d{5,})\.npz$")
"""Names of stored results, ``<model>_run<r>.npz`` (see :func:`run_path`)."""


def run_path(out_dir: Path, model: str, run: int) -> Path:
    return Path(out_dir) / "runs" / f"{model}_run{run:05d}.npz"


SMOOTHED_PREFIX = "smoothed."
"""Prefix of the smoothed pass's series in a result file (its row is ``_row_smoothed``)."""


def save_result(path: Path, result: RunResult, fp: str) -> None:
    """Write one (model, run) result: its forward row and series and, if present, its
    smoothed pass, with the fingerprint, the layout version and the passes it holds
    (``_passes``)."""
    arrays = {"_row": json.dumps(result.forward.row), "_fingerprint": fp, "_version": RESULTS_VERSION,
              "_code": code_digest(), "_passes": "forward", **result.forward.series.arrays()}
    if result.smoothed is not None:
        arrays["_passes"] = "forward,smoothed"
        arrays["_row_smoothed"] = json.dumps(result.smoothed.row)
        arrays.update({SMOOTHED_PREFIX + k: v for k, v in result.smoothed.series.arrays().items()})
    save_npz(path, arrays)


_UNREADABLE = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)
"""What reading a damaged result raises (empty: EOFError; truncated: BadZipFile, ...)."""


def _header(z) -> tuple[str, int, tuple[str, ...], str]:
    """``(fingerprint, version, passes, code)`` of an open result file: results written before
    versions existed are version 1, before passes were stored hold the forward pass, and
    before the code was stored have code ""."""
    version = int(z["_version"]) if "_version" in z.files else 1
    passes = tuple(str(z["_passes"]).split(",")) if "_passes" in z.files else ("forward",)
    code = str(z["_code"]) if "_code" in z.files else ""
    return str(z["_fingerprint"]), version, passes, code


def load_result(path: Path) -> tuple[RunResult, str, int, str] | None:
    """A stored result with its fingerprint, layout version and code digest; None if the file
    cannot be read (missing, empty, truncated, not an insim result)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            forward = PassResult(json.loads(str(z["_row"])), RunSeries.from_arrays(
                {k: z[k] for k in z.files if not k.startswith(("_", SMOOTHED_PREFIX))}))
            smoothed = None
            if "_row_smoothed" in z.files:
                n = len(SMOOTHED_PREFIX)
                smoothed = PassResult(json.loads(str(z["_row_smoothed"])), RunSeries.from_arrays(
                    {k[n:]: z[k] for k in z.files if k.startswith(SMOOTHED_PREFIX)}))
            fp, version, _, code = _header(z)
            return RunResult(forward, smoothed), fp, version, code
    except (*_UNREADABLE, TypeError):  # TypeError: a series this layout does not have
        return None


def stored_header(path: Path) -> tuple[str, int, tuple[str, ...], str] | None:
    """``(fingerprint, version, passes, code)`` of a stored result (:func:`_header`), reading
    nothing else; None if the file cannot be read."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return _header(z)
    except _UNREADABLE:
        return None


def stored_fingerprint(path: Path) -> str | None:
    """The fingerprint of a stored result, reading nothing else (None if unreadable)."""
    header = stored_header(path)
    return None if header is None else header[0]


def write_csv(df: pd.DataFrame, path: Path) -> None:
    atomic_write(Path(path), lambda tmp: df.to_csv(tmp, index=False, float_format="%.10g"))


def stderr_note(message: str) -> None:
    print(f"insim: note: {message}", file=sys.stderr)


def in_study(spec: StudySpec, path: Path) -> tuple[str, int] | None:
    """(model, run) of a stored result's name if the study uses it, else None."""
    m = RUN_FILE.match(Path(path).name)
    if m is None or m["model"] not in spec.models or int(m["run"]) >= spec.seeds:
        return None
    return m["model"], int(m["run"])


def scan_results(spec: StudySpec, out_dir: Path, load: bool = False) -> dict:
    """Sort every stored result ``runs/<model>_run<r>.npz`` of a run directory into lists of
    paths: ``"current"`` (this configuration, layout and code), ``"stale"`` (an older
    layout), ``"other_code"``, ``"unsmoothed"`` (without the smoothed pass a study with the
    smoother needs), ``"damaged"`` (unreadable) and ``"foreign"`` (another configuration: its
    fingerprint differs from this study's for that model, or the model is unknown here); all
    but current and foreign are recomputed. The smoother is not in the fingerprint: the
    forward pass does not depend on it, and a study without it uses the forward pass of any
    result. Temporary files of an interrupted write are ignored. With ``load``, the current
    results the study uses are read whole (``"loaded"``: (model, run) -> RunResult); one
    unreadable beyond its header is damaged too.
    """
    out: dict = {"current": [], "stale": [], "other_code": [], "unsmoothed": [], "damaged": [],
                 "foreign": [], "loaded": {}}
    runs_dir = Path(out_dir) / "runs"
    if not runs_dir.is_dir():
        return out
    files = {p: m["model"] for p in sorted(runs_dir.iterdir())
             if (m := RUN_FILE.match(p.name)) is not None}
    known = spec.config.get("model", {}) if spec.config else {}
    fps = {m: fingerprint(spec, m) if m in known else None for m in set(files.values())}
    code = code_digest()
    for p, model in files.items():
        header = stored_header(p)
        if header is None:
            out["damaged"].append(p)
        elif header[0] != fps[model]:
            out["foreign"].append(p)
        elif header[1] != RESULTS_VERSION:
            out["stale"].append(p)
        elif header[3] != code:
            out["other_code"].append(p)
        elif spec.smoother and "smoothed" not in header[2]:
            out["unsmoothed"].append(p)
        elif load and (key := in_study(spec, p)) is not None:
            stored = load_result(p)
            if stored is None:
                out["damaged"].append(p)
            else:
                out["current"].append(p)
                out["loaded"][key] = stored[0]
        else:
            out["current"].append(p)
    return out


def check_results(spec: StudySpec, out_dir: Path, load: bool = False) -> dict:
    """:func:`scan_results`, refusing a run directory that holds another configuration's
    results: a :class:`~insim.experiments.rundir.RunDirError` of one line naming the first
    foreign file. Results of this configuration for models or runs the study does not use
    are accepted (a subset, or fewer seeds, of an earlier study)."""
    scan = scan_results(spec, out_dir, load)
    if scan["foreign"]:
        raise RunDirError(f"`hydra.run.dir`: {out_dir} holds results of another configuration "
                          f"(runs/{scan['foreign'][0].name}); choose another run directory, or "
                          "delete runs/ to start over")
    return scan
