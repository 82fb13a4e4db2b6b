"""``python -m benchmarks SUITE [SUITE ...]``: run benchmark suites and print their figures."""

from __future__ import annotations

import argparse
import importlib
import sys

SUITES = {"env": "benchmarks.env", "solvers": "benchmarks.solvers", "expert": "benchmarks.expert",
          "offline": "benchmarks.offline", "scale": "benchmarks.scale",
          "stages": "benchmarks.stages"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks")
    parser.add_argument("suites", nargs="+", choices=sorted(SUITES))
    parser.add_argument("--quick", action="store_true", help="shorter timings (noisier)")
    parser.add_argument("--preset", default="paper",
                        help="stages: the study preset (or TOML file) whose cost is measured")
    args = parser.parse_args(argv)
    for suite in args.suites:
        options = {"preset": args.preset} if suite == "stages" else {}
        importlib.import_module(SUITES[suite]).run(quick=args.quick, **options)
    return 0


if __name__ == "__main__":
    sys.exit(main())
