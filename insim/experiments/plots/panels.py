"""Per-epoch figures of one run: one row per axis, and where models would hide one another
(m12 and m15 agree to a fraction of a millimetre) one column per model. The models overlaid
(:func:`components_figure`, for series that differ visibly), a column per model with its
sigma envelopes (:func:`per_model_figure`), the filter sds and each relative to a reference
model (:func:`sigma_figure`), normalised innovations and their histograms
(:func:`normalised_figure`), and a free-inertial run's closure (:func:`closure_figure`).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ...base import units
from .style import (
    NED,
    PANEL_BINS,
    RPH,
    HouseLocator,
    break_at_gaps,
    envelope,
    figure_grid,
    inside,
    model_color,
    new_figure,
    shade_spans,
    style_axes,
    thin,
)

LINESTYLES = ("-", "--", ":", "-.")


def components_figure(t, series: dict, ylabel: str, title: str, sigma: dict | None = None,
                      truth: dict | None = None, labels=NED, scale: float = 1.0,
                      gaps=None, turns=None) -> Figure:
    """Three stacked panels (one per axis) of one quantity for several models, overlaid.

    ``series``, ``sigma`` and ``truth`` map a label (a model) to (m, 3) arrays; sigma shades
    a +-1 sigma band in the model's colour, truth is a black dotted line. Values are
    multiplied by ``scale``. ``gaps`` (k, 2) s: GNSS gaps on the same time axis, shaded, and
    lines broken across them; ``turns`` (k, 2) s shaded. Lines are drawn sample for sample.
    """
    fig, ax = figure_grid(3, 1)
    t = np.asarray(t, float)
    if gaps is not None and len(gaps):  # every series shares t: break them all alike

        def broken(d):
            return {k: break_at_gaps(t, y, gaps)[1] for k, y in d.items()} if d else d

        series, sigma, truth = broken(series), broken(sigma), broken(truth)
        t = break_at_gaps(t, np.zeros(len(t)), gaps)[0]
    for i in range(3):
        a = ax[i, 0]
        shade_spans(a, gaps, turns, label=i == 0)
        for j, (name, y) in enumerate(series.items()):
            c = model_color(name)
            a.plot(t, y[:, i] * scale, lw=0.7, color=c, label=name,
                   ls=LINESTYLES[j % len(LINESTYLES)])
            if sigma and name in sigma:
                envelope(a, t, 0.0, sigma[name][:, i], c, scale, three=False)
            if truth and name in truth:
                a.plot(t, truth[name][:, i] * scale, lw=0.9, ls=":", color="k",
                       label="truth" if j == 0 else None)
        a.set_ylabel(f"{labels[i]}\n{ylabel}")
    ax[-1, 0].set_xlabel("time [s]")
    ax[0, 0].set_title(title)
    ax[0, 0].legend(loc="upper right", fontsize=7, ncol=4)
    return fig


def per_model_figure(t, series: dict, ylabel: str, title: str, sigma: dict | None = None,
                     truth: dict | None = None, labels=NED, scale: float = 1.0, gaps=None,
                     turns=None, sharey: bool = True, estimate: bool = False,
                     max_ratio: float = 100.0) -> Figure:
    """One row per axis and one column per model: the model's series in its colour with its
    +-1 and +-3 sigma envelopes shaded, and the share of samples inside +-3 sigma.

    Errors (``estimate`` false): the envelope is centred on zero and the share counts the
    errors inside it; an envelope wider than ``max_ratio`` times the largest error (a
    free-inertial zero test: sds of km against errors of mm) would flatten the error to a
    line, so it is left out and its size written instead. Estimates: the envelope is centred
    on the estimate, the truth of ``truth`` (when given) is a black line and the share counts
    it inside the envelope. ``sharey``: one y scale per row (errors of the models compare
    directly); estimates that differ by an order of magnitude between models read better
    with ``sharey=False``.
    """
    names = list(series)
    fig, ax = figure_grid(3, len(names), height=2.0,
                          width=float(np.clip(3.3 * len(names) + 1.0, 6.0, 11.0)),
                          sharey="row" if sharey else False)
    t = np.asarray(t, float)
    for j, name in enumerate(names):
        c = model_color(name)
        y = np.asarray(series[name], float)
        tr = None if truth is None else truth.get(name)
        for i in range(3):
            a = ax[i, j]
            shade_spans(a, gaps, turns, label=i == 0 and j == 0)
            if j == 0:
                a.set_ylabel(f"{labels[i]}\n{ylabel}")
            a.plot(*thin(t, y[:, i] * scale, PANEL_BINS), lw=0.7, color=c,
                   label="estimate" if estimate else "error")
            if tr is not None:
                a.plot(*thin(t, tr[:, i] * scale, PANEL_BINS), lw=0.8, color="k", label="truth")
            if sigma is None or name not in sigma:
                continue
            sd = np.asarray(sigma[name], float)[:, i]
            miss = y[:, i] if not estimate else (None if tr is None else y[:, i] - tr[:, i])
            wide = (not estimate and np.nanmax(3 * sd, initial=0.0)
                    > max_ratio * np.nanmax(np.abs(y[:, i]), initial=0.0))
            if wide:
                text = (f"3 sigma up to {np.nanmax(3 * sd) * scale:.3g} {ylabel.strip('[]')}"
                        " (not drawn)")
            else:
                envelope(a, t, y[:, i] if estimate else 0.0, sd, c, scale,
                         label=i == 0 and j == 0, bins=PANEL_BINS)
                text = "" if miss is None else f"{inside(miss, sd):.1f} % inside +-3 sigma"
            if text:
                a.text(0.01, 0.97, text, transform=a.transAxes, fontsize=6.5, va="top",
                       bbox=dict(fc="w", ec="none", alpha=0.7, pad=1))
        ax[0, j].set_title(name, color=c, fontsize=9)
        ax[-1, j].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=10)
    handles, hl = ax[0, 0].get_legend_handles_labels()
    fig.legend(handles, hl, loc="outside lower center", ncol=len(hl), fontsize=7, frameon=False)
    return fig


def sigma_figure(t, sigma: dict, ylabel: str, title: str, labels=NED, scale: float = 1.0,
                 gaps=None, turns=None, reference: str | None = None) -> Figure:
    """Filter sds of several models: overlaid on a log axis (left; each model in its colour
    and its own line style, so coinciding lines stay visible), and with two or more models
    each model's sd relative to ``reference`` (default m12 when present, else the first) in
    per cent (right), where the few per cent between m12 and m15 show."""
    names = list(sigma)
    ref = reference or ("m12" if "m12" in names else names[0])
    others = [n for n in names if n != ref]
    ncols = 2 if others else 1
    fig, ax = figure_grid(3, ncols, height=2.0, width=9.0 if ncols == 2 else 7.0)
    t = np.asarray(t, float)
    for i in range(3):
        a = ax[i, 0]
        shade_spans(a, gaps, turns, label=i == 0)
        for j, name in enumerate(names):
            a.semilogy(*thin(t, np.asarray(sigma[name], float)[:, i] * scale, PANEL_BINS), lw=0.9,
                       color=model_color(name), ls=LINESTYLES[j % len(LINESTYLES)], label=name)
        a.set_ylabel(f"{labels[i]}\n{ylabel}")
        if others:
            b = ax[i, 1]
            shade_spans(b, gaps, turns, label=False)
            base = np.asarray(sigma[ref], float)[:, i]
            for n in others:
                with np.errstate(divide="ignore", invalid="ignore"):
                    rel = 100.0 * (np.asarray(sigma[n], float)[:, i] / base - 1.0)
                b.plot(*thin(t, rel, PANEL_BINS), lw=0.8, color=model_color(n), label=f"{n} / {ref} - 1")
            b.axhline(0.0, color=model_color(ref), lw=0.8)
            b.set_ylabel(f"relative to {ref} [%]")
    ax[0, 0].set_title(title, fontsize=9)
    ax[0, 0].legend(loc="upper right", fontsize=7, ncol=4)
    if others:
        ax[0, 1].set_title(f"sd relative to {ref}", fontsize=9)
        ax[0, 1].legend(loc="upper right", fontsize=7)
    for a in ax[-1]:
        a.set_xlabel("time [s]")
    return fig


def normalised_figure(t, values: dict, title: str, labels=NED, ylabel: str = "nu / sqrt(S)",
                      normal: bool = True, scale: float = 1.0, gaps=None, turns=None) -> Figure:
    """Per axis (rows) and model (columns) the values as dots against time, and in the last
    column their histograms (one step outline per model) with the sample sd in the legend.

    With ``normal`` the values are normalised (innovation over its predicted sd): the time
    panels get the +-1 and +-3 lines and the histograms the standard normal density.
    """
    names = list(values)
    fig = new_figure(min(2.6 * len(names) + 2.8, 11.0), 6.0)
    grid = fig.add_gridspec(3, len(names) + 1, width_ratios=[2.2] * len(names) + [1.3])
    ax = np.empty((3, len(names) + 1), dtype=object)
    for i in range(3):
        for j in range(len(names) + 1):
            ax[i, j] = fig.add_subplot(grid[i, j], sharex=ax[0, j] if i else None,
                                       sharey=ax[i, 0] if j else None)
            style_axes(ax[i, j])
    t = np.asarray(t, float)
    values = {name: np.asarray(v, float) for name, v in values.items()}
    finite = [v[np.isfinite(v).all(axis=1)] * scale for v in values.values()]
    top = max([float(np.max(np.abs(v))) for v in finite if len(v)] + [3.5 if normal else 1e-12])
    lim = min(top, 6.0) * 1.05 if normal else top * 1.05
    edges = np.linspace(-lim, lim, 41)
    for i in range(3):
        h = ax[i, -1]
        for j, name in enumerate(names):
            c = model_color(name)
            v = values[name][:, i] * scale
            a = ax[i, j]
            shade_spans(a, gaps, turns, label=i == 0 and j == 0)
            a.plot(t, v, ".", ms=1.2, color=c, rasterized=len(t) > 2000)
            if normal:
                for k, ls in ((1, "--"), (3, ":")):
                    a.axhline(k, color="k", lw=0.6, ls=ls)
                    a.axhline(-k, color="k", lw=0.6, ls=ls)
            a.set_ylim(-lim, lim)
            if i == 0:
                a.set_title(name, color=c, fontsize=9)
            if i == 2:
                a.set_xlabel("time [s]")
            if j == 0:
                a.set_ylabel(f"{labels[i]}\n{ylabel}")
            ok = v[np.isfinite(v)]
            if len(ok):
                sd = float(np.std(ok))
                h.hist(np.clip(ok, -lim, lim), bins=edges, density=True, histtype="step",
                       orientation="horizontal", color=c, lw=1.0,
                       ls=LINESTYLES[j % len(LINESTYLES)], label=f"{name}: sd {sd:.3g}")
        if normal:
            z = np.linspace(-lim, lim, 200)
            h.plot(np.exp(-0.5 * z**2) / np.sqrt(2 * np.pi), z, color="k", lw=0.8,
                   label="N(0, 1)")
        h.set_ylim(-lim, lim)
        h.xaxis.set_major_locator(HouseLocator(3))
        h.legend(fontsize=6, loc="upper right")
        if i == 2:
            h.set_xlabel("density")
    ax[0, -1].set_title("distribution", fontsize=9)
    fig.suptitle(title, fontsize=10)
    return fig


def _unit(peak: float, units_: tuple[tuple[str, float], ...]) -> tuple[str, float]:
    """The first ``(unit, factor from SI)`` in which ``peak`` (SI) is at least 1, else the
    last one (NaN: the last)."""
    for unit, factor in units_:
        if peak * factor >= 1.0:
            return unit, factor
    return units_[-1]


POS_UNITS = (("m", 1.0), ("mm", 1e3), ("micro-m", 1e6))
VEL_UNITS = (("m/s", 1.0), ("mm/s", 1e3), ("micro-m/s", 1e6))
ATT_UNITS = (("deg", 1 / units.DEG), ("arcsec", 3600 / units.DEG),
             ("micro-arcsec", 3.6e9 / units.DEG))


def closure_figure(t, nav_err: dict, rph_err: dict, title: str, gaps=None) -> Figure:
    """A free-inertial run's closure: per model (columns) the position (NED and 3-D norm),
    velocity and attitude errors against truth over time, each in the largest unit of
    :data:`POS_UNITS`, :data:`VEL_UNITS`, :data:`ATT_UNITS` in which it reaches 1, with the
    final and the largest 3-D errors (final attitude errors) written in the panel.

    ``nav_err`` maps a model to (m, >= 6) errors (position NED m, velocity NED m/s),
    ``rph_err`` to (m, 3) roll, pitch, heading errors (rad).
    """
    names = list(nav_err)
    fig, ax = figure_grid(3, len(names), height=2.0, width=min(4.2 * len(names) + 1.0, 11.0))
    t = np.asarray(t, float)
    whole_run = gaps is not None and len(gaps) == 1 and gaps[0][0] <= t[0] and gaps[0][1] >= t[-1]
    for j, name in enumerate(names):
        c = model_color(name)
        e = np.asarray(nav_err[name], float)
        r = np.asarray(rph_err[name], float)
        rows = [("position", e[:, 0:3], NED, POS_UNITS), ("velocity", e[:, 3:6], NED, VEL_UNITS),
                ("attitude", r, RPH, ATT_UNITS)]
        for i, (quantity, y, comps, units_) in enumerate(rows):
            unit, f = _unit(np.nanmax(np.abs(y)), units_)
            a = ax[i, j]
            if not whole_run:
                shade_spans(a, gaps, None, label=False)
            for k, comp in enumerate(comps):
                a.plot(*thin(t, y[:, k] * f, PANEL_BINS), lw=0.8, color=c, ls=LINESTYLES[k], label=comp)
            if quantity != "attitude":
                n = np.linalg.norm(y, axis=1) * f
                a.plot(*thin(t, n, PANEL_BINS), lw=1.2, color="k", label="3-D")
                text = f"end {n[-1]:.3g} {unit}, max {np.nanmax(n):.3g} {unit}"
            else:
                fin = np.abs(y[-1]) * f
                text = "end " + ", ".join(f"{cn} {v:.3g}" for cn, v in zip(comps, fin, strict=True)) \
                    + f" {unit}"
            a.text(0.01, 0.97, text, transform=a.transAxes, fontsize=7, va="top",
                   bbox=dict(fc="w", ec="0.7", lw=0.5, pad=2))
            a.legend(loc="lower left", fontsize=6, ncol=4)
            if j == 0:
                a.set_ylabel(f"{quantity} error\n[{unit}]")
        ax[0, j].set_title(name, color=c, fontsize=9)
        ax[-1, j].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=10)
    return fig
