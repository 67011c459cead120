"""Five-panel retrieval figures in the layout of the paper's Figs. 2-4, and figures for
files.

Importing this module leaves matplotlib's backend alone (a notebook keeps its inline
one).  Figures written to files (`save_retrieval_figure`, the sweep and tuning reports'
plots) are plain `matplotlib.figure.Figure`s, drawn by the Agg renderer when saved, with
no pyplot state and no display; `retrieval_figure` makes a pyplot figure, for showing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # matplotlib is imported where a figure is made: ~1 s off every import
    import matplotlib.figure

PANELS = (
    "a) Length and rotations",
    "b) Longitudinal generalized coordinates",
    "c) Transverse modal coordinates",
    "d) Thrusts",
    "e) Tension at both ends",
)


def figure_for_file(**kwargs) -> matplotlib.figure.Figure:
    """A figure to draw and save (`fig.savefig(path)`), independent of backend and pyplot.

    Nothing to close, nothing shown.

    Args:
        **kwargs: passed to `matplotlib.figure.Figure` (figsize, layout).

    Returns:
        The `matplotlib.figure.Figure`.
    """
    import matplotlib.figure

    return matplotlib.figure.Figure(**kwargs)


def _valid(history):
    h = {k: np.asarray(v) for k, v in history.items()}
    keep = np.isfinite(h["t"])
    return {k: v[keep] for k, v in h.items()}


FIGSIZE = (8.5, 13)


def retrieval_figure(history, title: str = "", summary: dict | None = None):
    """A pyplot figure with panels a-e (the paper's Figs. 2-4), for showing.

    E.g. inline in a notebook.  The time axis is hours; angles in degrees; thrusts and
    tensions in N; L in km.

    Args:
        history: a `Result.history` (one trajectory).
        title: the figure's title.
        summary: a `summary_to_json` dict: adds the status, time and impulse to the title.

    Returns:
        The pyplot figure.
    """
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=FIGSIZE, layout="constrained")
    return draw_retrieval(fig, history, title, summary)


def draw_retrieval(fig, history, title: str = "", summary: dict | None = None):
    """Draw the five panels into an empty figure.

    Args:
        fig: the empty figure.
        history: a `Result.history` (one trajectory).
        title: the figure's title.
        summary: a `summary_to_json` dict, as in `retrieval_figure`.

    Returns:
        `fig`.
    """
    h = _valid(history)
    t_h = h["t"] / 3600.0
    axes = fig.subplots(5, 1, sharex=True)
    ax = axes[0]
    ax.plot(t_h, np.degrees(h["alpha_minus_pi"]), label=r"$\alpha-\pi$ [deg]")
    ax.plot(t_h, np.degrees(h["gamma"]), label=r"$\gamma$ [deg]")
    ax.set_ylabel("rotation [deg]")
    ax2 = ax.twinx()
    ax2.plot(t_h, h["L"] / 1e3, "k--", lw=1, label="L [km]")
    ax2.set_ylabel("L [km]")
    lines = ax.get_lines() + ax2.get_lines()
    ax.legend(lines, [ln.get_label() for ln in lines], loc="upper right", fontsize=8)

    ax = axes[1]
    ax.plot(t_h, h["C1"], label="$C_1$")
    ax.plot(t_h, h["C2"], label="$C_2$")
    ax.set_ylabel("longitudinal [-]")
    ax.legend(fontsize=8)

    ax = axes[2]
    for n in ("A1", "A2", "B1", "B2"):
        ax.plot(t_h, h[n], label=f"${n[0]}_{n[1]}$", lw=1)
    ax.set_ylabel("transverse [-]")
    ax.legend(fontsize=8, ncol=4)

    ax = axes[3]
    ax.plot(t_h, h["T_alpha"], label=r"$T_\alpha$")
    ax.plot(t_h, h["T_gamma"], label=r"$T_\gamma$")
    ax.plot(t_h, h["T_c"], label="$T_c$")
    ax.set_ylabel("thrust [N]")
    ax.legend(fontsize=8, ncol=3)

    ax = axes[4]
    ax.plot(t_h, h["tension_shuttle"], label="shuttle end", lw=1)
    ax.plot(t_h, h["tension_subsatellite"], label="subsatellite end", lw=1)
    ax.set_ylabel("tension [N]")
    ax.set_xlabel("time [h]")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.legend(fontsize=8)

    for a, name in zip(axes, PANELS, strict=True):
        a.set_title(name, loc="left", fontsize=9)
        a.grid(alpha=0.3)
    if summary is not None:
        imp = summary.get("impulse_Ns", {})
        t_h = summary.get("retrieval_time_s", np.nan) / 3600
        note = (
            f"{summary.get('status', '')}: t = {t_h:.2f} h,"
            f" impulse = {imp.get('total', np.nan):,.0f} N s"
        )
        title = f"{title}  ({note})" if title else note
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


def save_retrieval_figure(history, path, title: str = "", summary: dict | None = None):
    """The panels of `retrieval_figure`, drawn on a `figure_for_file` and saved (110 dpi).

    Args:
        history: a `Result.history` (one trajectory).
        path: the image file.
        title: the figure's title.
        summary: a `summary_to_json` dict, as in `retrieval_figure`.

    Returns:
        `path`, as given.
    """
    fig = draw_retrieval(
        figure_for_file(figsize=FIGSIZE, layout="constrained"), history, title, summary
    )
    fig.savefig(path, dpi=110)
    return path
