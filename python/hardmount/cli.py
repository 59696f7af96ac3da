"""The ``hardmount`` command line."""
from __future__ import annotations

import argparse
import sys

__all__ = ["main"]


def _reproduce(args) -> int:
    from .reproduce import reproduce

    results = reproduce(args.out, quick=args.quick, show_progress=not args.no_progress)
    failed = [c["id"] for c in results["claims"] if not c["pass"]]
    n = len(results["claims"])
    print(f"report: {args.out}/report.html ({n - len(failed)} of {n} claims reproduced)")
    if failed:
        print("not reproduced: " + ", ".join(failed) + " (see the report for why)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="hardmount",
        description="Self-tuning MIMO disturbance feedforward for hard-mounted vibration isolators.",
    )
    parser.add_argument("--version", action="version", version=f"hardmount {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("reproduce", help="run the paper's study and write the report")
    p.add_argument("--out", default="hardmount-report", help="output folder (default: ./hardmount-report)")
    p.add_argument("--quick", action="store_true", help="a shortened run (for tests)")
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    p.set_defaults(func=_reproduce)
    b = sub.add_parser("bench", help="time the controller step and the closed-loop simulation")
    b.add_argument("--json", metavar="FILE", help="also write the measurements as JSON")
    b.add_argument("--samples", type=int, default=200_000, help="controller steps to time (default 200000)")
    b.add_argument("--seconds", type=float, default=40.0, help="simulated seconds of the closed loop (default 40)")
    b.set_defaults(func=_bench)
    return parser


def _bench(args) -> int:
    from .bench import main as bench_main

    return bench_main(args)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
