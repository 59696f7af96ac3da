"""The report's figures carry what the page needs to draw them legibly: each PNG records its
dpi and the tick label size matplotlib drew, and the page never draws a figure smaller than
the width at which those labels are LEGIBLE_PX high (tests/test_report_browser.py measures
the result in a browser)."""
import re

import pytest

from hardmount.plots import new_figure
from hardmount.reproduce.report import LEGIBLE_PX, figure_png, png_info, render_html, tick_label_points


def _figure(labelsize=None, ncols=1):
    fig, axes = new_figure(ncols=ncols, figsize=(4.0 * ncols, 3.0))
    for ax in axes if ncols > 1 else [axes]:
        ax.semilogx([1, 10, 100], [0, 1, 2])
        if labelsize:
            ax.tick_params(labelsize=labelsize)
    return fig


def test_png_records_dpi_and_tick_label_size():
    info = png_info(figure_png(_figure(labelsize=7), dpi=100))
    assert (info["width"], info["height"]) == (400, 300)
    assert info["dpi"] == pytest.approx(100, abs=0.05)
    assert info["tick_pt"] == 7


def test_tick_label_size_is_the_smallest_drawn():
    fig = _figure(ncols=2)
    fig.axes[1].tick_params(axis="y", labelsize=6)
    assert tick_label_points(fig) == 6


def test_figure_is_never_drawn_below_legible_and_links_to_full_size():
    png = figure_png(_figure(ncols=3), dpi=110)  # 1320 px wide, 10 pt ticks: 15.3 px at full size
    page = render_html("t", {}, [], [("s", "", [("wide", png, "three panels")])])
    img = re.search(r"<a href='figures/wide.png'[^>]*><img [^>]*min-width:(\d+)px", page)
    assert img, page[-600:]
    min_width = int(img.group(1))
    assert 1320 * LEGIBLE_PX / (10 * 110 / 72) <= min_width < 1320
    assert "<div class='figscroll'>" in page and "overflow-x:auto" in page
