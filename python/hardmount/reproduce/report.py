"""A self-contained HTML report: figures embedded as base64 PNG, the claims table, metadata.

Every figure links to its full-size PNG (``figures/<name>.png`` beside report.html) and is
never drawn smaller than the scale at which its tick labels are ``LEGIBLE_PX`` high: where
the page is narrower than that, the figure scrolls sideways in its own box instead of
shrinking (the page itself never scrolls sideways). The scale comes from the PNG itself:
its dpi (pHYs chunk) and the tick label size matplotlib drew (a tEXt chunk ``figure_png``
writes).
"""
from __future__ import annotations

import base64
import html
import io
import math
import struct

__all__ = ["render_html", "figure_png", "png_info", "tick_label_points", "LEGIBLE_PX", "TICK_KEY"]

LEGIBLE_PX = 9.5  # smallest tick label height (CSS px) a figure is drawn at: 9 px and a margin for rounding
TICK_KEY = "hardmount:tick_label_pt"  # PNG tEXt key: the smallest tick label font size of the figure, points

_CSS = """
*{box-sizing:border-box}
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1200px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45;overflow-wrap:break-word}
h1{font-size:1.6em}h2{border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;width:100%;font-size:.9em}th,td{border:1px solid #ddd;padding:.35em .5em;
vertical-align:top;text-align:left}th{background:#f4f4f4}td.pass{background:#e6f4ea;color:#137333;font-weight:600}
td.fail{background:#fce8e6;color:#a50e0e;font-weight:600}figure{margin:1.2em 0}
figure img{max-width:100%;height:auto;display:block}
div.figscroll{overflow-x:auto;max-width:100%}div.figscroll a{display:inline-block}
figcaption{font-size:.9em;color:#555}code{background:#f4f4f4;padding:0 .2em;overflow-wrap:anywhere}
td code.id{overflow-wrap:normal;word-break:normal}
details summary{cursor:pointer;color:#555;font-size:.9em}details p{margin:.3em 0;color:#444}
.meta{font-size:.85em;color:#555}table.claims{table-layout:fixed}
table.claims col.id{width:17%}table.claims col.claim{width:41%}table.claims col.measured{width:18%}
table.claims col.target{width:15%}table.claims col.result{width:9%}nav li{margin:.1em 0}
span.v{white-space:nowrap}
@media (max-width:900px){
 table.cards,table.cards tbody,table.cards tr,table.cards td{display:block;width:100%}
 table.cards tr:first-child{display:none}
 table.cards tr{border:1px solid #ccc;margin:0 0 .8em 0}
 table.cards td{border:none;border-bottom:1px solid #eee}
 table.cards td::before{content:attr(data-label);display:block;font-size:.75em;color:#777;
  text-transform:uppercase;letter-spacing:.03em}
}
"""

_UNITS = (("_db", "dB"), ("_hz", "Hz"), ("_s", "s"))


def tick_label_points(fig) -> float | None:
    """The smallest font size (points) of the tick labels the figure draws, None without any."""
    fig.draw_without_rendering()  # tick labels get their text (and visibility) when drawn
    sizes = [t.get_fontsize() for ax in fig.axes for axis in (ax.xaxis, ax.yaxis)
             for t in axis.get_ticklabels(which="both") if t.get_visible() and t.get_text()]
    return min(sizes) if sizes else None


def figure_png(fig, dpi: int = 110) -> bytes:
    """The figure as PNG; the PNG records its dpi and its smallest tick label size (``TICK_KEY``)."""
    pt = tick_label_points(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={TICK_KEY: f"{pt:g}"} if pt else None)
    return buf.getvalue()


def png_info(png: bytes) -> dict:
    """Width and height (px), dpi (from pHYs; None without it) and the tick label size in
    points (``TICK_KEY``; None without it) of a PNG."""
    if png[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    info = {"width": None, "height": None, "dpi": None, "tick_pt": None}
    pos = 8
    while pos + 8 <= len(png):
        n, kind = struct.unpack(">I4s", png[pos:pos + 8])
        data = png[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            info["width"], info["height"] = struct.unpack(">II", data[:8])
        elif kind == b"pHYs" and data[8] == 1:  # unit: metre
            info["dpi"] = round(struct.unpack(">I", data[:4])[0] * 0.0254, 1)
        elif kind == b"tEXt":
            key, _, value = data.partition(b"\0")
            if key.decode("latin-1") == TICK_KEY:
                info["tick_pt"] = float(value)
        elif kind in (b"IDAT", b"IEND"):
            break  # matplotlib writes its chunks before the image data
        pos += 12 + n
    return info


def _legible_width(info: dict) -> int | None:
    """The narrowest width (CSS px) at which the figure's tick labels are LEGIBLE_PX high,
    never more than its natural width; None when the PNG does not say."""
    if not (info["dpi"] and info["tick_pt"] and info["width"]):
        return None
    natural_px = info["tick_pt"] * info["dpi"] / 72.0
    return min(info["width"], math.ceil(info["width"] * LEGIBLE_PX / natural_px))


def _number(x, unit: str = "") -> str:
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        text = f"{x:.4g}"
    elif isinstance(x, int):
        text = str(x)
    else:
        return html.escape(str(x))
    return f"<span class='v'>{text}&nbsp;{html.escape(unit)}</span>" if unit else text


def _key(k: str, unit: str) -> tuple[str, str]:
    """A dict key as words, and the unit its suffix names (passive_peak_db -> 'passive peak', dB)."""
    for suffix, u in _UNITS:
        if k.endswith(suffix):
            return k[: -len(suffix)].replace("_", " "), u
    return k.replace("_", " "), unit


def format_measured(x, unit: str = "") -> str:
    """A measured value as HTML with its unit: numbers, lists of them, dicts as 'key: value'."""
    if isinstance(x, dict):
        lines = []
        for k, v in x.items():
            name, u = _key(str(k), unit)
            lines.append(f"{html.escape(name)}: {format_measured(v, u)}")
        return "<br>".join(lines)
    if isinstance(x, (list, tuple)):
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in x):
            text = ", ".join(_number(v) for v in x)
            return f"{text}&nbsp;<span class='v'>{html.escape(unit)}</span>" if unit else text
        return ", ".join(format_measured(v, unit) for v in x)
    return _number(x, unit)


def _id(text: str) -> str:
    """An id that may break after underscores only, never inside a word."""
    return "_<wbr>".join(html.escape(part) for part in text.split("_"))


def _figure(name: str, png: bytes, caption: str, href: str) -> str:
    e = html.escape
    info = png_info(png)
    b64 = base64.b64encode(png).decode("ascii")
    legible = _legible_width(info)
    size = f" width='{info['width']}' height='{info['height']}'" if info["width"] else ""
    style = f" style='min-width:{legible}px'" if legible else ""
    data = "".join(f" data-{k}='{info[key]:g}'" for k, key in (("dpi", "dpi"), ("tick-pt", "tick_pt")) if info[key])
    full = f"full-size image, {info['width']} x {info['height']} px" if info["width"] else "full-size image"
    return (f"<figure id='{e(name)}'><div class='figscroll'><a href='{e(href)}' title='{e(full)}'>"
            f"<img alt='{e(name)}' src='data:image/png;base64,{b64}'{size}{style}{data}></a></div>"
            f"<figcaption>{e(caption)} <a href='{e(href)}'>({e(full)})</a></figcaption></figure>")


def render_html(title: str, meta: dict, claims: list, sections: list, figure_href: str = "figures/{name}.png") -> str:
    """``sections``: (heading, intro_text, [(name, png_bytes, caption), ...][, (header, rows)
    [, [(paragraph, (header, rows)), ...]]]), the last: more tables after the figures, each
    after its paragraph; ``claims``: Claim objects; ``figure_href``: where each figure's
    full-size PNG is, relative to the report (``{name}`` is the figure's name)."""
    e = html.escape
    judged = [c for c in claims if getattr(c, "applies", True)]  # a claim not judged here is not counted
    n_pass = sum(c.passed for c in judged)
    n_short = sum(bool(getattr(c, "shortened", False)) for c in claims)
    # not judged for another reason than the model or a shortened run (a check whose input is
    # not at hand, e.g. the source tree's API corpus): each says why
    others = [c for c in claims if not getattr(c, "applies", True) and not getattr(c, "shortened", False)
              and not getattr(c, "paper_only", True)]
    n_na = len(claims) - len(judged) - n_short - len(others)

    def result(c) -> str:
        if not getattr(c, "applies", True):
            return ("<td data-label='result' style='background:#eef0f4;color:#555;font-weight:600' "
                    f"title='{e(c.not_applicable)}'>n/a</td>")
        return f"<td data-label='result' class='{'pass' if c.passed else 'fail'}'>{'pass' if c.passed else 'FAIL'}</td>"

    def note(c) -> str:
        if getattr(c, "applies", True):
            text = c.note
        elif getattr(c, "shortened", False):
            text = f"Not judged by the shortened run (--quick): {c.needs_full_run}. {c.note}".strip()
        else:
            text = f"Does not apply: {c.not_applicable}. {c.note}".strip()
        opened = "" if c.passed or not getattr(c, "applies", True) else " open"
        return f"<details{opened}><summary>how measured</summary><p>{e(text)}</p></details>" if text else ""

    rows = "\n".join(
        f"<tr><td data-label='id'><code class='id'>{_id(c.id)}</code><br><small>{e(c.section)}</small></td>"
        f"<td data-label='claim'>{e(c.statement)}" + note(c)
        + f"</td><td data-label='measured'>{format_measured(c.measured, c.unit)}</td>"
        f"<td data-label='target'>{e(c.target)}</td>" + result(c) + "</tr>"
        for c in claims
    )
    not_applying = (f" {n_na} of the paper's claims do not apply to this model (marked n/a): their targets are "
                    "numbers of the paper's own plant, so the value measured here is given but not judged."
                    if n_na else "")
    not_run = "".join(f" {c.id} is not judged (marked n/a): {c.not_applicable}." for c in others)
    not_judged = (f" This is a shortened run (--quick): {n_short} claims about what takes the full run's durations "
                  "to happen (converged weights, convergence times, long measurements) are measured but not judged "
                  "(marked n/a); the full run judges them." if n_short else "")
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>{e(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{e(title)}</h1>",
        "<p class='meta'>" + " &middot; ".join(f"{e(k)}: {e(str(v))}" for k, v in meta.items()) + "</p>",
        f"<h2>Claims of the paper</h2><p>{n_pass} of {len(judged)} hold: the paper's claims, plus checks of this "
        "implementation (section 'validation' and 'reliability'). Every value was measured by this run; the "
        "numbers are also in <code>results.json</code> (curves on a log grid; full resolution in "
        f"<code>results.npz</code>). Where a claim does not hold, 'how measured' under it says why."
        f"{e(not_applying)}{e(not_run)}{e(not_judged)}</p>",
        "<nav><ul>" + "".join(f"<li><a href='#s{i}'>{e(sec[0])}</a></li>" for i, sec in enumerate(sections))
        + "</ul></nav>",
        "<table class='claims cards' id='claims'><colgroup><col class='id'><col class='claim'><col class='measured'>"
        "<col class='target'><col class='result'></colgroup>"
        "<tr><th>id</th><th>claim</th><th>measured</th><th>target</th><th>result</th></tr>",
        rows, "</table>",
    ]
    for i, section in enumerate(sections):
        heading, intro, figs = section[:3]
        table = section[3] if len(section) > 3 else None
        more = section[4] if len(section) > 4 else ()
        parts.append(f"<h2 id='s{i}'>{e(heading)}</h2>")

        def add_table(table):
            head, body = table
            parts.append("<table class='cards'><tr>" + "".join(f"<th>{e(h)}</th>" for h in head) + "</tr>")
            parts.extend("<tr>" + "".join(f"<td data-label='{e(h)}'>{e(c)}</td>" for h, c in zip(head, row))
                         + "</tr>" for row in body)
            parts.append("</table>")

        if intro:
            parts.append(f"<p>{e(intro)}</p>")
        if table is not None:
            add_table(table)
        for name, png, caption in figs:
            parts.append(_figure(name, png, caption, figure_href.format(name=name)))
        for paragraph, extra in more:
            parts.append(f"<p>{e(paragraph)}</p>")
            add_table(extra)
    parts.append("</body></html>")
    return "\n".join(parts)
