"""``python -m rl {train-expert,collect,train-offline}``: the expert, its data, the learners.

    python -m rl train-expert --scenario turbulent --steps N --seed S --out DIR [--resume]
    python -m rl collect --expert DIR --episodes E --mixture expert --out FILE [--minari-id ID]
    python -m rl train-offline --algo maicql|bc (--dataset FILE [--scenario S] |
        --minari-dataset ID [--eval-env ENV]) --steps N --seed S --out DIR [--resume]
    python -m rl gym-expert --env Pendulum-v1 --steps N --episodes E --minari-id ID --out DIR
    python -m rl train-gail --dataset FILE --scenario S --steps N --seed S --out DIR [--resume]

Bad input (a config value, a missing expert, a broken dataset) prints one line ``error: ...``
and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import math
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
        "gamma": args.gamma,
    }.items() if value is not None}
    fields = {"scenario": args.scenario, "steps": args.steps, "seed": args.seed,
              "n_worlds": args.worlds, "checkpoint_every": args.checkpoint_every,
              "eval_episodes": args.eval_episodes, "warmup": args.warmup,
              "reward_scale": args.reward_scale, "approach_shaping": args.approach_shaping,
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


def _train_offline(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from rl.offline import ALGOS, OfflineConfig, OfflineDataError, build

    out = Path(args.out)
    if args.resume:
        saved = out / "config.json"
        if not saved.exists():
            raise ConfigError(f"{out}: no run to resume (no config.json)")
        data = json.loads(saved.read_text(encoding="utf-8"))
        source = data.pop("source")
        config = OfflineConfig(**{**data, "hidden": tuple(data["hidden"]), "source": {}})
        if args.steps is not None:
            config = OfflineConfig(**{**asdict(config), "steps": args.steps})
        # The exact world the run evaluated in (runs from before it was recorded: its name).
        recorded = source.get("scenario_config")
        where = {"dataset": source.get("dataset"), "minari_dataset": source.get("minari_dataset"),
                 "eval_env": source.get("eval_env"),
                 "scenario": None if recorded is not None else source.get("scenario"),
                 "scenario_config": recorded}
    else:
        if args.algo not in ALGOS:
            raise ConfigError(f"--algo '{args.algo}' is not one of {', '.join(ALGOS)}")
        if args.precision not in ("fp32", "bf16"):
            raise ConfigError(f"--precision must be fp32 or bf16, got '{args.precision}'")
        for name in ("steps", "batch_size", "n_action_samples", "eval_episodes",
                     "checkpoint_every"):
            value = getattr(args, name)
            if value is not None and value < 1:
                raise ConfigError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
        if args.eval_every is not None and args.eval_every < 0:
            raise ConfigError(f"--eval-every must be >= 0, got {args.eval_every}")
        if (out / "checkpoint.pt").exists():
            raise ConfigError(f"{out}: holds a run already; pass --resume or another --out")
        for flag, value, zero_allowed in (("reward-scale", args.offline_reward_scale, False),
                                          ("cql-weight", args.cql_weight, True),
                                          ("actor-lr", args.actor_lr, False),
                                          ("bc-weight", args.bc_weight, True)):
            if value is not None and not (math.isfinite(value) and (
                    value >= 0 if zero_allowed else value > 0)):
                raise ConfigError(f"--{flag} must be a finite number "
                                  f"{'>=' if zero_allowed else '>'} 0, got {value}")
        if args.cql_target_gap is not None and not math.isfinite(args.cql_target_gap):
            raise ConfigError(f"--cql-target-gap must be a finite number, "
                              f"got {args.cql_target_gap}")
        if args.expectile is not None and not 0.0 < args.expectile < 1.0:  # also refuses nan
            raise ConfigError(f"--expectile must be a number in (0, 1), got {args.expectile}")
        if args.temperature is not None and not (math.isfinite(args.temperature)
                                                 and args.temperature >= 0):
            raise ConfigError(f"--temperature must be a finite number >= 0, "
                              f"got {args.temperature}")
        fields = {"algo": args.algo, "steps": args.steps, "seed": args.seed,
                  "reward_scale": args.offline_reward_scale, "cql_weight": args.cql_weight,
                  "actor_lr": args.actor_lr, "cql_target_gap": args.cql_target_gap,
                  "bc_weight": args.bc_weight, "expectile": args.expectile,
                  "temperature": args.temperature,
                  "batch_size": args.batch_size, "hidden": _hidden(args.hidden),
                  "n_action_samples": args.n_action_samples, "precision": args.precision,
                  "eval_every": args.eval_every, "eval_episodes": args.eval_episodes,
                  "checkpoint_every": args.checkpoint_every}
        config = OfflineConfig(**{k: v for k, v in fields.items() if v is not None})
        where = {"dataset": args.dataset, "minari_dataset": args.minari_dataset,
                 "eval_env": args.eval_env, "scenario": args.scenario}
    try:
        trainer = build(config, out, **where)
    except OfflineDataError as err:
        raise ConfigError(str(err)) from None
    if args.resume:
        trainer.load_checkpoint()
    metrics = trainer.train(progress=not args.quiet)
    print(json.dumps({"final_return": metrics["final_return"], "final": metrics["final"],
                      "out": str(out)}, indent=2))
    return 0


def _gym_expert(args: argparse.Namespace) -> int:
    from rl.gym_expert import make_gym_expert

    if args.steps < 1 or args.episodes < 1:
        raise ConfigError("--steps and --episodes must be >= 1")
    if not 0.0 <= args.action_noise <= 10.0:  # also refuses nan
        raise ConfigError(f"--action-noise must be in [0, 10], got {args.action_noise}")
    summary = make_gym_expert(args.env, args.steps, args.episodes, args.minari_id,
                              Path(args.out), seed=args.seed, action_noise=args.action_noise)
    print(json.dumps(summary, indent=2))
    return 0


def _train_gail(args: argparse.Namespace) -> int:
    from rl.config import load_expert_config
    from rl.dataset import DatasetError
    from rl.gail import GAILConfig, GAILTrainer

    out = Path(args.out)
    try:
        if args.resume:
            if not (out / "gail.json").exists():
                raise ConfigError(f"{out}: no GAIL run to resume (no gail.json)")
            trainer = GAILTrainer.resume(out, args.steps)
        else:
            if args.dataset is None:
                raise ConfigError("--dataset FILE is required (the expert demonstrations)")
            if (out / "checkpoints" / "latest").exists():
                raise ConfigError(f"{out}: holds a run already; pass --resume or another --out")
            fields = {"scenario": args.scenario, "steps": args.steps, "seed": args.seed,
                      "n_worlds": args.worlds, "eval_episodes": args.eval_episodes,
                      "checkpoint_every": args.checkpoint_every,
                      "overrides": dict(parse_override(item) for item in args.set)}
            config = load_expert_config("train-gail", **{k: v for k, v in fields.items()
                                                          if v is not None})
            trainer = GAILTrainer(config, out, GAILConfig(dataset=args.dataset))
    except (DatasetError, ValueError) as err:
        if isinstance(err, ConfigError):
            raise
        raise ConfigError(str(err)) from None
    expert = trainer.train(progress=not args.quiet)
    evaluation = json.loads((out / "evaluation.json").read_text(encoding="utf-8"))
    print(json.dumps({"generator": str(expert), "evaluation_mean": evaluation["mean"]},
                     indent=2))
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
    train.add_argument("--reward-scale", type=float, default=None,
                       help="multiply rewards by this in the replay buffers (default 1)")
    train.add_argument("--warmup", default=None,
                       help="random (default) or greedy: the scripted controller plus noise "
                            "fills the buffers before learning starts")
    train.add_argument("--batch-size", type=int, default=None)
    train.add_argument("--buffer-size", type=int, default=None)
    train.add_argument("--gradient-steps", type=int, default=None)
    train.add_argument("--hidden", default=None, help="hidden sizes, e.g. 256,256")
    train.add_argument("--learning-rate", type=float, default=None)
    train.add_argument("--gamma", type=float, default=None, help="SAC discount (default 0.99)")
    train.add_argument("--approach-shaping", type=float, default=None, metavar="W",
                       help="potential-based shaping, Φ = −W × distance to target (m)")
    train.add_argument("--quiet", action="store_true", help="no progress line")
    coll = sub.add_parser("collect", help="roll the expert out into an offline dataset")
    coll.add_argument("--expert", required=True, help="a train-expert --out folder")
    coll.add_argument("--episodes", type=int, required=True)
    coll.add_argument("--mixture", default="expert")
    coll.add_argument("--seed", type=int, default=0)
    coll.add_argument("--out", required=True, help="dataset file (.npz)")
    coll.add_argument("--minari-id", default=None,
                      help="also write Minari datasets ID-agent{j}-v0 under MINARI_DATASETS_PATH")
    off = sub.add_parser("train-offline", help="train MAICQL, BC or IQL from a dataset")
    off.add_argument("--algo", default="maicql", help="maicql, bc or iql")
    off.add_argument("--dataset", default=None, help="a project dataset file (rl collect)")
    off.add_argument("--scenario", default=None,
                     help="evaluation scenario for --dataset (default: the dataset's own)")
    off.add_argument("--minari-dataset", default=None, help="a Minari dataset id (Box spaces)")
    off.add_argument("--eval-env", default=None,
                     help="Gymnasium id to evaluate in (default: the Minari dataset's own)")
    off.add_argument("--steps", type=int, default=None, help="gradient steps (default 20000)")
    off.add_argument("--seed", type=int, default=None)
    off.add_argument("--out", required=True)
    off.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    off.add_argument("--hidden", default=None, help="hidden sizes (default 256,256)")
    off.add_argument("--batch-size", type=int, default=None, help="default 256")
    off.add_argument("--n-action-samples", type=int, default=None, help="CQL samples (10)")
    off.add_argument("--precision", default="fp32", help="fp32 or bf16 (CPU autocast)")
    off.add_argument("--eval-every", type=int, default=None,
                     help="gradient steps between evaluations (0, the default: only at the end)")
    off.add_argument("--eval-episodes", type=int, default=None, help="default 10")
    off.add_argument("--checkpoint-every", type=int, default=None, help="default 5000")
    off.add_argument("--reward-scale", dest="offline_reward_scale", type=float, default=None,
                     help="rewards × this for the learner (default 1; evaluations unscaled)")
    off.add_argument("--cql-weight", type=float, default=None,
                     help="MAICQL's conservative weight α of Eqs. 20-21 (default 5)")
    off.add_argument("--actor-lr", type=float, default=None,
                     help="MAICQL's policy learning rate (default 1e-4)")
    off.add_argument("--cql-target-gap", type=float, default=None, metavar="TAU",
                     help="MAICQL's Lagrangian variant: tune the penalty's scale so that the "
                          "conservative gap approaches TAU (default: a fixed weight)")
    off.add_argument("--bc-weight", type=float, default=None, metavar="W",
                     help="MAICQL: the cloning term W·mean|Q|·‖π(s) − a‖² in the policy loss "
                          "(TD3+BC's form; default 0.4; 0: the paper's Eq. 24 alone)")
    off.add_argument("--expectile", type=float, default=None, metavar="TAU",
                     help="IQL: the expectile of its value loss, in (0, 1) (default 0.7)")
    off.add_argument("--temperature", type=float, default=None, metavar="BETA",
                     help="IQL: the inverse temperature of its advantage weights exp(BETA·A) "
                          "(default 3; 0: behaviour cloning)")
    off.add_argument("--quiet", action="store_true", help="no progress line")
    gx = sub.add_parser("gym-expert", help="SB3 SAC expert on a Gymnasium task → Minari data")
    gx.add_argument("--env", default="Pendulum-v1")
    gx.add_argument("--steps", type=int, default=20_000, help="SAC training steps")
    gx.add_argument("--episodes", type=int, default=50, help="expert episodes in the dataset")
    gx.add_argument("--minari-id", required=True, help="e.g. pendulum/sac-expert-v0")
    gx.add_argument("--seed", type=int, default=0)
    gx.add_argument("--action-noise", type=float, default=0.0, metavar="SIGMA",
                    help="noisy data: deterministic expert + Gaussian noise, SIGMA × the action "
                         "half-range (0: the expert's sampled actions)")
    gx.add_argument("--out", required=True, help="folder for the expert model and summary")
    gail = sub.add_parser("train-gail", help="GAIL: discriminators + SAC generators")
    gail.add_argument("--dataset", default=None, help="expert dataset file (rl collect)")
    gail.add_argument("--scenario", default=None, help="default turbulent")
    gail.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    gail.add_argument("--steps", type=int, default=None)
    gail.add_argument("--seed", type=int, default=None)
    gail.add_argument("--worlds", type=int, default=None)
    gail.add_argument("--eval-episodes", type=int, default=None)
    gail.add_argument("--checkpoint-every", type=int, default=None)
    gail.add_argument("--out", required=True)
    gail.add_argument("--resume", action="store_true")
    gail.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    try:
        if args.command == "train-expert":
            return _train_expert(args)
        if args.command == "train-offline":
            return _train_offline(args)
        if args.command == "gym-expert":
            return _gym_expert(args)
        if args.command == "train-gail":
            return _train_gail(args)
        return _collect(args)
    except (ConfigError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
