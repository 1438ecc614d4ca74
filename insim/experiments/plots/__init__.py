"""Figures: matplotlib's object API only (no pyplot state leaks between figures).

Every function returns a :class:`matplotlib.figure.Figure`; :func:`save` writes PNG and PDF
(drawn :func:`frozen`: ticks fixed and the layout solved once for both).
:func:`study_figures` draws the standard set of a Monte Carlo study from its stored results
and tables alone: the figures draw what they are handed and never rebuild a truth or re-read
a log (the flight figure, and the turns shaded on every time axis, use the track that run
0's results carry). Units on every axis, sensor quantities on the named body axes
(forward-right-down), and one colour per model in every figure (:func:`model_color`).

Modules: :mod:`.style` (figure factory, colours, shading, envelopes, thinning),
:mod:`.flight` (the flight figure), :mod:`.panels` (per-epoch figures of one run),
:mod:`.study` (the standard set of a study).
"""

from matplotlib.figure import Figure

from .flight import stored_track, trajectory_figure
from .panels import closure_figure, components_figure, normalised_figure, per_model_figure, sigma_figure
from .study import (
    DIST_METRICS,
    SENSOR_FIGURES,
    distribution_figure,
    draw,
    figure_workers,
    model_figure_jobs,
    model_figures,
    nees_figure,
    passes_figure,
    passes_figure_jobs,
    study_figure_jobs,
    study_figures,
    study_turns,
)
from .style import (
    FRD,
    GAP_COLOR,
    MODEL_COLORS,
    NED,
    RPH,
    STYLE,
    TURN_COLOR,
    break_at_gaps,
    envelope,
    figure_grid,
    fill_band,
    frozen,
    inside,
    model_color,
    save,
    shade_gaps,
    shade_spans,
    shade_turns,
    thin,
    thin_band,
    turn_spans,
)

__all__ = ["DIST_METRICS", "FRD", "GAP_COLOR", "MODEL_COLORS", "NED", "RPH", "SENSOR_FIGURES", "STYLE",
           "TURN_COLOR", "Figure", "break_at_gaps", "closure_figure", "components_figure",
           "distribution_figure", "draw", "envelope", "figure_grid", "figure_workers", "fill_band", "frozen",
           "inside", "model_color", "model_figure_jobs", "model_figures", "nees_figure", "normalised_figure",
           "passes_figure", "passes_figure_jobs", "per_model_figure", "save", "shade_gaps", "shade_spans",
           "shade_turns", "sigma_figure", "stored_track", "study_figure_jobs", "study_figures",
           "study_turns", "thin", "thin_band", "trajectory_figure", "turn_spans"]
