"""The figures of direct georeferencing: the ground error over the image, the share of each
error source, and the ground error against the flying height (a study of several heights).

Drawn from what a camera study stores (:class:`insim.experiments.results.RunSeries` of the
figure runs, ``runs.csv``), never recomputed.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .style import figure_grid, model_color

SOURCE_LABELS = {"position": "GNSS/INS position", "roll_pitch": "roll/pitch", "heading": "heading",
                 "boresight": "boresight", "lever_arm": "lever arm", "timing": "timing"}
"""The error sources (:data:`insim.analysis.georef.scoring.SOURCES`) as the figures name them."""
SOURCE_COLORS = {"position": "#4c72b0", "roll_pitch": "#dd8452", "heading": "#55a868", "boresight": "#c44e52",
                 "lever_arm": "#8172b3", "timing": "#937860"}


def ground_image_figure(series: dict, pixels: np.ndarray, width_px: float, height_px: float, title: str
                        ) -> Figure:
    """The mono-plotting error over the image, one panel per model (columns) and pass (rows):
    at every point of the image grid the mean error vector over the run's exposures (arrows,
    along the image's own axes: a boresight error shows as the same arrow everywhere, a
    heading error as a rotation about the centre) and its RMS (the disc's colour, cm).
    ``series``: label (``"m12"``, ``"m12 smoothed"``) -> (k, p, 2) errors (m) at ``pixels``
    (p, 2) (col, row px)."""
    models = list(dict.fromkeys(name.split(" ")[0] for name in series))
    passes = list(dict.fromkeys(name.partition(" ")[2] or "forward" for name in series))
    fig, ax = figure_grid(len(passes), len(models), height=2.3, width=min(2.8 * len(models) + 1.0, 9.0),
                          sharex=True, sharey=True)
    rms = {n: np.sqrt(np.nanmean(np.sum(e ** 2, axis=-1), axis=0)) for n, e in series.items()}
    mean = {n: np.nanmean(e, axis=0) for n, e in series.items()}
    top = max(float(np.nanmax(r)) for r in rms.values()) * 100
    biggest = max(float(np.nanmax(np.hypot(m[:, 0], m[:, 1]))) for m in mean.values()) or 1.0
    reach = 0.12 * max(width_px, height_px) / 1e3            # the longest arrow, kpx
    x, y = pixels[:, 0] / 1e3, pixels[:, 1] / 1e3
    w, h = width_px / 1e3, height_px / 1e3
    for name in series:
        model, _, pass_ = name.partition(" ")
        a = ax[passes.index(pass_ or "forward"), models.index(model)]
        a.plot([0, w, w, 0, 0], [0, 0, h, h, 0], color="0.5", lw=0.8)
        sc = a.scatter(x, y, c=100 * rms[name], s=40, cmap="viridis", vmin=0, vmax=top, zorder=2)
        # the image's y axis points to its top, rows grow downwards: the arrow's row is -y
        a.quiver(x, y, mean[name][:, 0] / biggest * reach, -mean[name][:, 1] / biggest * reach, angles="xy",
                 scale_units="xy", scale=1.0, color="k", width=0.008, zorder=3)
        a.set_xlim(-0.1 * w, 1.1 * w)
        a.set_ylim(1.12 * h, -0.12 * h)
        a.set_aspect("equal")
        a.set_title(f"{name}: RMS {100 * float(np.sqrt(np.nanmean(rms[name] ** 2))):.3g} cm", fontsize=8)
    for a in ax[-1, :]:
        a.set_xlabel("column [1000 px]")
    for a in ax[:, 0]:
        a.set_ylabel("row [1000 px]")
    fig.colorbar(sc, ax=ax.ravel().tolist(), label="RMS ground error [cm]", shrink=0.85)
    fig.suptitle(f"{title}\nlongest mean arrow {100 * biggest:.2g} cm", fontsize=8)
    return fig


def sources_figure(runs, title: str = "Ground error by source (each alone, common random numbers)"
                   ) -> Figure:
    """The share of each error source in the mean square ground error, per model and pass:
    mono-plotting horizontal (left) and stereo vertical (right), stacked bars of
    ``mean over runs of RMSE_source^2`` over their sum, with the root of the sum (cm) under
    each bar (the sources' errors are correlated, e.g. position and tilt, so this need not be
    the RMSE of their sum, which ``runs.csv`` has)."""
    from ...analysis.georef.scoring import SOURCES
    from ..report import labels

    runs = runs[~runs["diverged"].astype(bool)].assign(_label=labels(runs))
    names = list(dict.fromkeys(runs["_label"]))
    fig, ax = figure_grid(1, 2, height=3.0, width=7.5, sharex=False, sharey=True)
    for j, (what, suffix) in enumerate((("mono-plotting horizontal", "r_m"), ("stereo vertical", "z_m"))):
        a = ax[0, j]
        bottom = np.zeros(len(names))
        ms = np.array([[np.nanmean(runs.loc[runs["_label"] == n, f"ground_src_{s}_{suffix}"]
                                   .to_numpy(float) ** 2) for s in SOURCES] for n in names])
        total = np.nansum(ms, axis=1)
        share = 100 * ms / np.where(total > 0, total, 1.0)[:, None]
        for i, s in enumerate(SOURCES):
            a.bar(range(len(names)), share[:, i], bottom=bottom, color=SOURCE_COLORS[s],
                  label=SOURCE_LABELS[s] if j == 0 else None)
            bottom += share[:, i]
        ticks = [f"{n}\n{100 * np.sqrt(t):.3g} cm" for n, t in zip(names, total, strict=True)]
        a.set_xticks(range(len(names)), ticks, rotation=30, ha="right", fontsize=7)
        a.set_ylim(0, 100)
        a.set_title(what, fontsize=9)
        if j == 0:
            a.set_ylabel("share of the mean square error [%]")
    fig.legend(loc="outside right center", fontsize=7)
    fig.suptitle(title, fontsize=9)
    return fig


def height_figure(table, title: str = "Ground error against flying height") -> Figure:
    """RMSE_r (mono-plotting) and RMSE_z (stereo) against the flying height, one line per
    model and pass with its 95 % interval, in cm (top) and GSD (bottom). ``table``: rows of
    ``height_m, label, <metric>_mean/_ci95_lo/_ci95_hi`` for ``ground_rmse_r_m``,
    ``ground_rmse_z_m``, ``ground_rmse_r_px``, ``ground_rmse_z_px``."""
    fig, ax = figure_grid(2, 2, height=2.6, width=7.5, sharex=True, sharey=False)
    panels = [("ground_rmse_r_m", 100.0, "RMSE_r [cm]"), ("ground_rmse_z_m", 100.0, "RMSE_z [cm]"),
              ("ground_rmse_r_px", 1.0, "RMSE_r [GSD]"), ("ground_rmse_z_px", 1.0, "RMSE_z [GSD]")]
    for k, (col, scale, ylabel) in enumerate(panels):
        a = ax[k // 2, k % 2]
        for name, g in table.groupby("label", sort=False):
            g = g.sort_values("height_m")
            h = g["height_m"].to_numpy(float)
            c = model_color(str(name))
            smoothed = str(name).endswith("smoothed")
            a.plot(h, g[f"{col}_mean"].to_numpy(float) * scale, marker="o", ms=3, color=c,
                   ls="--" if smoothed else "-", label=str(name))
            a.fill_between(h, g[f"{col}_ci95_lo"].to_numpy(float) * scale,
                           g[f"{col}_ci95_hi"].to_numpy(float) * scale, color=c, alpha=0.15, lw=0)
        a.set_ylabel(ylabel)
        if k >= 2:
            a.set_xlabel("flying height above the terrain [m]")
    ax[0, 0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    return fig


__all__ = ["SOURCE_LABELS", "ground_image_figure", "height_figure", "sources_figure"]
