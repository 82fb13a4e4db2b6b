"""A study's config: what it runs (``StudyConfig``), its presets and its files.

A study is a typed config: methods × scenarios × seeds, the evaluation episodes, the settings
of every stage, the data ladder's mixtures and the training reward. It comes from a preset
(``study/studies/*.toml``: ``smoke``, ``quick``, ``paper``, ``ladder``, ``hard``) or a TOML file,
which may lay a preset under itself (``base``); ``load_study`` checks everything that can fail
before any work starts.
"""

from __future__ import annotations

import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from study.world.config import (
    ConfigError,
    ScenarioConfig,
    StrictModel,
    deep_merge,
    load_scenario,
    read_toml,
    validation_error_line,
)
from study.world.registry import get_method, get_stage, method_names

STUDY_PRESETS = ("smoke", "quick", "paper", "ladder", "hard")
DATASET_STAGE = "dataset"  # the stage whose data the offline learners read (one per mixture)
MAX_NAME_LENGTH = 100  # a study's name names folders; file systems allow 255 bytes a name
MAX_EPISODES = 100_000  # evaluation episodes per seed: every episode's row is held in memory


def check_study_name(value: str) -> str:
    """A study name that is safe as one folder name (no path separators, no '..')."""
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", value):
        raise ValueError("must be letters, digits, '_', '-' or '.' (it names a folder)")
    if len(value) > MAX_NAME_LENGTH:
        raise ValueError(f"is {len(value)} characters long, more than {MAX_NAME_LENGTH}")
    return value


class StudyConfig(StrictModel):
    """What a study runs: methods × scenarios × seeds, and the settings of every stage."""

    name: str = Field("quick", description="runs go to runs/<name>/, reports to reports/<name>/")
    scenarios: tuple[str, ...] = Field(("calm", "turbulent"), min_length=1)
    methods: tuple[str, ...] = Field(
        ("MAICQL", "MAISAC", "BC", "IQL", "GAIL", "LNS plan", "greedy controller",
         "random", "bound"), min_length=1)
    seeds: tuple[Annotated[int, Field(ge=0, le=2**31 - 1)], ...] = Field((0, 1, 2),
                                                                          min_length=1)
    episodes: int = Field(10, ge=1, le=MAX_EPISODES, description="evaluation episodes per seed")
    episode_set: Literal["test", "validation"] = Field(
        "test", description="the episodes every method is evaluated on: 'test' (a report's "
        "numbers) or 'validation' (a study that compares settings, for the experiment log)")
    recorded_episodes: int = Field(
        1, ge=0, le=100, description="episodes of the first seed traced and recorded to Rerun "
        "per method × scenario")
    overrides: dict[str, Any] = Field(
        default_factory=dict, description="scenario overrides applied to every scenario")
    stages: dict[str, dict[str, Any]] = Field(
        default_factory=dict,
        description="settings per stage: expert, dataset, maicql, bc, iql, gail")
    mixtures: tuple[str, ...] = Field(
        (), description="the data ladder: the dataset stage and every stage that learns from "
        "its data run once per mixture (rl.dataset.MIXTURES); empty: one dataset, of "
        "stages.dataset.mixture")
    reward: str = Field(
        "paper", description="the designed reward the expert trains with and the dataset "
        "records: 'paper' (Eqs. 15-19), another registered one, or a "
        "`python -m study design-reward` output folder")

    @field_validator("name")
    @classmethod
    def _safe_name(cls, value: str) -> str:
        return check_study_name(value)

    @field_validator("methods")
    @classmethod
    def _known_methods(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        unknown = [m for m in value if m not in method_names()]
        if unknown:
            raise ValueError(f"unknown method {unknown[0]!r} (known: {', '.join(method_names())})")
        if len(set(value)) != len(value):
            raise ValueError("a method is named twice")
        return value

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        if len(set(value)) != len(value):
            raise ValueError("a seed is named twice")
        return value

    @field_validator("mixtures")
    @classmethod
    def _known_mixtures(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        from rl.dataset import MIXTURES

        unknown = [m for m in value if m not in MIXTURES]
        if unknown:
            raise ValueError(f"unknown mixture {unknown[0]!r} (known: {', '.join(MIXTURES)})")
        if len(set(value)) != len(value):
            raise ValueError("a mixture is named twice")
        return value

    @model_validator(mode="after")
    def _one_mixture_setting(self) -> StudyConfig:
        if self.mixtures and "mixture" in self.stages.get(DATASET_STAGE, {}):
            raise ValueError("stages.dataset.mixture and mixtures both set: the ladder's "
                             "mixtures replace the dataset stage's one mixture")
        return self

    @model_validator(mode="after")
    def _recorded_within_episodes(self) -> StudyConfig:
        if self.recorded_episodes > self.episodes:
            raise ValueError(f"recorded_episodes ({self.recorded_episodes}) exceeds episodes "
                             f"({self.episodes})")
        return self

    def resolved_scenarios(self) -> dict[str, ScenarioConfig]:
        """Load every scenario now, so that a bad one fails before any work starts."""
        return {name: load_scenario(name, **self.overrides) for name in self.scenarios}

    def check(self) -> dict[str, ScenarioConfig]:
        """Everything that can fail before work starts: scenarios and stage settings."""
        scenarios = self.resolved_scenarios()
        for method in self.methods:
            for scenario in scenarios.values():
                try:
                    get_method(method).check(scenario)
                except ValueError as err:
                    raise ConfigError(str(err)) from None
        from study.world.rewards import get_designed_reward

        try:
            reward = get_designed_reward(self.reward)
            if not reward.trusted:  # generated code: the checks its job would run, now
                from study.world.rewards.checks import check_source

                check_source(reward.source)
        except (KeyError, ValueError) as err:
            raise ConfigError(f"reward = {self.reward!r}: {err.args[0]}") from None
        for stage, settings in self.stages.items():
            try:
                spec = get_stage(stage)
            except KeyError as err:
                raise ConfigError(f"stages.{stage}: {err.args[0]}") from None
            spec.check_settings(settings)
        return scenarios


def _preset_text(name: str) -> str:
    return resources.files("study").joinpath("studies", f"{name}.toml").read_text("utf-8")


def _study_data(source: str | Path, seen: tuple[str, ...] = ()) -> tuple[dict[str, Any], bool]:
    """A study file's table with its ``base`` preset's laid under it, and whether it had one:
    a study that differs from a preset in its scenarios alone says only that, and keeps the
    preset's learner settings when they change. Tables merge key by key; the base's ``name``
    is not inherited (two studies must not share a runs folder), nor its dataset stage's
    ``mixture`` by a file that names ``mixtures`` (a ladder replaces it)."""
    label = str(source)
    if label in STUDY_PRESETS:
        data = tomllib.loads(_preset_text(label))
    else:
        data = read_toml(Path(source), "study", f" (presets: {', '.join(STUDY_PRESETS)})")
    if "base" not in data:
        return data, False
    base = data.pop("base")
    if not isinstance(base, str) or base not in STUDY_PRESETS:
        raise ConfigError(f"{label}: base = {base!r}: must name a study preset "
                          f"({', '.join(STUDY_PRESETS)})")
    if base in (*seen, label):
        raise ConfigError(f"{label}: base = {base!r} leads back to itself")
    inherited, _ = _study_data(base, (*seen, label))
    inherited.pop("name", None)
    if data.get("mixtures"):  # a ladder's mixtures replace the base's one dataset mixture
        inherited.get("stages", {}).get(DATASET_STAGE, {}).pop("mixture", None)
    return deep_merge(inherited, data), True


def load_study(source: str | Path | None = None, **fields: Any) -> StudyConfig:
    """A study from a preset name (``smoke``, ``quick``, ``paper``, ``ladder``, ``hard``) or a
    TOML file, with ``fields`` on top; one-line ``ConfigError`` naming the field when anything
    is invalid. A file's ``base = "<preset>"`` lays that preset's settings under its own."""
    data: dict[str, Any] = {}
    label = "study"
    if source is not None:
        label = str(source)
        data, based = _study_data(source)
    data.update({k: v for k, v in fields.items() if v is not None})
    if source is not None and based and "name" not in data:
        raise ConfigError(f"{label}: a study with a base must set its own name (in the file "
                          "or with --name: the base's would share its runs folder)")
    try:
        config = StudyConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(validation_error_line(err, label, StudyConfig)) from None
    config.check()
    return config

