"""``python -m rl {train-expert,collect,train-offline,gym-expert,train-gail}``: the expert, its
data, the learners.

    python -m rl train-expert --scenario turbulent --steps N --seed S --out DIR [--resume]
    python -m rl collect --expert DIR --episodes E --mixture expert --out FILE [--minari-id ID]
    python -m rl train-offline --algo maicql|bc|iql (--dataset FILE [--scenario S] |
        --minari-dataset ID [--eval-env ENV]) --steps N --seed S --out DIR [--resume]
    python -m rl gym-expert --env Pendulum-v1 --steps N --episodes E --minari-id ID --out DIR
    python -m rl train-gail --dataset FILE --scenario S --steps N --seed S --out DIR [--resume]

Bad input (an option out of range, an output that cannot be written or holds something else,
a missing expert, a broken dataset, a run to resume whose files are damaged, a Minari id that is
malformed or taken) prints one line ``error: ...`` on stderr and exits with status 2 before
anything is written: every option, input and output location is checked first.

``collect --minari-id`` is all or nothing: the ids are checked before collecting; at the end
the Minari datasets are written, then the ``.npz``; if either fails, whatever of them was
written is removed (an existing ``--out`` dataset is replaced only by a whole new one) and the
command prints one ``error:`` line and exits with status 1.

A training command owns its ``--out`` while it runs (a second one there is refused, status 2,
naming the first); a full disk prints one ``error:`` line (status 1); Ctrl-C prints one
``interrupted:`` line (status 130) and ``--resume`` goes on from the last checkpoint.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pickletools
import re
import sys
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from pydantic import Field

from rl.checkpoints import CHECKPOINTS
from rl.cli_options import add_options, given
from rl.config import MAX_SEED, ExpertConfig, Integer, Number, SACConfig, read_json_object
from rl.device import Device, device_field, resolve_device
from study.world.config import ConfigError, StrictModel, parse_override
from study.world.interrupts import INTERRUPTED, exit_process, interrupted_line, interruptible

if TYPE_CHECKING:
    from rl.offline import OfflineConfig

COMMANDS = ("train-expert", "collect", "train-offline", "gym-expert", "train-gail")
MAX_EPISODES = 100_000  # collect and gym-expert hold every episode in memory

# The options that are a model's fields (rl.cli_options): an ExpertConfig's and its
# SACConfig's (train-expert and train-gail), an OfflineConfig's (train-offline, all of them).
EXPERT_OPTIONS = ("scenario", "steps", "seed", "n_worlds", "checkpoint_every", "eval_episodes",
                  "warmup", "warmup_cruise_mps", "time_limit", "device")
SHAPING_OPTIONS = ("reward_scale", "approach_shaping")  # train-expert's alone
SAC_OPTIONS = ("learning_starts", "batch_size", "buffer_size", "gradient_steps", "hidden",
               "learning_rate", "gamma")
# GAILConfig's fields that train-gail takes as options (its hidden, learning rate and batch
# size would clash with the generators' SAC options of the same names).
DISCRIMINATOR_OPTIONS = ("update_every", "gradient_penalty")
RUN_RECORD = ("source",)  # an OfflineConfig's field that is no option


class CollectOptions(StrictModel):
    episodes: Integer = Field(ge=1, le=MAX_EPISODES, description="episodes to roll out")
    seed: Integer = Field(0, ge=0, le=MAX_SEED, description="the random seed of the episodes")


class GymExpertOptions(StrictModel):
    steps: Integer = Field(20_000, ge=1, description="SAC training steps")
    episodes: Integer = Field(50, ge=1, le=MAX_EPISODES, description="expert episodes in the "
                              "dataset")
    seed: Integer = Field(0, ge=0, le=MAX_SEED, description="the random seed of training and "
                          "episodes")
    action_noise: Number = Field(0.0, ge=0, le=10, description="noisy data: the deterministic "
                                 "expert plus Gaussian noise, this × the action half-range (0: "
                                 "the expert's sampled actions)")
    device: Device = device_field()


class _Failed(Exception):
    """Valid input, but the work failed (status 1, one line)."""


class _Parser(argparse.ArgumentParser):
    """argparse whose errors are the one line of the README, not the usage text."""

    def error(self, message: str) -> NoReturn:
        # The option types below say "must be ...": "argument --seed: must be" → "--seed must be".
        raise ConfigError(re.sub(r"^argument (\S+): (?=must )", r"\1 ", message))


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return f"{type(err).__name__}: {text.splitlines()[0]}" if text else type(err).__name__


# ------------------------------------------------------------------------------ outputs


def _writable(path: Path, option: str) -> Path:
    from study.world.io import check_output_folder

    try:
        return check_output_folder(path, option)
    except ValueError as err:
        raise ConfigError(str(err)) from None


def _run_kind(folder: Path) -> str | None:
    """Which command's run ``folder`` holds (a name of ``COMMANDS``), 'other' for files of
    something else, None for a folder that is missing or empty (hidden files aside)."""
    if not folder.is_dir() or all(p.name.startswith(".") for p in folder.iterdir()):
        return None
    if (folder / "gail.json").exists():
        return "train-gail"
    if any((folder / name).exists() for name in ("checkpoint.pt", "learner.pt", "metrics.json")):
        return "train-offline"
    if CHECKPOINTS.folder(folder).is_dir() or (folder / "expert").is_dir():
        return "train-expert"
    if (folder / "expert.zip").exists():
        return "gym-expert"
    try:  # killed before its first checkpoint: the config alone tells
        config = json.loads((folder / "config.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return "other"
    if isinstance(config, dict) and "algo" in config:
        return "train-offline"
    return "train-expert" if isinstance(config, dict) and "sac" in config else "other"


@contextlib.contextmanager
def _owned_out(text: str, command: str) -> Iterator[Path]:
    """``--out`` of ``command``: a folder that can be written and is new, empty or one of
    ``command``'s own runs (never another command's run, nor a folder of other files), owned
    by this process for the block (``study.world.io.hold_folder``): a second command on the
    same folder is refused in one line naming the first, so no run is trained twice at once.
    Checked under the lock, so that what it found still holds while the command runs."""
    from study.world.io import FolderInUse, hold_folder

    if not text.strip():
        raise ConfigError("--out must name a folder, got ''")
    out = _writable(Path(text), "--out")
    try:
        with hold_folder(out, "--out"):
            kind = _run_kind(out)
            if kind is not None and kind != command:
                what = "files of something else" if kind == "other" else f"a {kind} run"
                raise ConfigError(f"--out {out}: holds {what}, not a {command} run; choose "
                                  "another --out")
            yield out
    except FolderInUse as err:
        raise ConfigError(str(err)) from None


def _out_file(text: str) -> Path:
    """``collect --out``: a dataset file to write; an existing file only if it is a dataset."""
    from rl.dataset import DatasetError, read_metadata

    path = Path(text)
    if not text.strip() or path.is_dir():
        raise ConfigError(f"--out {path}: is a folder; give the dataset file to write (.npz)")
    _writable(path.parent, "--out")
    if path.exists():
        try:
            read_metadata(path)
        except DatasetError:
            raise ConfigError(f"--out {path}: exists and is not a dataset; choose another file "
                              "(only a dataset is ever replaced)") from None
    return path


# ------------------------------------------------------------------------------ resumed runs


def _check_whole(path: Path) -> None:
    """``path`` read to its end as what its suffix says (a zip archive — SB3 models, torch and
    NumPy files — or a pickle); ``ConfigError`` if it is missing, truncated or corrupted."""
    if not path.is_file():
        raise ConfigError(f"{path}: missing")
    try:
        if path.suffix == ".pkl":
            with path.open("rb") as handle:
                for _ in pickletools.genops(handle):
                    pass
        else:
            # A zip ends with its end-of-archive record (SB3, torch and NumPy write no
            # comment): a truncated file may still open, on a stored inner archive's record.
            with path.open("rb") as handle:
                size = handle.seek(0, 2)
                handle.seek(max(size - 22, 0))
                if handle.read(4) != b"PK\x05\x06":
                    raise ValueError("its end-of-archive record is missing")
            with zipfile.ZipFile(path) as archive:
                broken = archive.testzip()
            if broken is not None:
                raise ValueError(f"member {broken} fails its checksum")
    except (zipfile.BadZipFile, ValueError, EOFError, OSError) as err:
        raise ConfigError(f"{path}: truncated or corrupted ({_first_line(err)})") from None


def _check_steps(steps: int | None, done: int, where: Path) -> None:
    """``--steps`` of a resumed run: not below the steps it has done (its config.json would
    then say fewer steps than its checkpoint and its expert hold)."""
    if steps is not None and steps < done:
        raise ConfigError(f"--steps {steps} is below the {done} steps {where} has done "
                          f"already; give --steps {done} or more (or leave it out)")


def _pointed_checkpoint(out: Path) -> Path | None:
    """The checkpoint folder ``checkpoints/latest`` names, None without the pointer;
    ``ConfigError`` if it names no checkpoint folder."""
    pointer = CHECKPOINTS.pointer(out)
    if not pointer.exists():
        return None
    try:
        name = pointer.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError):
        name = ""
    folder = CHECKPOINTS.folder(out) / name
    if not CHECKPOINTS.is_step_name(name) or not folder.is_dir():
        raise ConfigError(f"{pointer}: names {name!r}, which is not a checkpoint folder")
    return folder


def _checked_steps_done(folder: Path) -> int:
    """The steps a checkpoint's trainer.json says were done, its keys checked."""
    path = folder / CHECKPOINTS.trainer_state
    state = read_json_object(path, "a MAISAC checkpoint's trainer state")
    missing = [key for key in CHECKPOINTS.trainer_keys if key not in state]
    if missing:
        raise ConfigError(f"{path}: no '{missing[0]}' (not a MAISAC checkpoint's trainer state)")
    done = state["steps_done"]
    if not isinstance(done, int) or isinstance(done, bool) or done < 0:
        raise ConfigError(f"{path}: steps_done must be an integer >= 0, got {done!r}")
    return done


def _check_checkpoint(out: Path, config: ExpertConfig, gail: bool = False,
                      steps: int | None = None) -> None:
    """The checkpoint ``MAISACTrainer.resume`` would load, checked before it is built (its
    constructor starts the TensorBoard logs): every file there, whole, and of this run's size.
    No ``checkpoints/latest``: killed before its first checkpoint, the run starts again."""
    import numpy as np

    from study.world.config import load_scenario
    from study.world.core import NodeRepairCore

    folder = _pointed_checkpoint(out)
    if folder is None:
        return
    scenario = load_scenario(config.scenario, **config.overrides)
    for file in CHECKPOINTS.resumable_files(scenario.n_auvs, gail):
        _check_whole(folder / file)
    _check_steps(steps, _checked_steps_done(folder), out)
    expected = (config.n_worlds, scenario.n_auvs, NodeRepairCore(scenario, 1).layout.size)
    worlds_path = folder / CHECKPOINTS.worlds
    with np.load(worlds_path) as worlds:
        found = worlds["observations"].shape if "observations" in worlds.files else None
    if found != expected:
        raise ConfigError(f"{worlds_path}: observations of shape {found}, the run's "
                          f"config.json says {expected} (worlds, AUVs, observation size)")


def _check_resumable(out: Path, steps: int | None) -> None:
    """A MAISAC or GAIL run's config.json and last checkpoint, checked before it resumes."""
    from rl.config import load_expert_config

    path = out / "config.json"
    config = load_expert_config(str(path), **read_json_object(path, "the run's config.json"))
    _check_checkpoint(out, config, gail=(out / "gail.json").exists(), steps=steps)


RECORDED_SOURCE_KEYS = ("dataset", "minari_dataset", "eval_env", "scenario", "scenario_config",
                        "dataset_checksum", "reward_scale", "reward_scale_from", "max_abs_reward")
# What a recorded source key holds when it is not null, in types and in words (every other
# key: a string).
NUMBER = ((int, float), "a number")
RECORDED_SOURCE_TYPES = {"scenario_config": ((dict,), "an object"), "reward_scale": NUMBER,
                         "max_abs_reward": NUMBER}


def _resumed_offline(out: Path, steps: int | None) -> tuple[OfflineConfig, dict[str, Any]]:
    """A train-offline run's config.json, checked: its settings and where it trained and
    evaluated (the arguments of ``rl.offline.build``)."""
    from rl.offline import check_offline_settings

    path = out / "config.json"
    data = read_json_object(path, "a train-offline run's config.json")
    source = data.pop("source", None)
    config = check_offline_settings(data, str(path))
    if steps is not None:
        config = config.replace(steps=steps)
    if not isinstance(source, dict) or set(source) - set(RECORDED_SOURCE_KEYS):
        raise ConfigError(f"{path}: source must be an object with keys among "
                          f"{', '.join(RECORDED_SOURCE_KEYS)}, got {source!r}")
    for key in RECORDED_SOURCE_KEYS:
        wanted, words = RECORDED_SOURCE_TYPES.get(key, ((str,), "a string"))
        value = source.get(key)
        if value is not None and (not isinstance(value, wanted) or isinstance(value, bool)):
            raise ConfigError(f"{path}: source.{key} must be {words} or null")
    if (source.get("dataset") is None) == (source.get("minari_dataset") is None):
        raise ConfigError(f"{path}: source must name one dataset (dataset or minari_dataset)")
    recorded = source.get("scenario_config")  # runs from before it was recorded: its name
    where = {"dataset": source.get("dataset"), "minari_dataset": source.get("minari_dataset"),
             "eval_env": source.get("eval_env"),
             "scenario": None if recorded is not None else source.get("scenario"),
             "scenario_config": recorded}
    return config, where


# ------------------------------------------------------------------------------ commands


def _expert_config_from_options(args: argparse.Namespace, command: str,
                                extra: tuple[str, ...] = ()) -> ExpertConfig:
    """The run's settings from the options (train-expert and train-gail; ``extra``: more of
    ExpertConfig's fields), checked, and its scenario loaded once to check it too."""
    from rl.config import load_expert_config
    from study.world.config import load_scenario

    config = load_expert_config(command, **given(args, (*EXPERT_OPTIONS, *extra)),
                                overrides=dict(parse_override(item) for item in args.set),
                                sac=given(args, SAC_OPTIONS))
    load_scenario(config.scenario, **config.overrides)
    resolve_device(config.device, "--device")  # a GPU this machine lacks: refused now
    return config


def _train_expert(args: argparse.Namespace) -> int:
    from rl.maisac import MAISACTrainer

    with _owned_out(args.out, "train-expert") as out:
        config = _expert_config_from_options(args, "train-expert", SHAPING_OPTIONS)
        if args.resume:  # the run's own config, with --steps if given
            if not (out / "config.json").exists():
                raise ConfigError(f"{out}: no run to resume (no config.json)")
            _check_resumable(out, args.steps)
            expert = MAISACTrainer.resume(out, args.steps, args.device).train(
                progress=not args.quiet)
        else:
            if CHECKPOINTS.has_checkpoint(out):
                raise ConfigError(f"{out}: holds a run already; pass --resume to continue it or "
                                  "choose another --out")
            expert = MAISACTrainer(config, out).train(progress=not args.quiet)
        evaluation = json.loads((out / "evaluation.json").read_text(encoding="utf-8"))
        print(json.dumps({"expert": str(expert), "evaluation_mean": evaluation["mean"]}, indent=2))
        return 0


def _train_gail(args: argparse.Namespace) -> int:
    from rl.dataset import DatasetError
    from rl.gail import GAILConfig, GAILTrainer, read_gail_config

    with _owned_out(args.out, "train-gail") as out:
        config = _expert_config_from_options(args, "train-gail")
        try:
            if args.resume:
                if not (out / "gail.json").exists():
                    raise ConfigError(f"{out}: no GAIL run to resume (no gail.json)")
                read_gail_config(out / "gail.json")
                _check_resumable(out, args.steps)
                trainer = GAILTrainer.resume(out, args.steps, args.device)
            else:
                if args.dataset is None:
                    raise ConfigError("--dataset FILE is required (the expert demonstrations)")
                if CHECKPOINTS.has_checkpoint(out):
                    raise ConfigError(f"{out}: holds a run already; pass --resume or another --out")
                trainer = GAILTrainer(config, out, GAILConfig(
                    dataset=args.dataset, **given(args, DISCRIMINATOR_OPTIONS)))
        except (DatasetError, ValueError) as err:
            if isinstance(err, ConfigError):
                raise
            raise ConfigError(str(err)) from None
        expert = trainer.train(progress=not args.quiet)
        evaluation = json.loads((out / "evaluation.json").read_text(encoding="utf-8"))
        print(json.dumps({"generator": str(expert), "evaluation_mean": evaluation["mean"]},
                         indent=2))
        return 0


def _collect(args: argparse.Namespace) -> int:
    from rl.dataset import (
        MIXTURES,
        DatasetError,
        check_minari_prefix,
        check_new_minari_ids,
        collect,
        export_minari,
        minari_ids,
        minari_removed_on_failure,
        read_expert,
        save_dataset,
    )

    if args.mixture not in MIXTURES:
        raise ConfigError(f"--mixture '{args.mixture}' is not one of {', '.join(MIXTURES)}")
    out = _out_file(args.out)
    options = CollectOptions(**given(args, CollectOptions.model_fields))
    try:
        _, _, scenario = read_expert(Path(args.expert))
        ids = []
        if args.minari_id is not None:
            ids = minari_ids(check_minari_prefix(args.minari_id), scenario.n_auvs)
            check_new_minari_ids(ids)
        dataset = collect(Path(args.expert), options.episodes, args.mixture, seed=options.seed)
    except DatasetError as err:
        raise ConfigError(str(err)) from None
    summary = {"dataset": str(out), "episodes": dataset.n_episodes,
               "mixture": args.mixture, "reference_returns": dataset.metadata["reference_returns"]}
    try:
        with minari_removed_on_failure(ids):  # the .npz fails: its Minari datasets go too
            if ids:
                summary["minari"] = export_minari(dataset, args.minari_id)
            save_dataset(dataset, out)
    except Exception as err:
        raise _Failed(f"writing {out}{' and the Minari datasets' if ids else ''} failed, "
                      f"nothing was kept: {_first_line(err)}") from err
    print(json.dumps(summary, indent=2))
    return 0


def _algo_options() -> dict[str, str]:
    """The options that only some learners read (refused with another --algo, not silently
    ignored), each with the learners' names: 'MAICQL and IQL'."""
    from rl.offline import ALGOS, LEARNER_SETTINGS, OfflineConfig

    readers = {key: [algo for algo in ALGOS if key in LEARNER_SETTINGS[algo]]
               for key in OfflineConfig.model_fields}
    return {key: " and ".join(algo.upper() for algo in algos)
            for key, algos in readers.items() if algos and len(algos) < len(ALGOS)}


def _train_offline(args: argparse.Namespace) -> int:
    from rl.offline import LEARNER_SETTINGS, OfflineConfig, OfflineDataError, build

    with _owned_out(args.out, "train-offline") as out:
        if args.resume:
            if not (out / "config.json").exists():
                raise ConfigError(f"{out}: no run to resume (no config.json)")
            config, where = _resumed_offline(out, args.steps)
            if args.device is not None:  # where it runs, not what it learns
                config = config.replace(device=args.device)
        else:
            settings = given(args, (f for f in OfflineConfig.model_fields if f not in RUN_RECORD))
            config = OfflineConfig(**settings)
            for key, learners in _algo_options().items():
                if key in settings and key not in LEARNER_SETTINGS[config.algo]:
                    raise ConfigError(f"--{key.replace('_', '-')} is a setting of {learners}, not "
                                      f"of --algo {config.algo}")
            if args.dataset is not None and args.eval_env is not None:
                raise ConfigError("--eval-env is for --minari-dataset; a --dataset is evaluated in "
                                  "its scenario (--scenario to choose another)")
            if args.minari_dataset is not None and args.scenario is not None:
                raise ConfigError("--scenario is for --dataset; a --minari-dataset is evaluated in "
                                  "a Gymnasium environment (--eval-env)")
            if args.minari_dataset is not None:
                from rl.dataset import DatasetError, check_minari_id

                try:
                    check_minari_id(args.minari_dataset, "--minari-dataset")
                except DatasetError as err:
                    raise ConfigError(str(err)) from None
            if (out / "checkpoint.pt").exists():
                raise ConfigError(f"{out}: holds a run already; pass --resume or another --out")
            where = {"dataset": args.dataset, "minari_dataset": args.minari_dataset,
                     "eval_env": args.eval_env, "scenario": args.scenario}
        resolve_device(config.device, "--device")
        try:
            trainer = build(config, out, **where)
        except OfflineDataError as err:
            raise ConfigError(str(err)) from None
        if args.resume:
            try:
                trainer.load_checkpoint()
            except Exception as err:  # torch.load and load_state_dict raise many kinds
                raise ConfigError(f"{trainer.checkpoint_path}: cannot restore it "
                                  f"({_first_line(err)})") from None
            _check_steps(args.steps, trainer.step_done, out)
        metrics = trainer.train(progress=not args.quiet)
        print(json.dumps({"final_return": metrics["final_return"], "final": metrics["final"],
                          "out": str(out)}, indent=2))
        return 0


def _gym_expert(args: argparse.Namespace) -> int:
    from rl.dataset import DatasetError
    from rl.gym_expert import make_gym_expert

    with _owned_out(args.out, "gym-expert") as out:
        options = GymExpertOptions(**given(args, GymExpertOptions.model_fields))
        device = resolve_device(options.device, "--device")
        try:  # checks the environment and the Minari id before any training
            summary = make_gym_expert(args.env, options.steps, options.episodes, args.minari_id,
                                      out, seed=options.seed, action_noise=options.action_noise,
                                      device=device)
        except DatasetError as err:
            raise ConfigError(str(err)) from None
        print(json.dumps(summary, indent=2))
        return 0


# ------------------------------------------------------------------------------ the parser


def _add_run_options(parser: argparse.ArgumentParser) -> None:
    """The options train-expert and train-gail share (a MAISAC run's)."""
    add_options(parser, ExpertConfig, EXPERT_OPTIONS)
    add_options(parser, SACConfig, SAC_OPTIONS)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="scenario override, e.g. max_steps=200 (repeatable)")
    _add_output_options(parser, "continue from the last checkpoint (with the run's own "
                                "settings and --steps)")


def _add_output_options(parser: argparse.ArgumentParser, resume_help: str) -> None:
    """--out, --resume and --quiet: every training command's."""
    parser.add_argument("--out", required=True)
    parser.add_argument("--resume", action="store_true", help=resume_help)
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def _parser() -> argparse.ArgumentParser:
    from rl.gail import GAILConfig
    from rl.offline import OfflineConfig

    parser = _Parser(prog="python -m rl")
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train-expert", help="train the MAISAC expert (SB3 SAC per AUV)")
    _add_run_options(train)
    add_options(train, ExpertConfig, SHAPING_OPTIONS)
    coll = sub.add_parser("collect", help="roll the expert out into an offline dataset")
    coll.add_argument("--expert", required=True, help="a train-expert --out folder")
    add_options(coll, CollectOptions, CollectOptions.model_fields)
    coll.add_argument("--mixture", default="expert")
    coll.add_argument("--out", required=True, help="dataset file (.npz)")
    coll.add_argument("--minari-id", default=None, metavar="PREFIX",
                      help="also write Minari datasets PREFIX-agent{j}-v0 under "
                           "MINARI_DATASETS_PATH")
    off = sub.add_parser("train-offline", help="train MAICQL, BC or IQL from a dataset")
    off.add_argument("--dataset", default=None, help="a project dataset file (rl collect)")
    off.add_argument("--scenario", default=None,
                     help="evaluation scenario for --dataset (default: the dataset's own)")
    off.add_argument("--minari-dataset", default=None, help="a Minari dataset id (Box spaces)")
    off.add_argument("--eval-env", default=None,
                     help="Gymnasium id to evaluate in (default: the Minari dataset's own)")
    _add_output_options(off, "continue from the checkpoint (with the run's own settings and "
                             "--steps)")
    add_options(off, OfflineConfig, [f for f in OfflineConfig.model_fields if f not in RUN_RECORD],
                notes=_algo_options())
    gx = sub.add_parser("gym-expert", help="SB3 SAC expert on a Gymnasium task → Minari data")
    gx.add_argument("--env", default="Pendulum-v1")
    gx.add_argument("--minari-id", required=True, help="e.g. pendulum/sac-expert-v0")
    gx.add_argument("--out", required=True, help="folder for the expert model and summary")
    add_options(gx, GymExpertOptions, GymExpertOptions.model_fields)
    gail = sub.add_parser("train-gail", help="GAIL: discriminators + SAC generators")
    gail.add_argument("--dataset", default=None, help="expert dataset file (rl collect)")
    _add_run_options(gail)
    add_options(gail, GAILConfig, DISCRIMINATOR_OPTIONS,
                notes={name: "the discriminators" for name in DISCRIMINATOR_OPTIONS})
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; the exit status (2: bad input, 1: the work failed), never raising
    for either."""
    commands = {"train-expert": _train_expert, "collect": _collect,
                "train-offline": _train_offline, "gym-expert": _gym_expert,
                "train-gail": _train_gail}
    try:
        args = _parser().parse_args(argv)
        with interruptible():
            return commands[args.command](args)
    except (ConfigError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except _Failed as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except OSError as err:  # a full disk while training: the checkpoints written are whole
        from study.world.io import os_error_line

        print(f"error: {os_error_line(err)}; run it again (with --resume for a training run) "
              "once there is room", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        resume = ("nothing was written" if args.command == "collect" else
                  "its last checkpoint is kept; run it again with --resume to go on from there"
                  if args.command != "gym-expert" else "run it again to start over")
        print(interrupted_line(f"python -m rl {args.command}", resume), file=sys.stderr)
        return INTERRUPTED


if __name__ == "__main__":
    exit_process(main())
