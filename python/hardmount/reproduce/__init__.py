"""``hardmount reproduce``: run the paper's study and write report.html, figures/*.png, results.json."""
from __future__ import annotations

import datetime as _dt
import json
import platform
from pathlib import Path

from ..progress import Progress
from .claims import Claim
from .frequency import run_frequency_study
from .report import figure_png, render_html

__all__ = ["reproduce", "Claim", "SCHEMA_VERSION"]

# results.json schema version; docs/results-schema.md describes every key.
SCHEMA_VERSION = 1


def reproduce(out_dir: str | Path = "hardmount-report", quick: bool = False, show_progress: bool = True) -> dict:
    """Run the study, write the report into ``out_dir`` and return the results dict.

    ``quick`` shortens the run for tests (fewer frequency points); the pipeline is the same.
    """
    from .. import __version__

    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    n_freq = 200 if quick else 400
    with Progress(5, "hardmount reproduce", enabled=show_progress) as progress:
        freq = run_frequency_study(n_freq=n_freq, progress=progress)
        progress.step("writing report")
        figures = {}
        for name, (fig, caption) in freq.figures.items():
            png = figure_png(fig)
            (out / "figures" / f"{name}.png").write_bytes(png)
            figures[name] = (png, caption)
        claims = freq.claims
        results = {
            "schema_version": SCHEMA_VERSION,
            "meta": {
                "hardmount_version": __version__,
                "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "python": platform.python_version(),
                "quick": quick,
                "model": "Stewart platform, flexible (Appendix E)",
                "a_rad_s": 2 * 2 * 3.141592653589793,
                "feedback": {"kv": 2000.0, "wi": 1.0},
                "n_freq": n_freq,
            },
            **freq.results(),
            "claims": [c.to_json() for c in claims],
        }
        (out / "results.json").write_text(json.dumps(results, indent=1, allow_nan=False))
        meta = {"hardmount": __version__, "created (UTC)": results["meta"]["created_utc"],
                "model": results["meta"]["model"], "a": "2 Hz", "kv": 2000, "wi": "1 rad/s",
                "mode": "quick" if quick else "full"}
        sections = [(
            "Sections 2-4: model-based feedforward in the frequency domain",
            "Largest singular value of the 6x6 transmissibility T = S_FB (P1 + P2 C_FF) (eq. 10) of the "
            "flexible 12-DOF model, skyhook feedback (5) closed with kv = 2000 N s/m and wi = 1 rad/s.",
            [(name, figures[name][0], figures[name][1]) for name in ("fig3", "fig4", "fig5", "fig6")],
        )]
        html_text = render_html("hardmount: reproduction of Beijen et al. (2018)", meta, claims, sections)
        (out / "report.html").write_text(html_text, encoding="utf-8")
    return results
