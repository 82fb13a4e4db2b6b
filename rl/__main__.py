"""``python -m rl {train-expert,collect}``: the MAISAC expert and its offline dataset.

    python -m rl train-expert --scenario turbulent --steps N --seed S --out DIR [--resume]
    python -m rl collect --expert DIR --episodes E --mixture expert --out FILE [--minari-id ID]

Bad input (a config value, a missing expert, a broken dataset) prints one line ``error: ...``
and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from study.config import ConfigError, parse_override


def _train_expert(args: argparse.Namespace) -> int:
    from rl.config import load_expert_config
    from rl.maisac import MAISACTrainer

    out = Path(args.out)
    if args.resume and not (out / "config.json").exists():
        raise ConfigError(f"{out}: no run to resume (no config.json)")
    sac = {key: value for key, value in {
        "learning_starts": args.learning_starts, "batch_size": args.batch_size,
        "buffer_size": args.buffer_size, "gradient_steps": args.gradient_steps,
        "hidden": _hidden(args.hidden), "learning_rate": args.learning_rate,
    }.items() if value is not None}
    fields = {"scenario": args.scenario, "steps": args.steps, "seed": args.seed,
              "n_worlds": args.worlds, "checkpoint_every": args.checkpoint_every,
              "eval_episodes": args.eval_episodes,
              "overrides": dict(parse_override(item) for item in args.set), "sac": sac}
    config = load_expert_config("train-expert", **{k: v for k, v in fields.items()
                                                     if v is not None})
    if not args.resume and (out / "checkpoints" / "latest").exists():
        raise ConfigError(f"{out}: holds a run already; pass --resume to continue it or "
                          "choose another --out")
    if args.resume:  # the run's own config, with --steps if given
        expert = MAISACTrainer.resume(out, args.steps).train(progress=not args.quiet)
    else:
        expert = MAISACTrainer(config, out).train(progress=not args.quiet)
    evaluation = json.loads((out / "evaluation.json").read_text(encoding="utf-8"))
    print(json.dumps({"expert": str(expert), "evaluation_mean": evaluation["mean"]}, indent=2))
    return 0


def _collect(args: argparse.Namespace) -> int:
    from rl.dataset import MIXTURES, DatasetError, collect, export_minari, save_dataset

    if args.mixture not in MIXTURES:
        raise ConfigError(f"--mixture '{args.mixture}' is not one of {', '.join(MIXTURES)}")
    if args.episodes < 1:
        raise ConfigError("--episodes must be >= 1")
    try:
        dataset = collect(Path(args.expert), args.episodes, args.mixture, seed=args.seed)
    except DatasetError as err:
        raise ConfigError(str(err)) from None
    path = save_dataset(dataset, Path(args.out))
    summary = {"dataset": str(path), "episodes": dataset.n_episodes,
               "mixture": args.mixture, "reference_returns": dataset.metadata["reference_returns"]}
    if args.minari_id:
        summary["minari"] = export_minari(dataset, args.minari_id)
    print(json.dumps(summary, indent=2))
    return 0


def _hidden(text: str | None) -> tuple[int, ...] | None:
    if text is None:
        return None
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise ConfigError(f"--hidden must be comma-separated integers, got '{text}'") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rl")
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train-expert", help="train the MAISAC expert (SB3 SAC per AUV)")
    train.add_argument("--scenario", default="turbulent", help="preset name or TOML file")
    train.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="scenario override, e.g. max_steps=200 (repeatable)")
    train.add_argument("--steps", type=int, default=None, help="joint transitions in all")
    train.add_argument("--seed", type=int, default=None)
    train.add_argument("--out", required=True)
    train.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    train.add_argument("--worlds", type=int, default=None, help="worlds stepped side by side")
    train.add_argument("--checkpoint-every", type=int, default=None)
    train.add_argument("--eval-episodes", type=int, default=None)
    train.add_argument("--learning-starts", type=int, default=None)
    train.add_argument("--batch-size", type=int, default=None)
    train.add_argument("--buffer-size", type=int, default=None)
    train.add_argument("--gradient-steps", type=int, default=None)
    train.add_argument("--hidden", default=None, help="hidden sizes, e.g. 256,256")
    train.add_argument("--learning-rate", type=float, default=None)
    train.add_argument("--quiet", action="store_true", help="no progress line")
    coll = sub.add_parser("collect", help="roll the expert out into an offline dataset")
    coll.add_argument("--expert", required=True, help="a train-expert --out folder")
    coll.add_argument("--episodes", type=int, required=True)
    coll.add_argument("--mixture", default="expert")
    coll.add_argument("--seed", type=int, default=0)
    coll.add_argument("--out", required=True, help="dataset file (.npz)")
    coll.add_argument("--minari-id", default=None,
                      help="also write Minari datasets ID-agent{j}-v0 under MINARI_DATASETS_PATH")
    args = parser.parse_args(argv)
    try:
        if args.command == "train-expert":
            return _train_expert(args)
        return _collect(args)
    except (ConfigError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
