"""``python -m solvers {top,assign} FILE [--json]``: the solvers on plain instance files.

Bad input (an option out of range, a file that is missing, unreadable, malformed or declares
more than the machine can hold) prints one line ``error: ...`` on stderr, writes nothing and
exits with status 2, before any solving starts. A solver that fails on a valid instance prints
one line ``error: FILE: ...`` and exits with status 1.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from typing import NoReturn

from solvers.assignment import METHODS, SolverProblem, read_orlib_assignment, solve_assignment
from solvers.inputs import file_label, shown
from solvers.orienteering import MAX_SEED, read_top, solve_top

MAX_TIME_LIMIT_S = 7 * 24 * 3600  # a week; OR-Tools refuses durations far beyond it
MAX_ITERATIONS = 10**9  # per worker: hours to days on the published instances; numba needs int64
MAX_WORKERS = 64  # threads, each with its own copy of the route tables


class _Parser(argparse.ArgumentParser):
    """argparse with the one-line error of the README instead of the usage text."""

    def error(self, message: str) -> NoReturn:
        print(f"error: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(2)


class _Unsolved(Exception):
    """A valid instance that the solver did not solve (a time limit, a solver failure)."""


def _seconds(text: str) -> float:
    """A time limit: a finite number of seconds in (0, MAX_TIME_LIMIT_S]."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value <= MAX_TIME_LIMIT_S:  # false for nan too
        raise argparse.ArgumentTypeError(
            f"expected seconds > 0 and <= {MAX_TIME_LIMIT_S}, got {shown(text)}")
    return value


def _integer_from(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: an integer in [low, high]."""

    def integer(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or not low <= value <= high:
            raise argparse.ArgumentTypeError(
                f"expected an integer from {low} to {high}, got {shown(text)}")
        return value

    return integer


def _file_name(text: str) -> str:
    if not text:
        raise argparse.ArgumentTypeError("expected a file name, got ''")
    return text


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m solvers")
    sub = parser.add_subparsers(dest="command", required=True)
    top = sub.add_parser("top", help="team orienteering (Chao et al. format)")
    top.add_argument("file", type=_file_name)
    top.add_argument("--time-limit", type=_seconds, default=10.0,
                     help="seconds (default 10; unused with --iterations)")
    top.add_argument("--iterations", type=_integer_from(1, MAX_ITERATIONS), default=None,
                     help="fixed iterations per worker instead of a time limit (reproducible)")
    top.add_argument("--seed", type=_integer_from(0, MAX_SEED), default=0)
    top.add_argument("--workers", type=_integer_from(1, MAX_WORKERS), default=None,
                     help="threads (default: the cores, at most 4)")
    top.add_argument("--json", action="store_true")
    assign = sub.add_parser("assign", help="linear assignment (OR-Library format), minimum cost")
    assign.add_argument("file", type=_file_name)
    assign.add_argument("--method", default="scipy", choices=METHODS)
    assign.add_argument("--time-limit", type=_seconds, default=None,
                        help="seconds (cpsat and the cvxpy methods; the others ignore it)")
    assign.add_argument("--json", action="store_true")
    return parser


def _solve(args: argparse.Namespace) -> dict:
    """Read the instance (bad input raises SolverProblem before any solving) and solve it; a
    solver that fails raises _Unsolved."""
    if args.command == "top":
        instance = read_top(args.file)
        result = solve_top(instance, time_limit_s=args.time_limit, seed=args.seed,
                           iterations=args.iterations, workers=args.workers)
        return result.as_dict()
    cost = read_orlib_assignment(args.file)
    result = solve_assignment(cost, method=args.method, maximize=False,
                              time_limit_s=args.time_limit)
    if not result.ok:
        detail = f": {result.message}" if result.message else ""
        raise _Unsolved(f"{file_label(args.file)}: {args.method} ended with status "
                        f"{result.status}{detail}")
    return {"cost": result.value, "assignment": result.columns.tolist(), "status": result.status,
            "method": result.method, "seconds": round(result.seconds, 4)}


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        payload = _solve(args)
    except SolverProblem as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except _Unsolved as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(payload))
    else:
        for key, value in payload.items():
            print(f"{key}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
