"""The flight figure (paper Fig. 1): the ground track with its start, its end and the GNSS
outages marked, the height in the title (a survey flight holds its height, so a height panel
would be a flat line) and, when it varies, as a small inset."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ...base import earth
from .style import figure_grid

HEIGHT_INSET_M = 20.0
"""A flight whose height varies by more than this gets a height inset."""


def stored_track(results: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """The flown track ``(t_s (k,) s, lla (k, 3) rad/rad/m)`` a study's stored results carry
    (:func:`insim.experiments.tasks.run_task` keeps it with run 0), or None."""
    for key in sorted(results, key=lambda k: k[1]):
        if results[key].series.track is not None:
            return results[key].series.track
    return None


def trajectory_figure(t: np.ndarray, lla: np.ndarray, title: str = "Survey flight",
                      gaps=None) -> Figure:
    """Ground track (north/east from the start, km, coloured by time), start and end marked,
    GNSS outages ``gaps`` ((k, 2) s on the time axis of ``t``) drawn over the track in black
    with their number; the mean height and its range in the title, and an inset of the
    height when it varies by more than :data:`HEIGHT_INSET_M`."""
    t = np.asarray(t, float)
    gaps = np.asarray(gaps if gaps is not None else [], float).reshape(-1, 2)
    ned = earth.lla_difference_ned(lla, lla[0]) / 1e3
    east, north = ned[:, 1], ned[:, 0]
    fig, ax = figure_grid(1, 1, height=4.6, width=6.0, sharex=False)
    a = ax[0, 0]
    minutes = (t - t[0]) / 60.0
    sc = a.scatter(east, north, c=minutes, s=1.0, cmap="viridis", rasterized=True)
    fig.colorbar(sc, ax=a, label="time from start [min]", shrink=0.8)
    a.plot(east[0], north[0], "^", ms=8, mfc="w", mec="k", label="start", zorder=5)
    a.plot(east[-1], north[-1], "s", ms=7, mfc="k", mec="k", label="end", zorder=5)
    for i, (g0, g1) in enumerate(gaps):
        w = (t >= g0) & (t <= g1)
        if not w.any():
            continue
        a.plot(east[w], north[w], color="k", lw=3.0, solid_capstyle="butt", zorder=4,
               label="GNSS outage" if i == 0 else None)
        j = np.flatnonzero(w)[0]
        a.plot(east[j], north[j], "o", ms=5, mfc="w", mec="k", zorder=6)
        a.annotate(f"{i + 1}", (east[j], north[j]), xytext=(4, 4), textcoords="offset points",
                   fontsize=7)
    a.set_xlabel("east [km]")
    a.set_ylabel("north [km]")
    a.set_aspect("equal", adjustable="datalim")
    h = lla[:, 2]
    a.set_title(f"{title}: {minutes[-1]:.0f} min at {np.mean(h):.0f} m height "
                f"(range {np.ptp(h):.1f} m)"
                + (f", {len(gaps)} GNSS outage{'s' if len(gaps) > 1 else ''}" if len(gaps) else ""),
                fontsize=9)
    if np.ptp(h) > HEIGHT_INSET_M:
        ins = a.inset_axes([0.62, 0.04, 0.35, 0.22])
        ins.plot(minutes, h, lw=0.7, color="k")
        ins.set_xlabel("min", fontsize=6, labelpad=1)
        ins.set_ylabel("height [m]", fontsize=6, labelpad=1)
        ins.tick_params(labelsize=6)
    a.legend(loc="best", fontsize=7)
    return fig
