"""Plot functions: each takes computed data and returns the matplotlib figure and axes.

As in python-control, every function takes ``ax=`` (draw into existing axes), ``label=``
and further keyword arguments that go to matplotlib's line call (``color=``, ``lw=``, ...).
Legends are placed outside the data area so they never cover a curve.
"""
from __future__ import annotations

import numpy as np

__all__ = ["plot_max_singular_value", "plot_bode_siso", "new_figure", "legend_outside", "default_label"]


def new_figure(nrows: int = 1, ncols: int = 1, figsize=(7.0, 4.2), **kwargs):
    """A figure that does not need a display (Agg canvas), so reports run headless."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(nrows, ncols, **kwargs)
    return fig, axes


def legend_outside(ax_or_fig, where: str = "right", **kwargs):
    """A legend beside (``where="right"``) or below (``"below"``) the data, never over it.

    Given a figure, one legend for the whole figure from the handles of its first axes.
    """
    kwargs.setdefault("fontsize", "small")
    kwargs.setdefault("frameon", False)
    if hasattr(ax_or_fig, "axes") and not hasattr(ax_or_fig, "plot"):  # a Figure
        fig = ax_or_fig
        handles, labels = fig.axes[0].get_legend_handles_labels()
        loc = "outside right upper" if where == "right" else "outside lower center"
        if where != "right":
            kwargs.setdefault("ncols", min(3, max(1, len(labels))))
        return fig.legend(handles, labels, loc=loc, **kwargs)
    ax = ax_or_fig
    if where == "right":
        return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **kwargs)
    handles, labels = ax.get_legend_handles_labels()
    kwargs.setdefault("ncols", min(3, max(1, len(labels))))
    return ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), borderaxespad=0.0, **kwargs)


def default_label(name: str) -> str:
    """What a curve is, from a response's name: 'T' alone says nothing, so it says
    'largest singular value of T'."""
    return rf"$\bar\sigma$({name})" if name else r"$\bar\sigma$"


def plot_max_singular_value(curves, ax=None, title: str = "", ylim=None, label=None, legend: bool = True,
                            **kwargs):
    """Largest singular value in dB against log frequency, as Figs. 3, 5, 6 draw T.

    ``curves``: FrequencyResponse objects, or (freq_hz, db, label, style-dict) tuples.
    ``label``: one label per curve (a string for one curve, a list for several); the
    default is the response's name. Further keyword arguments (``color=``, ``lw=``,
    ``linestyle=``, ...) go to every line. Returns (fig, ax).
    """
    curves = list(curves)
    labels = [label] if isinstance(label, str) else (list(label) if label is not None else [None] * len(curves))
    if len(labels) != len(curves):
        raise ValueError(f"label must give one label per curve ({len(curves)}), got {len(labels)}")
    if ax is None:
        fig, ax = new_figure()
    else:
        fig = ax.figure
    for c, lab in zip(curves, labels):
        if hasattr(c, "max_singular_value_db"):
            ax.semilogx(c.freq_hz, c.max_singular_value_db(),
                        label=lab if lab is not None else default_label(c.name), **kwargs)
        else:
            f, db, own, style = c
            ax.semilogx(f, db, label=lab if lab is not None else own, **{**style, **kwargs})
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel(r"$\bar\sigma(\mathcal{T})$ [dB]")
    ax.grid(True, which="both", alpha=0.3)
    if ylim is not None:
        ax.set_ylim(*ylim)
    if title:
        ax.set_title(title)
    if legend:
        legend_outside(ax)
    return fig, ax


def plot_bode_siso(freq_hz, responses, labels, styles=None, title: str = "", axes=None, **kwargs):
    """Magnitude (dB) and phase (deg) of SISO responses, one line each (Fig. 4).

    ``axes``: an existing (magnitude, phase) pair; keyword arguments go to every line.
    Returns (fig, (ax_mag, ax_phase)).
    """
    if axes is None:
        fig, (ax_m, ax_p) = new_figure(2, 1, figsize=(7.0, 5.5), sharex=True)
    else:
        ax_m, ax_p = axes
        fig = ax_m.figure
    styles = styles or [{}] * len(responses)
    if not (len(responses) == len(labels) == len(styles)):
        raise ValueError(f"need one label and one style per response ({len(responses)}), "
                         f"got {len(labels)} labels and {len(styles)} styles")
    for h, label, style in zip(responses, labels, styles):
        h = np.asarray(h)
        ax_m.semilogx(freq_hz, 20 * np.log10(np.abs(h)), label=label, **{**style, **kwargs})
        ax_p.semilogx(freq_hz, np.degrees(np.unwrap(np.angle(h))), label=label, **{**style, **kwargs})
    ax_m.set_ylabel("magnitude [dB]")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    legend_outside(ax_m)
    if title:
        ax_m.set_title(title)
    return fig, (ax_m, ax_p)
