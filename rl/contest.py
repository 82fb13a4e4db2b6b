"""What the learning package enters into the study (``study.world.registry``).

Imported through the ``auv_node_repair.contestants`` entry point (pyproject.toml). It registers
the stages ``expert`` (MAISAC), ``dataset``, ``maicql``, ``bc``, ``iql`` and ``gail``, and the
methods that evaluate their results: MAICQL, MAISAC, BC, IQL, GAIL.

Each runner takes a ``StageContext`` and writes into ``context.out_dir``; the pipeline marks the
stage finished only after the runner returns. Every runner can pick up an interrupted run in the
same folder (the learners checkpoint as they go), so a killed study resumes mid-stage. torch and
the learners are imported inside the runners, so registering costs nothing; settings are checked
when a study config loads.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from study.world.config import ConfigError, ScenarioConfig
from study.world.policies import Policy
from study.world.registry import (
    MethodSpec,
    StageContext,
    StageSpec,
    register_method,
    register_stage,
)
from study.world.rewards.relabel import relabel_hook

# The study sets these per scenario and seed; a stage's settings may not.
_STUDY_OWNED = ("scenario", "seed", "overrides")
DATASET_FILE = "dataset.npz"


def _check_device(stage: str, device: str) -> None:
    """A GPU named outright must be one this machine has (``auto`` and ``cpu`` always run;
    torch is imported only for a named GPU)."""
    if device not in ("auto", "cpu"):
        from rl.device import resolve_device

        resolve_device(device, f"stages.{stage}.device")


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
    config = load_expert_config(f"stages.{stage}", scenario=scenario,
                                overrides=dict(overrides or {}), seed=seed, **settings)
    _check_device(stage, config.device)
    return config


def check_expert_settings(settings: dict[str, Any]) -> None:
    _expert_config("expert", settings)


def train_expert(context: StageContext) -> None:
    from rl.maisac import MAISACTrainer

    out, hook = context.out_dir, relabel_hook(context.reward, context.scenario)
    if (out / "checkpoints" / "latest").exists():  # an interrupted run: continue it
        # The stage's device, resolved again: the study may resume on another machine.
        trainer = MAISACTrainer.resume(out, device=context.settings.get("device", "auto"))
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
                      reward_relabel=relabel_hook(context.reward, context.scenario),
                      reward_name=context.reward)
    save_dataset(dataset, context.out_dir / DATASET_FILE)


# ------------------------------------------------------------------ MAICQL and BC


def _offline_config(stage: str, settings: Mapping[str, Any], seed: int = 0):
    """The run's ``OfflineConfig``, the study's seed and ``settings``; a one-line
    ``ConfigError`` 'stages.<stage>.<setting> ...' if they are not valid."""
    from rl.config import check_settings
    from rl.offline import OfflineConfig

    _refuse_study_owned(stage, settings)
    known = [name for name in OfflineConfig.model_fields if name not in ("algo", "seed",
                                                                         "source")]
    unknown = [key for key in settings if key not in known]
    if unknown:
        raise ConfigError(f"stages.{stage}.{unknown[0]}: unknown setting (known: "
                          f"{', '.join(known)})")
    config = check_settings(OfflineConfig, {"algo": stage, "seed": seed, **settings},
                            f"stages.{stage}", prefix=f"stages.{stage}.")
    _check_device(stage, config.device)
    return config


def check_offline_settings(settings: dict[str, Any], stage: str) -> None:
    """A stage's settings of an offline learner (``stage``: its name, 'maicql', 'bc' or
    'iql'), checked by ``rl.offline.OfflineConfig``."""
    _offline_config(stage, settings)


def _offline_settings_check(stage: str) -> Callable[[dict[str, Any]], None]:
    def check(settings: dict[str, Any]) -> None:
        check_offline_settings(settings, stage)

    check.__name__ = check.__qualname__ = f"check_{stage}_settings"
    return check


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
        from study.world.core import NodeRepairCore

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
        GAILTrainer.resume(out, device=context.settings.get("device", "auto")).train(
            progress=False)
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


# ------------------------------------------------------------------ registration

register_stage(StageSpec("expert", (), train_expert, check_expert_settings,
                         "MAISAC: independent SAC per AUV in the simulator (the expert)",
                         uses_reward=True))
register_stage(StageSpec("dataset", ("expert",), collect_dataset, check_dataset_settings,
                         "roll the expert out into a dataset", uses_reward=True))
register_stage(StageSpec("maicql", ("dataset",), train_offline("maicql"),
                         _offline_settings_check("maicql"),
                         "MAICQL (Eqs. 20-24) on the dataset"))
register_stage(StageSpec("bc", ("dataset",), train_offline("bc"),
                         _offline_settings_check("bc"),
                         "behaviour cloning on the dataset"))
register_stage(StageSpec("iql", ("dataset",), train_offline("iql"),
                         _offline_settings_check("iql"),
                         "IQL: implicit Q-learning per AUV on the dataset"))
register_stage(StageSpec("gail", ("dataset",), train_gail, check_gail_settings,
                         "GAIL: discriminators + SAC generators in the simulator"))

register_method(MethodSpec("MAICQL", "learner", None, "offline conservative Q-learning per AUV",
                           needs=("maicql",), load_policy=offline_policy("maicql")))
register_method(MethodSpec("MAISAC", "learner", None, "the online expert (SAC per AUV)",
                           needs=("expert",), load_policy=sac_policy("expert")))
register_method(MethodSpec("BC", "learner", None, "behaviour cloning of the expert dataset",
                           needs=("bc",), load_policy=offline_policy("bc")))
register_method(MethodSpec("IQL", "learner", None,
                           "offline implicit Q-learning per AUV (in-sample, advantage-weighted)",
                           needs=("iql",), load_policy=offline_policy("iql")))
register_method(MethodSpec("GAIL", "learner", None, "adversarial imitation of the dataset",
                           needs=("gail",), load_policy=sac_policy("gail")))
