"""Tables and figures of an Allan fit: per-axis estimates and intervals, the curves, plots.

Tables are lists of row dicts (DataFrames at the caller's edge); the Allan deviation is shown
in deg/h (gyro) and micro-g (accelerometer), the fitted parameters in the datasheet units of
``conf/imu/*.yaml`` (:data:`insim.base.sensors.DATASHEET_KEYS`).
"""

from __future__ import annotations

import math

import numpy as np

from ...base import units
from ...base.sensors import DATASHEET_KEYS, ImuSpec
from .curve import AXES, KINDS
from .fit import TERMS, ImuFit, SensorFit
from .intervals import LEVEL

_DISPLAY = {"gyro": (units.DEG_PER_H, "deg/h"), "accel": (units.MICRO_G, "micro-g")}
"""Unit of the Allan deviation in figures and tables, per triad."""
_TERM_STYLE = {"white": ("white noise", "#1f77b4"), "rw": ("rate random walk", "#d62728"),
               "gm": ("Gauss-Markov", "#2ca02c")}
"""Legend label and colour of each fitted term in :func:`figure`."""


def parameter_unit(kind: str, name: str) -> tuple[str, float]:
    """Datasheet key and its SI factor of a fitted field (``white``, ``rw``, ``gm_sd``,
    ``gm_tau``) of a triad."""
    return DATASHEET_KEYS[kind][name]


def fit_rows(fit: ImuFit, truth: ImuSpec | None = None, level: float = LEVEL) -> list[dict]:
    """One row per triad, parameter and axis (``x``, ``y``, ``z`` and ``xyz`` for the triad's
    combined value of :meth:`SensorFit.combined`): datasheet key, estimate, interval,
    identified (``tau``) and, when ``truth`` is given, the true value (datasheet units)."""
    rows = []
    for kind in KINDS:
        s = fit.sensor(kind)
        for name in TERMS:
            key, unit = parameter_unit(kind, name)
            entries = [(ax, a.value(name) if name != "gm_tau" or a.theta[2] > 0 else math.nan,
                        *a.interval(name, level), a.gm_identified if name == "gm_tau" else True)
                       for ax, a in zip(AXES, s.axes, strict=True)]
            c, lo, hi = s.combined(name, level)
            entries.append(("xyz", c, lo, hi, name != "gm_tau" or math.isfinite(c)))
            for ax, est, lo, hi, ok in entries:
                row = {"sensor": kind, "parameter": key, "axis": ax, "estimate": est / unit,
                       f"lo{round(level * 100)}": lo / unit, f"hi{round(level * 100)}": hi / unit,
                       "identified": bool(ok)}
                if truth is not None:
                    t = getattr(getattr(truth, kind), name)
                    row["truth"] = t / unit
                    if name == "gm_tau" and getattr(truth, kind).gm_sd == 0:
                        row["truth"] = math.nan
                rows.append(row)
    return rows


def curve_rows(fit: ImuFit, level: float = LEVEL) -> list[dict]:
    """One row per cluster time: ``tau_s`` and, per triad and axis, the Allan deviation, its
    band and the fitted model's (display units: deg/h, micro-g), and the edf."""
    rows = []
    cols = {}
    for kind in KINDS:
        s = fit.sensor(kind)
        scale, _ = _DISPLAY[kind]
        lo, hi = s.curve.band(level)
        for i, ax in enumerate(AXES):
            cols[f"{kind}_{ax}_adev"] = s.curve.adev[:, i] / scale
            cols[f"{kind}_{ax}_lo"] = lo[:, i] / scale
            cols[f"{kind}_{ax}_hi"] = hi[:, i] / scale
            cols[f"{kind}_{ax}_fit"] = np.sqrt(s.axes[i].avar(s.curve.tau)) / scale
            cols[f"{kind}_{ax}_edf"] = s.curve.edf[:, i]
    tau = fit.gyro.curve.tau
    for j in range(len(tau)):
        rows.append({"tau_s": float(tau[j]), **{k: float(v[j]) for k, v in cols.items()}})
    return rows


def figure(fit: SensorFit, level: float = LEVEL):
    """Allan deviation of each axis of a triad (log-log, one panel per body axis): the
    measured curve with its confidence band (shaded), each fitted term (dashed) and the
    total fit. Gyro in deg/h, accelerometer in micro-g, against the cluster time in s.
    Returns a :class:`matplotlib.figure.Figure`."""
    from matplotlib.figure import Figure

    scale, unit = _DISPLAY[fit.kind]
    curve = fit.curve
    lo, hi = curve.band(level)
    T = curve.tau
    Tf = np.geomspace(T[0], T[-1], 200)
    fig = Figure(figsize=(10.5, 3.6))
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.14, top=0.92, wspace=0.06)
    axes = fig.subplots(1, 3, sharey=True)
    name = "Gyro" if fit.kind == "gyro" else "Accelerometer"
    for i, (ax, a) in enumerate(zip(axes, fit.axes, strict=True)):
        ax.fill_between(T, lo[:, i] / scale, hi[:, i] / scale, color="0.8", lw=0,
                        label=f"{round(level * 100)} % interval")
        ax.loglog(T, curve.adev[:, i] / scale, "k.-", lw=0.8, ms=3, label="measured")
        for term, av in a.terms(Tf).items():
            if np.any(av > 0):
                label, color = _TERM_STYLE[term]
                ax.loglog(Tf, np.sqrt(av) / scale, ls="--", lw=1.0, color=color, label=label)
        ax.loglog(Tf, np.sqrt(a.avar(Tf)) / scale, color="#ff7f0e", lw=1.3, label="total fit")
        ax.set_title(f"{name}, {AXES[i]} axis", fontsize=9)
        ax.set_xlabel("cluster time T [s]")
        ax.grid(True, which="both", alpha=0.3)
        ax.tick_params(labelsize=8)
    positive = curve.adev[curve.adev > 0]
    if positive.size:
        axes[0].set_ylim(positive.min() / scale / 3, positive.max() / scale * 3)
    axes[0].set_ylabel(f"Allan deviation [{unit}]")
    handles: dict = {}
    for ax in axes:  # every term drawn on some axis, once
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, h)
    order = [f"{round(level * 100)} % interval", "measured", *(v[0] for v in _TERM_STYLE.values()),
             "total fit"]
    labels = [k for k in order if k in handles]
    axes[0].legend([handles[k] for k in labels], labels, fontsize=7, loc="best")
    return fig
