"""``python -m benchmarks SUITE [SUITE ...]``: run benchmark suites and print their figures."""

from __future__ import annotations

import argparse
import importlib
import sys

SUITES = {"env": "benchmarks.env", "solvers": "benchmarks.solvers", "expert": "benchmarks.expert",
          "offline": "benchmarks.offline", "scale": "benchmarks.scale"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks")
    parser.add_argument("suites", nargs="+", choices=sorted(SUITES))
    parser.add_argument("--quick", action="store_true", help="shorter timings (noisier)")
    args = parser.parse_args(argv)
    for suite in args.suites:
        importlib.import_module(SUITES[suite]).run(quick=args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
