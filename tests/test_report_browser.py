"""The report in a real browser (headless Chromium) at 1400, 800 and 420 px: every image
decodes, nothing overflows horizontally, the claims table is whole (every cell inside
the viewport, none of its content cut), and every figure is drawn at a scale at which its
tick labels are at least 9 px high and links to its full-size image. Screenshots and the
checked DOM are kept under test-artifacts/report-browser/ (gitignored)."""
import json
import re
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

from hardmount.reproduce.report import TICK_KEY

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "test-artifacts" / "report-browser"
WIDTHS = (1400, 800, 420)
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="needs Chromium: apt-get install -y chromium (make install-test does it)")

# Runs in the page once every image has been decoded (or failed to) and writes its findings
# into the DOM, which --dump-dom then prints.
CHECKS = """
<script>
window.addEventListener('load', async () => {
  // after 'load' every image has loaded; a PNG that does not decode has naturalWidth 0
  const imgs = [...document.images];
  const decoded = imgs.map(i => i.complete && i.naturalWidth > 0 && i.naturalHeight > 0);
  const vw = document.documentElement.clientWidth;
  // what lies inside a figure's own scroll box is clipped by it: the box must fit, its content may not
  const scrolled = e => e.parentElement && e.parentElement.closest('.figscroll');
  const outside = [...document.querySelectorAll('body *')].filter(e => {
    const r = e.getBoundingClientRect();
    return r.width > 0 && !scrolled(e) && (r.right > vw + 1 || r.left < -1);
  }).map(e => e.tagName + (e.id ? '#' + e.id : '') + (e.className ? '.' + e.className : ''));
  // each figure: its drawn and natural width, and the image its link opens, loaded
  const load = src => new Promise(ok => { const i = new Image();
    i.onload = () => ok([i.naturalWidth, i.naturalHeight]); i.onerror = () => ok(null); i.src = src; });
  const figures = await Promise.all([...document.querySelectorAll('figure')].map(async f => {
    const img = f.querySelector('img'), a = img && img.closest('a');
    return {name: f.id, rendered_width: img.getBoundingClientRect().width, natural_width: img.naturalWidth,
            natural_height: img.naturalHeight, href: a ? a.getAttribute('href') : null,
            linked: a ? await load(a.href) : null,
            box_scrolls: img.closest('.figscroll').scrollWidth > img.closest('.figscroll').clientWidth + 1};
  }));
  const cells = [...document.querySelectorAll('#claims td')];
  const res = {
    viewport: vw,
    scroll_width: document.documentElement.scrollWidth,
    images: imgs.length,
    decoded: decoded.filter(Boolean).length,
    outside: outside.slice(0, 20),
    claim_rows: document.querySelectorAll('#claims tr').length - 1,
    cells: cells.length,
    cells_visible: cells.filter(td => { const r = td.getBoundingClientRect();
      return r.width > 0 && r.height > 0 && r.left >= -1 && r.right <= vw + 1; }).length,
    cells_cut: cells.filter(td => td.scrollWidth > td.clientWidth + 1).map(td => td.textContent.slice(0, 40)),
    figures: figures,
  };
  window.parent.postMessage(JSON.stringify(res), '*');
});
</script>
"""

# Chromium's headless window is at least 500 px wide, so the report is opened in an iframe
# of exactly the width under test; the iframe's viewport (and its media queries) is that width.
FRAME = """<!DOCTYPE html><html><head><meta charset='utf-8'><style>body{{margin:0}}
iframe{{border:0;width:{width}px;height:2400px;display:block}}</style></head><body>
<iframe src="{src}"></iframe>
<script>
window.addEventListener('message', ev => {{
  const pre = document.createElement('pre');
  pre.id = 'browser-checks';
  pre.textContent = ev.data;
  document.body.appendChild(pre);
}});
</script></body></html>
"""


def png_dpi_and_tick_points(path: Path) -> tuple[float, float]:
    """The PNG's own dpi (pHYs) and the tick label size matplotlib drew (the tEXt chunk the
    report's figure_png writes), read here without the report's code."""
    png, pos, dpi, pt = path.read_bytes(), 8, None, None
    while pos < len(png):
        n, kind = struct.unpack(">I4s", png[pos:pos + 8])
        data = png[pos + 8:pos + 8 + n]
        if kind == b"pHYs":
            assert data[8] == 1, "pHYs not in pixels per metre"
            dpi = struct.unpack(">I", data[:4])[0] * 0.0254
        elif kind == b"tEXt" and data.split(b"\0")[0] == TICK_KEY.encode():
            pt = float(data.split(b"\0")[1])
        pos += 12 + n
    assert dpi and pt, f"{path.name}: no dpi or no tick label size"
    return dpi, pt


def _chromium(*args, timeout=120):
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
           "--virtual-time-budget=20000", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def report(tmp_path_factory, quick_report):
    """The session's shortened study (tests/conftest.py), copied: the checked page and the
    frames are written beside it. The report is one self-contained file."""
    out = tmp_path_factory.mktemp("browser-report")
    for name in ("report.html", "results.json"):
        shutil.copy2(quick_report[0] / name, out / name)
    shutil.copytree(quick_report[0] / "figures", out / "figures")  # what the figures link to
    results = json.loads((out / "results.json").read_text())
    checked = out / "report-checked.html"
    checked.write_text((out / "report.html").read_text().replace("</body>", CHECKS + "</body>"))
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return out, checked, results


@pytest.mark.parametrize("width", WIDTHS)
def test_report_in_chromium(report, width):
    out, checked, results = report
    frame = out / f"frame-{width}.html"
    frame.write_text(FRAME.format(width=width, src=checked.name))
    window = f"--window-size={max(width, 500)},2400"
    shot = ARTIFACTS / f"report-{width}px.png"
    proc = _chromium(window, f"--screenshot={shot}", frame.as_uri())
    assert shot.exists() and shot.stat().st_size > 10_000, proc.stderr[-2000:]
    proc = _chromium(window, "--dump-dom", frame.as_uri())
    assert proc.returncode == 0, proc.stderr[-2000:]
    (ARTIFACTS / f"frame-{width}px.dom.html").write_text(proc.stdout)
    m = re.search(r"<pre id=\"browser-checks\">(.*?)</pre>", proc.stdout, flags=re.S)
    assert m, "the check script did not run"
    res = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    (ARTIFACTS / f"report-{width}px.checks.json").write_text(json.dumps(res, indent=1))
    assert res["viewport"] == width, res
    assert res["images"] == 10 and res["decoded"] == 10, res  # 9 of the paper, 1 beyond it
    assert res["scroll_width"] <= res["viewport"], res  # no horizontal scrolling
    assert res["outside"] == [], res
    n_claims = len(results["claims"])
    assert res["claim_rows"] == n_claims and res["cells"] == 5 * n_claims, res
    assert res["cells_visible"] == res["cells"], res
    assert res["cells_cut"] == [], res
    # every figure: tick labels drawn at least 9 px high, a link to its full-size image
    figures = res["figures"]
    assert len(figures) == res["images"], figures
    for f in figures:
        dpi, pt = png_dpi_and_tick_points(out / "figures" / f"{f['name']}.png")
        f["tick_label_px"] = pt * dpi / 72 * f["rendered_width"] / f["natural_width"]
    (ARTIFACTS / f"report-{width}px.checks.json").write_text(json.dumps(res, indent=1))
    small = {f["name"]: round(f["tick_label_px"], 1) for f in figures if f["tick_label_px"] < 9.0}
    assert small == {}, f"tick labels below 9 px at {width} px: {small}"
    for f in figures:
        assert f["href"] == f"figures/{f['name']}.png", f
        assert f["linked"] == [f["natural_width"], f["natural_height"]], f  # the same image, full size
    if width == 420:  # the multi-panel figures are wider than the page there: they scroll in their box
        assert {f["name"] for f in figures if f["box_scrolls"]} >= {"fig11", "any_plant"}, figures
