"""Command line: ``python -m study {run,study,report,scenario,inspect,...}``.

Every bad input (a config value, an unknown key, a missing file, an unknown method) prints
one line ``error: ...`` naming what is wrong and exits with status 2, before anything is
written. A full disk is one ``error:`` line with status 1, Ctrl-C one ``interrupted:`` line
with status 130 (``study.world.interrupts``).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import os
import sys
import warnings
from pathlib import Path

from study.world.config import ConfigError, load_scenario, parse_override, scenario_to_toml
from study.world.interrupts import INTERRUPTED, interrupted_line, interruptible
from study.world.io import FolderInUse, os_error_line
from study.world.seeding import EPISODE_SETS


def _split(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    return tuple(part.strip() for part in text.split(",") if part.strip())


def _seeds(text: str | None) -> tuple[int, ...] | None:
    parts = _split(text)
    if parts is None:
        return None
    try:
        return tuple(int(p) for p in parts)
    except ValueError:
        raise ConfigError(f"--seeds must be comma-separated integers, got '{text}'") from None


def _writable(path: str, option: str) -> Path:
    from study.world.io import check_output_folder

    try:
        return check_output_folder(Path(path), option)
    except ValueError as err:
        raise ConfigError(str(err)) from None


def _scenario(args: argparse.Namespace):
    overrides = dict(parse_override(item) for item in args.set)
    return load_scenario(args.scenario, **overrides)


def _cmd_run(args: argparse.Namespace) -> int:
    from study.pipeline import MAX_EPISODES
    from study.world.evaluate import evaluate, mean_metrics
    from study.world.io import write_text_atomic
    from study.world.registry import get_method
    from study.world.seeding import episode_seeds

    config = _scenario(args)
    if args.out is not None:
        _writable(args.out, "--out")
    try:
        method = get_method(args.method)
    except KeyError as err:
        raise ConfigError(str(err.args[0])) from None
    config = method.evaluation_scenario(config)  # e.g. the exact allocator's rows
    try:
        method.check(config)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if not 1 <= args.episodes <= MAX_EPISODES:
        raise ConfigError(f"--episodes must be an integer from 1 to {MAX_EPISODES}, got "
                          f"{args.episodes}")
    if not 0 <= args.seed < 2**31:
        raise ConfigError(f"--seed must be an integer in 0..2^31-1, got {args.seed}")
    seeds = episode_seeds(args.seed, args.episodes, args.episode_set)
    if method.run_episodes is not None:
        episodes = method.run_episodes(config, args.seed, seeds)
    else:
        try:
            policy = method.policy(config, args.seed)
        except ValueError as err:  # a learner: it needs its trained stages
            raise ConfigError(str(err)) from None
        episodes = evaluate(config, policy, seeds, exposure=True)
    means = mean_metrics(episodes)
    print(f"{method.name} on {config.name}, {len(episodes)} {args.episode_set} episodes "
          f"(seed {args.seed}):")
    for name, value in means.items():
        print(f"  {name:18s} {value:12.4f}")
    if args.out is not None:
        out = Path(args.out)
        result = {"method": method.name, "scenario": config.name, "seed": args.seed,
                  "episode_set": args.episode_set, "mean": means, "episodes": episodes}
        write_text_atomic(out / "metrics.json", json.dumps(result, indent=2))
        write_text_atomic(out / "scenario.toml", scenario_to_toml(config))
        print(f"wrote {out / 'metrics.json'}")
    return 0


def _cmd_study(args: argparse.Namespace) -> int:
    from study.executors import ClusterError
    from study.pipeline import StudyError, load_study, run_study

    config = load_study(
        args.config or args.preset,
        name=args.name,
        scenarios=_split(args.scenarios),
        methods=_split(args.methods),
        seeds=_seeds(args.seeds),
        episodes=args.episodes,
        episode_set=args.episode_set,
    )  # checks every scenario and stage setting: a bad one fails before any work starts
    _writable(args.runs, "--runs")
    _writable(args.out, "--out")
    try:
        out_dir = run_study(config, Path(args.runs), Path(args.out), executor=args.executor,
                            workers=args.workers, address=args.address,
                            progress=not args.quiet)
    except (StudyError, ClusterError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    shown = Path(args.out) / out_dir.name  # the folder as the user gave it
    print(f"wrote {shown / 'report.md'}, {shown / 'report.html'} and {shown / 'results.csv'}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from study.pipeline import check_separate_folders, check_study_name
    from study.report import write_report
    from study.results import ResultsError
    from study.world.io import hold_folder

    try:
        check_study_name(args.name)
    except ValueError as err:
        raise ConfigError(f"--name {args.name!r}: {err}") from None
    check_separate_folders(Path(args.runs), Path(args.out), args.name)
    study_dir = Path(args.runs) / args.name
    manifest = study_dir / "manifest.json"
    with contextlib.ExitStack() as owned:
        # Not while a study changes its runs (nor writes this report). A lock is for writers:
        # read-only runs (an archive on a read-only mount) need none, no study changes them.
        if manifest.exists() and os.access(study_dir, os.W_OK):
            with contextlib.suppress(OSError):
                owned.enter_context(hold_folder(study_dir, "--runs"))
        try:
            out_dir = write_report(manifest, Path(args.out) / args.name)
        except (FileNotFoundError, ResultsError) as err:
            raise ConfigError(str(err)) from None
    print(f"wrote {out_dir / 'report.md'}")
    return 0


def _cmd_scenario(args: argparse.Namespace) -> int:
    sys.stdout.write(scenario_to_toml(_scenario(args)))
    return 0


def _cmd_inspect(args: argparse.Namespace) -> int:
    import subprocess

    from study.recording import find_recordings, rerun_command

    try:
        files = find_recordings(Path(args.path))
    except FileNotFoundError as err:
        raise ConfigError(str(err)) from None
    if args.list:
        print("\n".join(str(f) for f in files))
        return 0
    command = rerun_command()
    if command is None:
        raise ConfigError("the Rerun viewer is not installed (pip install rerun-sdk)")
    return subprocess.run([*command, *map(str, files)], check=False).returncode


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m study", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    def scenario_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--scenario", default="calm", help="preset name or path to a .toml file")
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a field, e.g. --set n_auvs=4 --set nodes.repair_time_s=10")

    run = sub.add_parser("run", help="evaluate one method on one scenario")
    scenario_args(run)
    run.add_argument("--method", default="greedy controller", help="a registered method")
    run.add_argument("--episodes", type=int, default=5)
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--episode-set", choices=EPISODE_SETS, default="validation",
                     help="which episodes: validation (the default: choose settings on these), "
                     "test (the reports' episodes: use them for nothing but a final figure) "
                     "or train")
    run.add_argument("--out", default=None, help="folder for metrics.json and scenario.toml")
    run.set_defaults(handler=_cmd_run)

    study = sub.add_parser("study", help="train, plan, evaluate every method x scenario x "
                           "seed, then write the report")
    study.add_argument("--preset", default="quick",
                       help="smoke, quick (default), hard, ladder or paper")
    study.add_argument("--config", default=None, help="a study TOML file (instead of a preset)")
    study.add_argument("--name", default=None, help="default: the preset's name")
    study.add_argument("--scenarios", default=None, help="comma-separated")
    study.add_argument("--methods", default=None, help="comma-separated")
    study.add_argument("--seeds", default=None, help="comma-separated integers")
    study.add_argument("--episodes", type=int, default=None)
    study.add_argument("--episode-set", choices=("test", "validation"), default=None,
                       help="evaluate on the test episodes (the preset's, a report's) or on "
                       "validation episodes (to compare settings; give it its own --out, it "
                       "shares the trained stages of the same --name)")
    study.add_argument("--runs", default="runs", help="where the stages work (runs/<name>/)")
    study.add_argument("--out", default="reports", help="where reports go (reports/<name>/)")
    study.add_argument("--executor", default="process", help="serial, process or ray")
    study.add_argument("--workers", type=int, default=None, help="parallel jobs (default: "
                       "the number of cores)")
    study.add_argument("--address", default=None, help="a Ray cluster's address")
    study.add_argument("--quiet", action="store_true", help="no progress line")
    study.set_defaults(handler=_cmd_study)

    report = sub.add_parser("report", help="write a study's report again from its runs")
    report.add_argument("--name", required=True, help="the study's name")
    report.add_argument("--runs", default="runs")
    report.add_argument("--out", default="reports")
    report.set_defaults(handler=_cmd_report)

    show = sub.add_parser("scenario", help="print a scenario with its overrides applied")
    scenario_args(show)
    show.set_defaults(handler=_cmd_scenario)

    inspect = sub.add_parser("inspect", help="open recordings (.rrd) in the Rerun viewer")
    inspect.add_argument("path", help="an .rrd file, or a folder: every .rrd under it")
    inspect.add_argument("--list", action="store_true", help="only print what would be opened")
    inspect.set_defaults(handler=_cmd_inspect)

    from study.reward_design.command import add_design_reward_command

    add_design_reward_command(sub)  # LLM-aided reward design (docs/reward_design.md)
    return parser


def _what_to_fix(err: OSError) -> str:
    """What must change before the same command can succeed, as the error says it."""
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return "there is room"
    if err.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        return "that folder is writable"
    return "that is fixed"


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"warning: {message}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    """Run one command; the exit status (2: bad input, 1: the work failed, 130: Ctrl-C)."""
    warnings.showwarning = _one_line_warning  # a warning on one line, like an error
    args = build_parser().parse_args(argv)
    try:
        with interruptible():
            return args.handler(args)
    except (ConfigError, FolderInUse) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # a full disk, a folder made read-only while it ran
        print(f"error: {os_error_line(err)}; finished work is kept, run the same command "
              f"again once {_what_to_fix(err)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(interrupted_line(f"python -m study {args.command}", "what finished is kept; run "
                               "the same command again to go on from there"), file=sys.stderr)
        return INTERRUPTED


if __name__ == "__main__":
    raise SystemExit(main())
