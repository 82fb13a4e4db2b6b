"""What each stage of a study does, and how a trained method's policy is loaded.

Each runner takes a ``StageContext`` and writes into ``context.out_dir``; the pipeline marks the
stage finished only after the runner returns. Every runner can pick up an interrupted run in the
same folder (the learners checkpoint as they go), so a killed study resumes mid-stage.

The learners live in ``rl/``; they are imported inside the runners, so registering the stages
(at ``study.registry`` import) costs nothing. Settings are checked when a study config loads.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from study.config import ConfigError, ScenarioConfig
from study.policies import Policy

if TYPE_CHECKING:
    from study.registry import StageContext

# The study sets these per scenario and seed; a stage's settings may not.
_STUDY_OWNED = ("scenario", "seed", "overrides")
DATASET_FILE = "dataset.npz"


def _refuse_study_owned(stage: str, settings: Mapping[str, Any]) -> None:
    owned = [key for key in _STUDY_OWNED if key in settings]
    if owned:
        raise ConfigError(f"stages.{stage}.{owned[0]}: set by the study (its scenarios, seeds "
                          "and overrides), not per stage")


# ------------------------------------------------------------------ the expert (MAISAC)


def _expert_config(stage: str, settings: Mapping[str, Any], scenario: str = "calm",
                   overrides: Mapping[str, Any] | None = None, seed: int = 0):
    from rl.config import load_expert_config

    _refuse_study_owned(stage, settings)
    return load_expert_config(f"stages.{stage}", scenario=scenario,
                              overrides=dict(overrides or {}), seed=seed, **settings)


def check_expert_settings(settings: dict[str, Any]) -> None:
    _expert_config("expert", settings)


def reward_hook(context: StageContext):
    """MAISAC's ``reward_relabel`` for the study's designed reward; None for the seed's
    reward (Eqs. 15-19), which the simulator computes itself (identical to 1e-9, tested in
    tests/test_reward_design.py). Generated code is checked and runs only in the sandbox."""
    from study.reward_design import get_designed_reward
    from study.reward_design.designed import DEFAULT_DESIGNED_REWARD

    if context.reward == DEFAULT_DESIGNED_REWARD:
        return None
    from study.reward_design import checks, sandbox
    from study.reward_design.training import CandidateRewardHook

    reward = get_designed_reward(context.reward)
    if reward.trusted:
        function = sandbox.run_trusted(reward.source)
    else:
        checks.check_source(reward.source)
        function = sandbox.SandboxedReward(reward.source)
    return CandidateRewardHook(function, context.scenario)


def train_expert(context: StageContext) -> None:
    from rl.maisac import MAISACTrainer

    out, hook = context.out_dir, reward_hook(context)
    if (out / "checkpoints" / "latest").exists():  # an interrupted run: continue it
        trainer = MAISACTrainer.resume(out)
        trainer.reward_relabel = hook  # hooks are not checkpointed
        trainer.train(progress=False)
        return
    config = _expert_config("expert", context.settings, context.scenario_source,
                            context.overrides, context.seed)
    MAISACTrainer(config, out, reward_relabel=hook).train(progress=False)


# ------------------------------------------------------------------ the dataset


def check_dataset_settings(settings: dict[str, Any]) -> None:
    from rl.dataset import MIXTURES

    unknown = [key for key in settings if key not in ("episodes", "mixture")]
    if unknown:
        raise ConfigError(f"stages.dataset.{unknown[0]}: unknown setting (known: episodes, "
                          "mixture)")
    episodes = settings.get("episodes", 1)
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ConfigError(f"stages.dataset.episodes: must be an integer >= 1, got {episodes!r}")
    mixture = settings.get("mixture", "expert")
    if mixture not in MIXTURES:
        raise ConfigError(f"stages.dataset.mixture: '{mixture}' is not one of "
                          f"{', '.join(MIXTURES)}")


def collect_dataset(context: StageContext) -> None:
    from rl.dataset import collect, save_dataset

    dataset = collect(context.inputs["expert"], context.settings.get("episodes", 50),
                      context.settings.get("mixture", "expert"), seed=context.seed,
                      reward_relabel=reward_hook(context), reward_name=context.reward)
    save_dataset(dataset, context.out_dir / DATASET_FILE)


# ------------------------------------------------------------------ MAICQL and BC


def check_offline_settings(settings: dict[str, Any]) -> None:
    from rl.offline import OfflineConfig

    known = [f.name for f in dataclasses.fields(OfflineConfig) if f.name not in (
        "algo", "seed", "source")]
    _refuse_study_owned("offline", settings)
    unknown = [key for key in settings if key not in known]
    if unknown:
        raise ConfigError(f"stages: unknown offline setting '{unknown[0]}' (known: "
                          f"{', '.join(known)})")
    # One source of the allowed values: the ranges train-offline checks (rl/config.py).
    from rl.config import OFFLINE_BOUNDS, PRECISIONS, check_choice, check_hidden

    for key, value in settings.items():
        name = f"stages: {key}"
        if key == "precision":
            check_choice(value, PRECISIONS, name)
        elif key == "hidden":
            check_hidden(value, name)
        else:
            OFFLINE_BOUNDS[key].check(value, name)


def _offline_config(algo: str, settings: Mapping[str, Any], seed: int):
    from rl.offline import OfflineConfig

    fields = dict(settings)
    if "hidden" in fields:
        fields["hidden"] = tuple(fields["hidden"])
    return OfflineConfig(algo=algo, seed=seed, **fields)


def train_offline(algo: str) -> Callable[[StageContext], None]:
    """The runner of the offline learner ``algo`` ('maicql', 'bc' or 'iql')."""

    def run(context: StageContext) -> None:
        from rl.offline import build

        trainer = build(_offline_config(algo, context.settings, context.seed), context.out_dir,
                        dataset=str(context.inputs["dataset"] / DATASET_FILE))
        trainer.load_checkpoint()  # continues an interrupted run; a no-op otherwise
        trainer.train(progress=False)

    run.__name__ = run.__qualname__ = f"train_{algo}"
    return run


def offline_policy(stage: str) -> Callable[[ScenarioConfig, int, Mapping[str, Path]], Policy]:
    def load(config: ScenarioConfig, seed: int, inputs: Mapping[str, Path]) -> Policy:
        from rl.offline import load_trained_policy
        from study.core import NodeRepairCore

        obs_dim = NodeRepairCore(config, 1).layout.size
        return load_trained_policy(inputs[stage], config.n_auvs, obs_dim)

    return load


# ------------------------------------------------------------------ GAIL


def check_gail_settings(settings: dict[str, Any]) -> None:
    _expert_config("gail", settings)


def train_gail(context: StageContext) -> None:
    from rl.gail import GAILConfig, GAILTrainer

    out = context.out_dir
    if (out / "checkpoints" / "latest").exists():
        GAILTrainer.resume(out).train(progress=False)
        return
    config = _expert_config("gail", context.settings, context.scenario_source,
                            context.overrides, context.seed)
    dataset = str(context.inputs["dataset"] / DATASET_FILE)
    GAILTrainer(config, out, GAILConfig(dataset=dataset)).train(progress=False)


def sac_policy(stage: str) -> Callable[[ScenarioConfig, int, Mapping[str, Path]], Policy]:
    """The final SAC actors a MAISAC or GAIL run saved in ``expert/``."""

    def load(config: ScenarioConfig, seed: int, inputs: Mapping[str, Path]) -> Policy:
        from rl.maisac import ExpertPolicy, load_models

        return ExpertPolicy(load_models(inputs[stage] / "expert"))

    return load
