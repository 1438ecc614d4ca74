"""A study's results as types: the series of one pass of one run (:class:`RunSeries`), that
pass with its ``runs.csv`` row (:class:`PassResult`), one (model, run) with its passes
(:class:`RunResult`) and a whole study (:class:`StudyResult`).

A :class:`RunSeries` holds what the tables need of every run at the *epoch records* (the GNSS
epochs and a 1 Hz grid, :func:`insim.base.records.record_indices`); a *figure run*
(``StudySpec.figure_runs``) also its full record (every ``metrics.rate_hz`` record), run 0 the
flown ground track. Its named arrays (:meth:`RunSeries.arrays`) are what :meth:`RunSeries.save`
writes to a ``.npz`` file (:meth:`RunSeries.load`), and the layout of a study's result files
(:mod:`insim.experiments.storage`).
"""

from __future__ import annotations

import dataclasses
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

    from .study import StudySpec

PASSES = ("forward", "smoothed")
"""The passes of a model: the filter, and with ``StudySpec.smoother`` the RTS smoother over it."""
GAP_COLUMNS = ["start_s", "end_s", "duration_s", "pos_max_m", "pos_end_m", "vel_end_mps",
               "heading_end_deg", "vel_max_mps", "level_max_deg", "heading_max_deg"]
"""Columns of :attr:`RunSeries.outages` and of ``outages.csv`` (one row per GNSS gap,
:func:`insim.analysis.metrics.outage_table`)."""
_SENSOR_PREFIXES = {"sensor_estimate": "est_", "sensor_sd": "sd_", "sensor_truth": "true_"}


def save_npz(path: str | Path, arrays: dict) -> None:
    """Write named arrays to ``path`` as ``.npz``, atomically (into an open file: given a
    name, ``np.savez`` would add ``.npz`` to the temporary one's)."""
    from ..base.files import atomic_write

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)

    atomic_write(Path(path), write)


@dataclass
class RunSeries:
    """The per-epoch series of one pass of one (model, run).

    At the epoch records (e,): ``t_s`` times from the start (s), ``nees_nav`` NEES / 9,
    ``nis_epoch`` NIS / 3 (NaN at records without a GNSS epoch), ``epoch_err`` (e, 9) the
    errors against truth (position NED m, velocity NED m/s, roll, pitch, heading rad; NaN
    without truth) and ``epoch_sd`` (e, 9) the filter sds of the same quantities (both
    float32: 130 kB each per flight hour). At the GNSS epochs (g,): ``gnss_t_s`` and ``nis``
    (NIS / 3). The GNSS gaps: ``gaps`` (k, 2) s from the start, and ``outages`` (k, 10)
    one row per gap (:data:`GAP_COLUMNS`).

    Run 0 only: the flown ground track ``track_t_s`` (k,) s and ``track_lla`` (k, 3)
    rad/rad/m at about 1 Hz (:func:`insim.analysis.metrics.flown_track`).

    Figure runs only (:attr:`full`), at every record (m,) (``rec_t_s``; ``rec_epoch`` marks
    the epoch records; ``t0_s`` is the start time): the solution ``sol_lla``, ``sol_vel_n``,
    ``sol_rph`` (m, 3), its errors ``nav_err`` (m, 9) and ``rph_err`` (m, 3), sigmas
    ``sigma`` (m, n) and ``rph_sigma`` (m, 3); per sensor quantity of the model its total
    estimate, sd and (when the truth is known) truth (``sensor_estimate[q]``,
    ``sensor_sd[q]``, ``sensor_truth[q]``, (m, 3)); at the GNSS epochs the innovations
    ``innovation`` (g, 3), their sds ``innovation_sd`` and the ``residual`` (SI units).

    With a camera (:attr:`has_photos`), every run: at its k scored exposures ``photo_t_s``
    (k,) recorded times from the start (s), ``photo_strip`` (k,) and ``photos`` (k, 17)
    float32, the EO errors, their predicted sds and the ground errors of each image
    (:data:`insim.analysis.georef.scoring.PHOTO_COLUMNS`, in their units); figure runs also
    ``photo_eo`` (k, 9) the estimated EO in the map grid (easting, northing, ellipsoidal
    height m; omega, phi, kappa rad; the camera's yaw, pitch, roll rad), ``photo_grid_err``
    (k, p, 2) float32 the mono-plotting errors at the image grid ``photo_pixels`` (p, 2)
    (col, row px) along the image's axes (its right and its top, m) and ``photo_epsg`` the
    grid's EPSG code.
    """

    t_s: np.ndarray
    nees_nav: np.ndarray
    nis_epoch: np.ndarray
    epoch_err: np.ndarray
    epoch_sd: np.ndarray
    gnss_t_s: np.ndarray
    nis: np.ndarray
    gaps: np.ndarray
    outages: np.ndarray
    # optional (None where the run does not carry them; see the class docstring)
    track_t_s: Any = None
    track_lla: Any = None
    t0_s: Any = None
    rec_t_s: Any = None
    rec_epoch: Any = None
    sol_lla: Any = None
    sol_vel_n: Any = None
    sol_rph: Any = None
    nav_err: Any = None
    rph_err: Any = None
    sigma: Any = None
    rph_sigma: Any = None
    innovation: Any = None
    innovation_sd: Any = None
    residual: Any = None
    photo_t_s: Any = None
    photo_strip: Any = None
    photos: Any = None
    photo_eo: Any = None
    photo_grid_err: Any = None
    photo_pixels: Any = None
    photo_epsg: Any = None
    sensor_estimate: dict[str, np.ndarray] = field(default_factory=dict)
    sensor_sd: dict[str, np.ndarray] = field(default_factory=dict)
    sensor_truth: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def full(self) -> bool:
        """Whether this is a figure run's series, with the full record."""
        return self.sol_lla is not None

    @property
    def has_photos(self) -> bool:
        """Whether the run had a camera (its exposures' EO and ground errors)."""
        return self.photos is not None

    @property
    def track(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The flown ground track ``(t_s, lla)``, or None (a run other than run 0)."""
        return None if self.track_t_s is None else (self.track_t_s, self.track_lla)

    def arrays(self) -> dict[str, np.ndarray]:
        """The series as named arrays (the names of the result files)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in _SENSOR_PREFIXES:
                out.update({_SENSOR_PREFIXES[f.name] + q: np.asarray(v) for q, v in value.items()})
            elif value is not None:
                out[f.name] = np.asarray(value)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> RunSeries:
        """The series of named arrays (:meth:`arrays`); a name it does not know is an error."""
        names = {f.name for f in dataclasses.fields(cls)} - set(_SENSOR_PREFIXES)
        kw: dict[str, Any] = {k: {} for k in _SENSOR_PREFIXES}
        for name, value in arrays.items():
            if name in names:
                kw[name] = float(value) if name == "t0_s" else int(value) if name == "photo_epsg" else value
                continue
            for key, prefix in _SENSOR_PREFIXES.items():
                if name.startswith(prefix):
                    kw[key][name[len(prefix):]] = value
                    break
            else:
                raise KeyError(f"`{name}` is not a series of a run")
        return cls(**kw)

    def save(self, path: str | Path) -> None:
        """Write the series to ``path`` (``.npz``, atomically)."""
        save_npz(path, self.arrays())

    @classmethod
    def load(cls, path: str | Path) -> RunSeries:
        """The series saved at ``path`` by :meth:`save` (a ValueError naming the file for
        anything else)."""
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            series = cls.from_arrays(arrays)
            for name, a in arrays.items():
                if not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
                    raise ValueError(f"`{name}` holds {a.dtype} values, not numbers")
            for name, of in (("nees_nav", "t_s"), ("nis_epoch", "t_s"), ("epoch_err", "t_s"),
                             ("epoch_sd", "t_s"), ("nis", "gnss_t_s")):
                if len(getattr(series, name)) != len(getattr(series, of)):
                    raise ValueError(f"`{name}` has {len(getattr(series, name))} records, "
                                     f"`{of}` {len(getattr(series, of))}")
            return series
        except FileNotFoundError:
            raise
        except (OSError, ValueError, TypeError, KeyError, AttributeError, zipfile.BadZipFile) as e:
            raise ValueError(f"{path}: not a series saved by RunSeries.save ({type(e).__name__}: "
                             f"{' '.join(str(e).split())[:200]})") from None


@dataclass
class PassResult:
    """One pass of one (model, run): its ``runs.csv`` row and its series."""

    row: dict
    series: RunSeries


@dataclass
class RunResult:
    """One (model, run): its forward pass and, with the smoother, its smoothed pass."""

    forward: PassResult
    smoothed: PassResult | None = None

    def passes(self) -> dict[str, PassResult]:
        """The passes it holds, by name (:data:`PASSES`)."""
        return {"forward": self.forward, **({"smoothed": self.smoothed} if self.smoothed else {})}


def by_pass(results: dict[tuple[str, int], RunResult], smoothed: bool) -> dict[str, dict]:
    """The results by pass: ``{"forward": {(model, run): PassResult}, "smoothed": {...}}``, the
    smoothed pass only when ``smoothed`` (a study with the smoother)."""
    out = {"forward": {k: r.forward for k, r in results.items()}}
    if smoothed:
        out["smoothed"] = {k: r.smoothed for k, r in results.items() if r.smoothed is not None}
    return out


def kept(row: dict, exclude_inconsistent: bool) -> bool:
    """Whether a run's row counts in the means: never a diverged run; an inconsistent one
    unless ``exclude_inconsistent``."""
    status = "diverged" if row["diverged"] else row.get("status", "ok")
    return status == "ok" or (status == "inconsistent" and not exclude_inconsistent)


@dataclass
class StudyResult:
    """What :func:`insim.run_study` returns: the tables as DataFrames (the CSV files of the
    ``insim`` command: ``runs``, ``summary``, ``compare``, ``nees``, ``outages``, and with a
    camera ``photos``), every (model, run)'s :class:`RunResult` (``results``), and the files
    written (none in memory)."""

    spec: StudySpec
    runs: pd.DataFrame
    summary: pd.DataFrame
    compare: pd.DataFrame
    nees: pd.DataFrame
    outages: pd.DataFrame
    results: dict[tuple[str, int], RunResult]
    out_dir: Path | None = None
    photos: pd.DataFrame | None = None
    solutions: list[Path] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)

    TABLES = ("runs", "summary", "compare", "nees", "outages")

    def tables(self) -> dict[str, pd.DataFrame]:
        """The tables by name: the five of every study, and ``photos`` with a camera."""
        out = {name: getattr(self, name) for name in self.TABLES}
        return out if self.photos is None else {**out, "photos": self.photos}

    def passes(self) -> dict[str, dict[tuple[str, int], PassResult]]:
        """The pass results by pass name (:func:`by_pass`)."""
        return by_pass(self.results, self.spec.smoother)

    def series(self, model: str, run: int = 0, pass_: str = "forward") -> RunSeries:
        """The :class:`RunSeries` of one pass of one (model, run)."""
        if not isinstance(run, int | np.integer) or isinstance(run, bool):
            raise TypeError(f"`run` must be an integer, got {run!r}")
        if (model, run) not in self.results:
            raise ValueError(f"no result for model {model!r}, run {run}; models "
                             f"{', '.join(self.spec.models)}, runs 0-{self.spec.seeds - 1}")
        passes = self.results[(model, run)].passes()
        if pass_ not in passes:
            raise ValueError(f"`pass_` must be one of {', '.join(passes)}, got {pass_!r}")
        return passes[pass_].series


__all__ = ["GAP_COLUMNS", "PASSES", "PassResult", "RunResult", "RunSeries", "StudyResult", "by_pass",
           "kept"]
