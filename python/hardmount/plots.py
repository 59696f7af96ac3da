"""Plot functions: each takes computed data and returns the matplotlib figure and axes."""
from __future__ import annotations

import numpy as np

__all__ = ["plot_max_singular_value", "plot_bode_siso", "new_figure"]


def new_figure(nrows: int = 1, ncols: int = 1, figsize=(7.0, 4.2), **kwargs):
    """A figure that does not need a display (Agg canvas), so reports run headless."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(nrows, ncols, **kwargs)
    return fig, axes


def plot_max_singular_value(curves, ax=None, title: str = "", ylim=None):
    """Largest singular value in dB against log frequency, as Figs. 3, 5, 6 draw T.

    ``curves``: FrequencyResponse objects, or (freq_hz, db, label, style-dict) tuples.
    """
    if ax is None:
        fig, ax = new_figure()
    else:
        fig = ax.figure
    for c in curves:
        if hasattr(c, "max_singular_value_db"):
            ax.semilogx(c.freq_hz, c.max_singular_value_db(), label=c.name)
        else:
            f, db, label, style = c
            ax.semilogx(f, db, label=label, **style)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel(r"$\bar\sigma(\mathcal{T})$ [dB]")
    ax.grid(True, which="both", alpha=0.3)
    if ylim is not None:
        ax.set_ylim(*ylim)
    if title:
        ax.set_title(title)
    ax.legend(loc="lower left", fontsize="small")
    return fig, ax


def plot_bode_siso(freq_hz, responses, labels, styles=None, title: str = ""):
    """Magnitude (dB) and phase (deg) of SISO responses, one line each (Fig. 4)."""
    fig, (ax_m, ax_p) = new_figure(2, 1, figsize=(7.0, 5.5), sharex=True)
    styles = styles or [{}] * len(responses)
    for h, label, style in zip(responses, labels, styles):
        h = np.asarray(h)
        ax_m.semilogx(freq_hz, 20 * np.log10(np.abs(h)), label=label, **style)
        ax_p.semilogx(freq_hz, np.degrees(np.unwrap(np.angle(h))), label=label, **style)
    ax_m.set_ylabel("magnitude [dB]")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize="small")
    if title:
        ax_m.set_title(title)
    return fig, (ax_m, ax_p)
