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
DATASET_EPISODES = 50  # a dataset stage's episodes when its settings name none
DATASET_MAX_WORLDS = 256  # worlds a dataset's rollouts step at once

# Bump a stage's number when a code change alters what it produces for the same settings: its
# jobs and everything downstream of them get new keys and run again (docs/design.md, "Job
# keys"). A change of a config default needs no bump: the key holds the resolved settings.
# 2 everywhere: the evaluation protocol (training, validation and test episodes apart).
RESULT_VERSION = {"expert": 2, "dataset": 2, "maicql": 2, "bc": 2, "iql": 2, "gail": 2}

# The ETA's and the scheduler's prior cost of one work unit (seconds) until a study has
# measured the stage's own rate: the quick preset's jobs in its committed report (a 2-core AMD
# EPYC, two jobs at a time), per joint transition (expert, GAIL), per episode (dataset), per
# gradient step (the offline learners). docs/design.md, "The ETA".
PRIOR_S_PER_UNIT = {"expert": 0.0026, "dataset": 0.015, "maicql": 0.020, "bc": 0.002,
                    "iql": 0.0068, "gail": 0.0044}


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


def _stage_expert_config(stage: str, settings: Mapping[str, Any], scenario: str = "calm",
                         overrides: Mapping[str, Any] | None = None, seed: int = 0):
    from rl.config import load_expert_config

    _refuse_study_owned(stage, settings)
    config = load_expert_config(f"stages.{stage}", scenario=scenario,
                                overrides=dict(overrides or {}), seed=seed, **settings)
    _check_device(stage, config.device)
    return config


def check_expert_settings(settings: dict[str, Any]) -> None:
    _stage_expert_config("expert", settings)


def _expert_key_settings(config: Any) -> dict[str, Any]:
    """An ``ExpertConfig`` as a job's key holds it: every field, defaults included, less what
    the study sets, and less the greedy warm-up's cruise speed where it changes nothing (a
    random warm-up, or the default cruise): the field came after the runs of the committed
    reports, which it leaves as they were, so their keys stay as they were too."""
    exclude = set(_STUDY_OWNED)
    if config.warmup != "greedy" or config.warmup_cruise_mps is None:
        exclude.add("warmup_cruise_mps")
    return config.model_dump(mode="json", exclude=exclude)


def resolved_expert_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """A MAISAC run's full ``ExpertConfig``, defaults included, less what the study sets."""
    return _expert_key_settings(_stage_expert_config("expert", settings))


def steps_setting(resolved: dict[str, Any]) -> int:
    """A learner's work units: its ``steps`` (transitions, or gradient steps)."""
    return int(resolved["steps"])


def train_expert(context: StageContext) -> None:
    from rl.checkpoints import CHECKPOINTS
    from rl.maisac import MAISACTrainer

    out, hook = context.out_dir, relabel_hook(context.reward, context.scenario)
    if CHECKPOINTS.has_checkpoint(out):  # an interrupted run: continue it
        # The stage's device, resolved again: the study may resume on another machine.
        trainer = MAISACTrainer.resume(out, device=context.settings.get("device", "auto"))
        trainer.reward_relabel = hook  # hooks are not checkpointed
        trainer.train(progress=False)
        return
    config = _stage_expert_config("expert", context.settings, context.scenario_source,
                                  context.overrides, context.seed)
    MAISACTrainer(config, out, reward_relabel=hook).train(progress=False)


# ------------------------------------------------------------------ the dataset


def check_dataset_settings(settings: dict[str, Any]) -> None:
    from rl.dataset import MEDIUM_TARGET, MIXTURES

    unknown = [key for key in settings if key not in ("episodes", "mixture", "medium_target")]
    if unknown:
        raise ConfigError(f"stages.dataset.{unknown[0]}: unknown setting (known: episodes, "
                          "mixture, medium_target)")
    target = settings.get("medium_target", MEDIUM_TARGET)
    if (not isinstance(target, int | float) or isinstance(target, bool)
            or not 0 < target < 100):
        raise ConfigError(f"stages.dataset.medium_target: must be a number between 0 and 100 "
                          f"(exclusive), got {target!r}")
    episodes = settings.get("episodes", DATASET_EPISODES)
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ConfigError(f"stages.dataset.episodes: must be an integer >= 1, got {episodes!r}")
    mixture = settings.get("mixture", "expert")
    if mixture not in MIXTURES:
        raise ConfigError(f"stages.dataset.mixture: '{mixture}' is not one of "
                          f"{', '.join(MIXTURES)}")


def resolved_dataset_settings(settings: dict[str, Any]) -> dict[str, Any]:
    from rl.dataset import MEDIUM_TARGET, uses_medium

    resolved = {"episodes": settings.get("episodes", DATASET_EPISODES),
                "mixture": settings.get("mixture", "expert"), "max_worlds": DATASET_MAX_WORLDS}
    # Only the mixtures that roll the medium policy out depend on its target: the others'
    # keys (and the folders they name) stay as they were.
    if uses_medium(resolved["mixture"]):
        resolved["medium_target"] = float(settings.get("medium_target", MEDIUM_TARGET))
    return resolved


def collect_dataset(context: StageContext) -> None:
    from rl.dataset import MEDIUM_TARGET, collect, save_dataset

    resolved = resolved_dataset_settings(context.settings)
    dataset = collect(context.inputs["expert"], resolved["episodes"], resolved["mixture"],
                      seed=context.seed, max_worlds=resolved["max_worlds"],
                      reward_relabel=relabel_hook(context.reward, context.scenario),
                      reward_name=context.reward,
                      medium_target=resolved.get("medium_target", MEDIUM_TARGET))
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


def check_offline_stage_settings(settings: dict[str, Any], stage: str) -> None:
    """A stage's settings of an offline learner (``stage``: its name, 'maicql', 'bc' or
    'iql'), checked by ``rl.offline.OfflineConfig``."""
    _offline_config(stage, settings)


def _resolved_offline_settings(stage: str) -> Callable[[dict[str, Any]], dict[str, Any]]:
    """The run's settings of ``OfflineConfig`` (less the study's seed) and, under
    ``learner``, the learner's own full config as ``make_learner`` builds it: the fields of
    other learners stay out, so that their defaults do not rerun this one."""

    def resolve(settings: dict[str, Any]) -> dict[str, Any]:
        from rl.offline import LEARNER_SETTINGS, LEARNERS, reward_scale_setting

        config = _offline_config(stage, settings)
        passed_on = {name for names in LEARNER_SETTINGS.values() for name in names}
        # The scale as the run will apply it where the data do not decide it (1 for MAICQL and
        # BC), so that the default's move to "derived" reruns no job that it leaves the same.
        config = config.replace(reward_scale=reward_scale_setting(config))
        run = config.model_dump(mode="json", exclude={"seed", "source", *passed_on})
        learner_config = LEARNERS[stage][1](**{name: getattr(config, name)
                                               for name in LEARNER_SETTINGS[stage]})
        # BC's decision weight came after the committed reports' runs: at its default of 1
        # (every transition alike) it stays out of the key, so their keys stay as they were.
        unweighted = {"decision_weight"} if getattr(learner_config, "decision_weight",
                                                    None) == 1.0 else set()
        return {**run, "learner": learner_config.model_dump(mode="json", exclude=unweighted)}

    resolve.__name__ = resolve.__qualname__ = f"resolved_{stage}_settings"
    return resolve


def _offline_settings_check(stage: str) -> Callable[[dict[str, Any]], None]:
    def check(settings: dict[str, Any]) -> None:
        check_offline_stage_settings(settings, stage)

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
        from study.world.core import ObservationLayout, action_size

        return load_trained_policy(inputs[stage], config.n_auvs,
                                   ObservationLayout.of(config).size, action_size(config))

    return load


# ------------------------------------------------------------------ GAIL


def _gail_parts(settings: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """A ``[stages.gail]`` table split into the generators' settings (an ``ExpertConfig``'s)
    and its ``discriminator`` table (a ``GAILConfig``'s, less the dataset: the job's input)."""
    generators = dict(settings)
    discriminator = generators.pop("discriminator", {})
    if not isinstance(discriminator, Mapping):
        raise ConfigError(f"stages.gail.discriminator: must be a table of GAIL's discriminator "
                          f"settings, got {discriminator!r}")
    if "dataset" in discriminator:
        raise ConfigError("stages.gail.discriminator.dataset: set by the study (the dataset "
                          "stage's output), not per stage")
    return generators, dict(discriminator)


def _gail_discriminator(discriminator: Mapping[str, Any], dataset: str = DATASET_FILE):
    from rl.config import check_settings
    from rl.gail import GAILConfig

    return check_settings(GAILConfig, {"dataset": dataset, **discriminator},
                          "stages.gail.discriminator")


def check_gail_settings(settings: dict[str, Any]) -> None:
    generators, discriminator = _gail_parts(settings)
    _stage_expert_config("gail", generators)
    _gail_discriminator(discriminator)


def resolved_gail_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """The generators' full ``ExpertConfig`` and, under ``discriminator``, the full
    ``GAILConfig`` less the dataset (the job's input) and less a gradient penalty of 0: the
    field came after the runs of the committed reports, which it leaves as they were, so their
    keys stay as they were too."""
    generators, discriminator = _gail_parts(settings)
    config = _gail_discriminator(discriminator)
    exclude = {"dataset"} | ({"gradient_penalty"} if config.gradient_penalty == 0 else set())
    return {**_expert_key_settings(_stage_expert_config("gail", generators)),
            "discriminator": config.model_dump(mode="json", exclude=exclude)}


WARMUP_WORDS = {"random": "uniform random actions",
                "greedy": "the scripted greedy controller with noise (a demonstration warm start)"}


def expert_report_note(settings: dict[str, Any]) -> str:
    """The report's sentence on what fills MAISAC's replay buffer before it learns."""
    warmup = _stage_expert_config("expert", settings).warmup
    return f"MAISAC's replay buffer starts with {WARMUP_WORDS[warmup]}."


def gail_report_note(settings: dict[str, Any]) -> str:
    """The report's sentence on GAIL's generators: their warm start, what they learn from."""
    generators, _ = _gail_parts(settings)
    warmup = _stage_expert_config("gail", generators).warmup
    penalty = resolved_gail_settings(settings)["discriminator"].get("gradient_penalty", 0.0)
    penalised = (f" (each with a gradient penalty, λ = {penalty:g}: Gulrajani et al. 2017, as "
                 "in DAC)" if penalty else "")
    return (f"GAIL's generators start with {WARMUP_WORDS[warmup]} in their replay buffers and "
            f"learn from their discriminators{penalised}.")


def train_gail(context: StageContext) -> None:
    from rl.checkpoints import CHECKPOINTS
    from rl.gail import GAILTrainer

    out = context.out_dir
    if CHECKPOINTS.has_checkpoint(out):
        GAILTrainer.resume(out, device=context.settings.get("device", "auto")).train(
            progress=False)
        return
    generators, discriminator = _gail_parts(context.settings)
    config = _stage_expert_config("gail", generators, context.scenario_source,
                                  context.overrides, context.seed)
    dataset = str(context.inputs["dataset"] / DATASET_FILE)
    GAILTrainer(config, out, _gail_discriminator(discriminator, dataset)).train(progress=False)


def sac_policy(stage: str) -> Callable[[ScenarioConfig, int, Mapping[str, Path]], Policy]:
    """The final SAC actors a MAISAC or GAIL run saved in ``expert/``."""

    def load(config: ScenarioConfig, seed: int, inputs: Mapping[str, Path]) -> Policy:
        from rl.maisac import ExpertPolicy, load_models

        return ExpertPolicy(load_models(inputs[stage] / "expert"))

    return load


# ------------------------------------------------------------------ registration


def _stage(name: str, needs: tuple[str, ...], run: Callable[[StageContext], None],
           check: Callable[[dict[str, Any]], None],
           resolve: Callable[[dict[str, Any]], dict[str, Any]], description: str,
           work: Callable[[dict[str, Any]], int] = steps_setting,
           uses_reward: bool = False,
           report_note: Callable[[dict[str, Any]], str] = lambda settings: "") -> None:
    register_stage(StageSpec(name, needs, run, check, description, uses_reward=uses_reward,
                             resolve_settings=resolve, result_version=RESULT_VERSION[name],
                             work=work, prior_s_per_unit=PRIOR_S_PER_UNIT[name],
                             report_note=report_note))


_stage("expert", (), train_expert, check_expert_settings, resolved_expert_settings,
       "MAISAC: independent SAC per AUV in the simulator (the expert)", uses_reward=True,
       report_note=expert_report_note)
_stage("dataset", ("expert",), collect_dataset, check_dataset_settings,
       resolved_dataset_settings, "roll the expert out into a dataset",
       work=lambda resolved: int(resolved["episodes"]), uses_reward=True)
for _algo, _description in (("maicql", "MAICQL (Eqs. 20-24) on the dataset"),
                            ("bc", "behaviour cloning on the dataset"),
                            ("iql", "IQL: implicit Q-learning per AUV on the dataset")):
    _stage(_algo, ("dataset",), train_offline(_algo), _offline_settings_check(_algo),
           _resolved_offline_settings(_algo), _description)
_stage("gail", ("dataset",), train_gail, check_gail_settings, resolved_gail_settings,
       "GAIL: discriminators + SAC generators in the simulator", report_note=gail_report_note)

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
