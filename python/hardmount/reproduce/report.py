"""A self-contained HTML report: figures embedded as base64 PNG, the claims table, metadata."""
from __future__ import annotations

import base64
import html
import io
import json

__all__ = ["render_html", "figure_png"]

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1200px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.6em}h2{border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;width:100%;font-size:.9em}th,td{border:1px solid #ddd;padding:.35em .5em;
vertical-align:top;text-align:left}th{background:#f4f4f4}td.pass{background:#e6f4ea;color:#137333;font-weight:600}
td.fail{background:#fce8e6;color:#a50e0e;font-weight:600}figure{margin:1.2em 0}figure img{max-width:100%}
figcaption{font-size:.9em;color:#555}code{background:#f4f4f4;padding:0 .2em;word-break:break-all}
.meta{font-size:.85em;color:#555}table.claims{table-layout:fixed}table.claims th:nth-child(1){width:13%}
table.claims th:nth-child(2){width:30%}table.claims th:nth-child(3){width:15%}table.claims th:nth-child(4){width:12%}
table.claims th:nth-child(5){width:6%}nav li{margin:.1em 0}
"""


def figure_png(fig, dpi: int = 110) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _fmt(x) -> str:
    if isinstance(x, float):
        return f"{x:.4g}"
    if isinstance(x, (list, dict)):
        return html.escape(json.dumps(x))
    return html.escape(str(x))


def render_html(title: str, meta: dict, claims: list, sections: list) -> str:
    """``sections``: (heading, intro_text, [(name, png_bytes, caption), ...][, (header, rows)]);
    ``claims``: Claim objects."""
    e = html.escape
    n_pass = sum(c.passed for c in claims)
    rows = "\n".join(
        f"<tr><td><code>{e(c.id)}</code><br><small>{e(c.section)}</small></td><td>{e(c.statement)}</td>"
        f"<td>{_fmt(c.measured)}</td>"
        f"<td>{e(c.target)}</td><td class='{'pass' if c.passed else 'fail'}'>{'pass' if c.passed else 'FAIL'}</td>"
        f"<td>{e(c.note)}</td></tr>"
        for c in claims
    )
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>{e(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{e(title)}</h1>",
        "<p class='meta'>" + " &middot; ".join(f"{e(k)}: {e(str(v))}" for k, v in meta.items()) + "</p>",
        f"<h2>Claims of the paper</h2><p>{n_pass} of {len(claims)} hold: the paper's claims, plus checks of this "
        "implementation (section 'validation' and 'reliability'). Every value was measured by this run; the "
        "numbers are also in <code>results.json</code>. Where a claim does not hold, the last column says why.</p>",
        "<nav><ul>" + "".join(f"<li><a href='#s{i}'>{e(sec[0])}</a></li>" for i, sec in enumerate(sections))
        + "</ul></nav>",
        "<table class='claims'><tr><th>id</th><th>claim</th><th>measured</th><th>target</th><th>result</th>"
        "<th>how measured</th></tr>",
        rows, "</table>",
    ]
    for i, section in enumerate(sections):
        heading, intro, figs = section[:3]
        table = section[3] if len(section) > 3 else None
        parts.append(f"<h2 id='s{i}'>{e(heading)}</h2>")
        if intro:
            parts.append(f"<p>{e(intro)}</p>")
        if table is not None:
            head, body = table
            parts.append("<table><tr>" + "".join(f"<th>{e(h)}</th>" for h in head) + "</tr>")
            parts += ["<tr>" + "".join(f"<td>{e(c)}</td>" for c in row) + "</tr>" for row in body]
            parts.append("</table>")
        for name, png, caption in figs:
            b64 = base64.b64encode(png).decode("ascii")
            parts.append(f"<figure id='{e(name)}'><img alt='{e(name)}' src='data:image/png;base64,{b64}'>"
                         f"<figcaption>{e(caption)}</figcaption></figure>")
    parts.append("</body></html>")
    return "\n".join(parts)
