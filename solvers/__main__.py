"""``python -m solvers {top,assign} FILE [--json]``: the solvers on plain instance files.

A malformed file prints one line ``error: FILE: problem`` and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys

from solvers.assignment import SolverProblem, read_orlib_assignment, solve_assignment
from solvers.orienteering import read_top, solve_top


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m solvers")
    sub = parser.add_subparsers(dest="command", required=True)
    top = sub.add_parser("top", help="team orienteering (Chao et al. format)")
    top.add_argument("file")
    top.add_argument("--time-limit", type=float, default=10.0, help="seconds (default 10)")
    top.add_argument("--iterations", type=int, default=None,
                     help="fixed iterations per worker instead of a time limit (reproducible)")
    top.add_argument("--seed", type=int, default=0)
    top.add_argument("--workers", type=int, default=None, help="threads (default: the cores)")
    top.add_argument("--json", action="store_true")
    assign = sub.add_parser("assign", help="linear assignment (OR-Library format), minimum cost")
    assign.add_argument("file")
    assign.add_argument("--method", default="scipy",
                        choices=["scipy", "ortools", "cpsat", "cvxpy-lp", "cvxpy-milp", "greedy"])
    assign.add_argument("--time-limit", type=float, default=None)
    assign.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        if args.command == "top":
            if args.time_limit <= 0 and args.iterations is None:
                raise SolverProblem("--time-limit must be > 0")
            instance = read_top(args.file)
            result = solve_top(instance, time_limit_s=args.time_limit, seed=args.seed,
                               iterations=args.iterations, workers=args.workers)
            payload = result.as_dict()
        else:
            cost = read_orlib_assignment(args.file)
            result = solve_assignment(cost, method=args.method, maximize=False,
                                      time_limit_s=args.time_limit)
            payload = {"cost": result.value, "assignment": result.columns.tolist(),
                       "status": result.status, "method": result.method,
                       "seconds": round(result.seconds, 4)}
            if not result.ok:
                print(f"error: {args.file}: {result.status} {result.message}", file=sys.stderr)
                return 1
    except SolverProblem as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(payload))
    else:
        for key, value in payload.items():
            print(f"{key}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
