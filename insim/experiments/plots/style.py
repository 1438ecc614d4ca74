"""The house style of every figure: the figure factory, one colour per model, axis names,
the shading of GNSS gaps and turns, sigma envelopes, and the thinning of long series.

Colours belong to the model's name, not to its position in a list, so a model has the same
colour in every figure of every study (:func:`model_color`). Long series (a 1 h flight has
36 000 records at 10 Hz) are thinned before drawing to the minimum and maximum of each of
about :data:`THIN_BINS` time bins (:func:`thin`), which keeps every excursion a reader can
see at print resolution and keeps the rendering fast.
"""

from __future__ import annotations

import gc
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, cast

import matplotlib
import numpy as np
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.ticker import FixedFormatter, FixedLocator, MaxNLocator, NullLocator

from ...base import earth
from ...base.files import atomic_write

MODEL_COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"]
"""The palette; the paper models m6, m12 and m15 take its first three colours."""
FIXED_COLORS = {"m6": MODEL_COLORS[0], "m12": MODEL_COLORS[1], "m15": MODEL_COLORS[2]}
STYLE: dict[str, Any] = {"font.size": 9, "axes.grid": True, "grid.alpha": 0.3}
GAP_COLOR = "0.88"
"""Shade of the GNSS gaps (free-inertial spans) on every time axis."""
TURN_COLOR = "#f6ecd2"
"""Shade of the turns between survey strips on every time axis."""
NED = ("north", "east", "down")
RPH = ("roll", "pitch", "heading")
FRD = ("x (forward)", "y (right)", "z (down)")
"""The body axes, forward-right-down, for every sensor quantity."""
THIN_BINS = 1200
"""Time bins of a thinned line across a full-width (7 inch, 1050 pixel) panel."""
PANEL_BINS = 600
"""Time bins of a thinned line in a panel of a multi-column figure (about 3 inches)."""
DPI = 150
"""Resolution of every PNG."""
COMPRESSION = 1
"""zlib level of the PNG and PDF files: lossless at any level; level 1 takes about half the
time of the default 6 to compress them, for files 10-20 % larger."""


def model_color(name: str) -> str:
    """The colour of model ``name`` in every figure: m6, m12 and m15 fixed, any other model
    one of the remaining palette colours chosen by a checksum of its name (stable across
    runs and figures; a smoothed pass is drawn in its model's colour)."""
    base = str(name).split(" ")[0]
    if base in FIXED_COLORS:
        return FIXED_COLORS[base]
    rest = MODEL_COLORS[len(FIXED_COLORS):]
    return rest[zlib.crc32(base.encode()) % len(rest)]


def new_figure(width: float, height: float) -> Figure:
    """An empty figure of ``width`` x ``height`` inches in the house style (constrained
    layout), for layouts :func:`figure_grid` does not make."""
    with matplotlib.rc_context(cast(Any, STYLE)):  # the stubs type rc keys as literals
        return Figure(figsize=(width, height), layout="constrained")


class HouseLocator(MaxNLocator):
    """The house tick locator, made with at most ``nbins`` intervals (a number, never "auto"):
    its ticks depend on the view limits alone, not on the size of the axis (:func:`frozen`)."""


def style_axes(ax) -> None:
    """The house style of one axis: light grid, small tick labels, at most 6 major ticks on
    x and 5 on y (ticks, grid lines and their labels are most of a figure's drawing)."""
    ax.grid(True, alpha=0.3)
    ax.tick_params(labelsize=8)
    ax.xaxis.set_major_locator(HouseLocator(6))
    ax.yaxis.set_major_locator(HouseLocator(5))


def figure_grid(nrows=1, ncols=1, height=2.2, width=7.0, sharex=True, sharey=False):
    """A new figure with a grid of axes in the house style: ``(fig, axes (nrows, ncols))``.

    ``height`` is per row, ``width`` for the whole figure (inches).
    """
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(width, height * nrows), layout="constrained")
        axes = fig.subplots(nrows, ncols, sharex=sharex, sharey=sharey, squeeze=False)
    for ax in axes.ravel():
        style_axes(ax)
    return fig, axes


def save(fig: Figure, path: Path, pdf: bool = True) -> None:
    """Write ``fig`` as ``path``.png (:data:`DPI`) and, with ``pdf``, ``path``.pdf, both
    drawn :func:`frozen` (the ticks fixed and the layout solved once for the two files), each
    written atomically (a reader, or a process killed while drawing, never leaves part of a
    file)."""
    path = Path(path)
    with frozen(fig), matplotlib.rc_context({"pdf.compression": COMPRESSION}):
        atomic_write(path.with_suffix(".png"), lambda tmp: fig.savefig(
            tmp, format="png", dpi=DPI, pil_kwargs={"compress_level": COMPRESSION}))
        if pdf:
            atomic_write(path.with_suffix(".pdf"), lambda tmp: fig.savefig(tmp, format="pdf"))


@contextmanager
def frozen(fig: Figure) -> Iterator[Figure]:
    """``fig`` with its ticks fixed and its layout solved once at :data:`DPI`, for drawing it
    several times (PNG and PDF); restored afterwards.

    Left alone, matplotlib re-runs every axis' locator and formatter each time it measures
    or draws the axis (a dozen times per axis and save), makes a tick for each tick value
    outside the view too (a third of them, never drawn), and each ``savefig`` solves the
    constrained layout again after walking every artist once more: that was most of the
    time of a save. :class:`HouseLocator` ticks depend on the view limits alone, final once
    the figure is made, so they are fixed before the layout; the others (log axes) may
    depend on the axis' size, so they are fixed once the layout is solved (:func:`_fix`).
    The layout's sizes are in inches, so the PDF (72 dpi) gets the PNG's layout.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    axes = [axis for ax in fig.axes if ax.get_aspect() == "auto" for axis in (ax.xaxis, ax.yaxis)]
    kept: list = []
    for axis in axes:
        if type(axis.get_major_locator()) is HouseLocator:
            _fix(axis, "major", kept)
    engine, dpi, canvas = fig.get_layout_engine(), fig.dpi, fig.canvas
    FigureCanvasAgg(fig)  # the layout and the PNG share one renderer, and so its text caches
    try:
        if engine is not None:
            fig.set_dpi(DPI)
            engine.execute(fig)
            with matplotlib.rc_context({"figure.autolayout": False,
                                        "figure.constrained_layout.use": False}):
                fig.set_layout_engine(None)  # "none" would still walk the figure per save
        for axis in axes:
            for which in ("major", "minor"):
                if not isinstance(getattr(axis, which).locator, (FixedLocator, NullLocator)):
                    _fix(axis, which, kept)
        yield fig
    finally:
        fig.set_canvas(canvas)
        fig.set_layout_engine(engine)
        fig.set_dpi(dpi)
        for ticker, locator, formatter in reversed(kept):
            ticker.locator, ticker.formatter = locator, formatter


def _fix(axis, which: str, kept: list) -> None:
    """Replace the ``which`` ("major" or "minor") locator and formatter of ``axis`` by what
    they give now, keep only the ticks in view (labelled before: a formatter labels a tick
    among all the values it is given), and note the originals in ``kept``."""
    ticker = getattr(axis, which)  # axis.major or axis.minor, shared with shared axes
    formatter = ticker.formatter
    kept.append((ticker, ticker.locator, formatter))
    # the minor ticks a major tick hides are left out, as matplotlib leaves them
    locs = np.asarray(getattr(axis, f"get_{which}ticklocs")(), float)
    labels = np.asarray(formatter.format_ticks(list(locs)), dtype=object)
    lo, hi = sorted(axis.get_view_interval())
    shown = (locs >= lo - 1e-6 * (hi - lo)) & (locs <= hi + 1e-6 * (hi - lo))
    fixed = FixedFormatter(list(labels[shown]))
    fixed.set_offset_string(formatter.get_offset())
    ticker.locator, ticker.formatter = FixedLocator(list(locs[shown])), fixed


@contextmanager
def collector_paused() -> Iterator[None]:
    """Pause the cyclic garbage collector while a figure is made and saved, then free it.

    A figure is some ten thousand young objects in reference cycles; making them with the
    collector running triggers full collections over the whole heap of the process (in a
    worker, everything a study's runs left there): about a tenth of a figure's time. Paused,
    they all stay in the youngest generation, and collecting that generation alone afterwards
    frees the figure without walking the rest of the heap.
    """
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
        gc.collect(0)


def shade_gaps(ax, gaps, label: bool = True) -> None:
    """Shade the GNSS gaps ``gaps`` (k, 2) (s, same time axis) on an axis; the first one is
    labelled "GNSS outage" for the legend when ``label``."""
    for i, (a, b) in enumerate(np.asarray(gaps if gaps is not None else [], float).reshape(-1, 2)):
        ax.axvspan(a, b, color=GAP_COLOR, zorder=0, lw=0, label="GNSS outage" if label and i == 0 else None)


def shade_turns(ax, turns, label: bool = True) -> None:
    """Shade the turns ``turns`` (k, 2) (s, same time axis) as one collection over the full
    height of the axis (a 1 h survey has 18 turns: one artist, not 18), labelled "turn"
    for the legend when ``label``."""
    spans = np.asarray(turns if turns is not None else [], float).reshape(-1, 2)
    if not len(spans):
        return
    boxes = [[(a, 0.0), (b, 0.0), (b, 1.0), (a, 1.0)] for a, b in spans]
    ax.add_collection(PolyCollection(boxes, facecolors=TURN_COLOR, edgecolors="none", zorder=0,
                                     transform=ax.get_xaxis_transform(), gid="turns",
                                     label="turn" if label else None), autolim=False)


def shade_spans(ax, gaps=None, turns=None, label: bool = True) -> None:
    """Shade turns and GNSS gaps on a time axis (gaps drawn over turns)."""
    shade_turns(ax, turns, label)
    shade_gaps(ax, gaps, label)


def turn_spans(t: np.ndarray, lla: np.ndarray, rate_deg_s: float = 1.0,
               min_s: float = 10.0) -> np.ndarray:
    """The turns of a flown track: ``(k, 2)`` spans (s, the track's time axis) in which the
    course over ground changes faster than ``rate_deg_s``, merged across breaks shorter than
    ``min_s`` (a procedure turn reverses its sense half way) and kept when longer than
    ``min_s``.

    ``t`` (n,) s and ``lla`` (n, 3) rad/rad/m at about 1 Hz (the stored flight track). A
    coordinated turn of the survey flights turns at several deg/s, a strip at none.
    """
    t = np.asarray(t, float)
    if len(t) < 3:
        return np.zeros((0, 2))
    ned = earth.lla_difference_ned(lla, lla[0])
    course = np.unwrap(np.arctan2(np.diff(ned[:, 1]), np.diff(ned[:, 0])))
    tm = 0.5 * (t[1:] + t[:-1])
    rate = np.abs(np.diff(course)) / np.maximum(np.diff(tm), 1e-9)
    fast = np.r_[False, rate > np.radians(rate_deg_s), False]
    edges = np.flatnonzero(np.diff(fast.astype(int)))
    merged: list[list[float]] = []
    for a, b in tm[edges].reshape(-1, 2):
        if merged and a - merged[-1][1] < min_s:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    out = np.array([s for s in merged if s[1] - s[0] >= min_s], float)
    return out.reshape(-1, 2)


def break_at_gaps(t: np.ndarray, y: np.ndarray, gaps) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` with a NaN row inserted inside each gap that holds no sample of ``t``, so a
    line through samples that exist only outside gaps (innovations, residuals) shows the gap
    as a gap; series recorded through the gaps (errors, sigmas) are left whole."""
    gaps = np.asarray(gaps, float).reshape(-1, 2)
    t = np.asarray(t, float)
    if not len(gaps) or not len(t):
        return t, y
    a, b = gaps[:, 0], gaps[:, 1]
    empty = np.searchsorted(t, a, side="right") == np.searchsorted(t, b, side="left")
    mid = gaps[empty].mean(axis=1)
    at = np.searchsorted(t, mid)
    return np.insert(t, at, mid), np.insert(np.asarray(y, float), at, np.nan, axis=0)


def _blocks(v: np.ndarray, bins: int, fill: float) -> np.ndarray:
    """``v`` (n,) as rows of ``ceil(n / bins)`` consecutive samples, the last row padded with
    ``fill``."""
    width = -(-len(v) // bins)
    nb = -(-len(v) // width)
    return np.r_[v, np.full(nb * width - len(v), fill)].reshape(nb, width)


def thin(t: np.ndarray, y: np.ndarray, bins: int = THIN_BINS) -> tuple[np.ndarray, np.ndarray]:
    """A line ``(t, y)`` (n,) reduced to the smallest and the largest sample of each of
    ``bins`` consecutive bins, in time order: drawn at figure size it is the line itself.
    NaN samples (breaks) survive in bins that hold nothing else; short lines are returned
    as they are."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    if len(t) <= 2 * bins:
        return t, y
    yy = _blocks(y, bins, np.nan)
    nb, width = yy.shape
    finite = np.isfinite(yy)
    lo = np.argmin(np.where(finite, yy, np.inf), axis=1)
    hi = np.argmax(np.where(finite, yy, -np.inf), axis=1)
    base = np.arange(nb) * width
    idx = np.sort(np.c_[base + np.minimum(lo, hi), base + np.maximum(lo, hi)], axis=1).ravel()
    idx = np.unique(np.minimum(idx, len(t) - 1))
    return t[idx], y[idx]


def thin_band(t: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              bins: int = THIN_BINS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A band ``lo <= y <= hi`` reduced to ``bins`` bins that still covers the whole band: one
    vertex at the first time of each bin (and one at the last time), holding the smallest
    ``lo`` and the largest ``hi`` of the two bins it joins, so the straight edge between two
    vertices is outside every sample of the bin it spans. One vertex per bin (the band's
    polygon is most of what a panel's PDF writes); a bin of NaN only stays a break."""
    t, lo, hi = (np.asarray(v, float) for v in (t, lo, hi))
    if len(t) <= 2 * bins:
        return t, lo, hi
    lb, hb = _blocks(lo, bins, np.inf), _blocks(hi, bins, -np.inf)
    lmin = np.where(np.isnan(lb), np.inf, lb).min(axis=1)
    hmax = np.where(np.isnan(hb), -np.inf, hb).max(axis=1)
    empty = ~(np.isfinite(lmin) & np.isfinite(hmax))
    lmin[empty] = hmax[empty] = np.nan
    tt = np.r_[t[::lb.shape[1]], t[-1]]
    lv = np.r_[lmin[0], np.fmin(lmin[:-1], lmin[1:]), lmin[-1]]
    hv = np.r_[hmax[0], np.fmax(hmax[:-1], hmax[1:]), hmax[-1]]
    at = np.flatnonzero(empty) + 1  # a NaN vertex inside each empty bin breaks the band
    mid = 0.5 * (tt[at - 1] + tt[at])
    return np.insert(tt, at, mid), np.insert(lv, at, np.nan), np.insert(hv, at, np.nan)


def envelope(ax, t, center, sd, color, scale: float = 1.0, label: bool = False,
             three: bool = True, bins: int = THIN_BINS) -> None:
    """Shade ``center`` +- 1 sd (darker) and, with ``three``, +- 3 sd (lighter) in ``color``.

    ``center`` (n,) or a scalar (0 for errors), ``sd`` (n,), both multiplied by ``scale``;
    the band is thinned to ``bins`` bins (:func:`thin_band`).
    """
    t = np.asarray(t, float)
    c = np.broadcast_to(np.asarray(center, float) * scale, t.shape)
    s = np.asarray(sd, float) * scale
    bands = ((3, 0.12, "+-3 sigma"), (1, 0.25, "+-1 sigma")) if three else ((1, 0.25, "+-1 sigma"),)
    for k, alpha, name in bands:
        fill_band(ax, *thin_band(t, c - k * s, c + k * s, bins), color=color, alpha=alpha,
                  label=name if label else None)


def fill_band(ax, t, lo, hi, **kwargs):
    """``ax.fill_between(t, lo, hi, lw=0, **kwargs)`` (one polygon per run of finite samples,
    the same vertices) without its immediate autoscale: ``fill_between`` solves the view
    limits of every axis shared with ``ax`` each time it adds a band; here the band's
    limits are added and the view is solved once, when drawn. Returns the collection."""
    t, lo, hi = (np.asarray(v, float) for v in (t, lo, hi))
    ok = np.isfinite(t) & np.isfinite(lo) & np.isfinite(hi)
    edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(np.int8), 0]))
    polys = []
    for a, b in edges.reshape(-1, 2):
        x, y1, y2 = t[a:b], lo[a:b], hi[a:b]
        polys.append(np.r_[[[x[0], y2[0]]], np.c_[x, y1], [[x[-1], y2[-1]]], np.c_[x, y2][::-1]])
    band = PolyCollection(polys, lw=0, **kwargs)
    ax.add_collection(band, autolim=False)
    if polys:
        ax.update_datalim(np.concatenate(polys))
    ax.autoscale(None)
    return band


def inside(err, sd, k: float = 3.0) -> float:
    """Fraction (%) of the finite samples with ``|err| <= k sd`` (NaN without any)."""
    err, sd = np.asarray(err, float), np.asarray(sd, float)
    ok = np.isfinite(err) & np.isfinite(sd)
    return float(100.0 * np.mean(np.abs(err[ok]) <= k * sd[ok])) if ok.any() else np.nan
