"""The study: every method × scenario × seed, evaluated on the same episodes, then reported.

For now the methods are the simple baselines every later method must beat (a random policy
and the scripted greedy controller); the learners and solvers join through the registry.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

from pydantic import Field, ValidationError, field_validator

from study.config import (
    ConfigError,
    ScenarioConfig,
    _one_line,
    _Strict,
    _to_toml,
    load_scenario,
    scenario_to_toml,
)
from study.evaluate import episode_seeds, evaluate, mean_metrics
from study.io import csv_text, write_text_atomic
from study.metrics import METRIC_NAMES
from study.progress import Progress
from study.registry import get_method, method_names

RESULT_COLUMNS = ("method", "scenario", "seed", *METRIC_NAMES, "episodes")


class StudyConfig(_Strict):
    """What a study runs: a product of methods × scenarios × seeds."""

    name: str = Field("baselines", description="reports go to <out>/<name>/")
    scenarios: tuple[str, ...] = ("calm", "turbulent")
    methods: tuple[str, ...] = ("random", "greedy controller", "OR-Tools plan", "bound")
    seeds: tuple[int, ...] = Field((0, 1, 2), min_length=1)
    episodes: int = Field(10, ge=1, le=100_000, description="evaluation episodes per seed")
    overrides: dict[str, Any] = Field(
        default_factory=dict, description="scenario overrides applied to every scenario"
    )

    @field_validator("name")
    @classmethod
    def _safe_name(cls, value: str) -> str:
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", value):
            raise ValueError("must be letters, digits, '_', '-' or '.' (it names a folder)")
        return value

    @field_validator("methods")
    @classmethod
    def _known_methods(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        unknown = [m for m in value if m not in method_names()]
        if unknown:
            raise ValueError(f"unknown method {unknown[0]!r} (known: {', '.join(method_names())})")
        return value

    def resolved_scenarios(self) -> dict[str, ScenarioConfig]:
        """Load every scenario now, so that a bad one fails before any work starts."""
        return {name: load_scenario(name, **self.overrides) for name in self.scenarios}


def load_study(path: str | Path | None = None, **fields: Any) -> StudyConfig:
    """A study config from a TOML file and/or fields; one-line ``ConfigError`` when invalid."""
    data: dict[str, Any] = {}
    source = "study"
    if path is not None:
        source = str(path)
        try:
            data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"{path}: no such study file") from None
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{path}: invalid TOML: {err}") from None
    data.update({k: v for k, v in fields.items() if v is not None})
    try:
        return StudyConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_one_line(err, source, StudyConfig)) from None


def run_study(config: StudyConfig, out_root: Path) -> Path:
    """Evaluate every job of the study and write ``out_root/<name>/``; returns that folder."""
    scenarios = config.resolved_scenarios()
    jobs = [
        (method, scenario, seed)
        for scenario in config.scenarios
        for method in config.methods
        for seed in config.seeds
    ]
    rows: list[dict[str, Any]] = []
    episode_rows: list[dict[str, Any]] = []
    with Progress(len(jobs), f"study {config.name}") as bar:
        for method, scenario, seed in jobs:
            scenario_config = scenarios[scenario]
            spec = get_method(method)
            seeds = episode_seeds(seed, config.episodes)
            if spec.run_episodes is not None:
                episodes = spec.run_episodes(scenario_config, seed, seeds)
            else:
                assert spec.make_policy is not None
                episodes = evaluate(scenario_config, spec.make_policy(scenario_config, seed), seeds)
            means = mean_metrics(episodes)
            rows.append({"method": method, "scenario": scenario, "seed": seed,
                         **{k: means[k] for k in METRIC_NAMES}, "episodes": len(episodes)})
            for index, episode in enumerate(episodes):
                episode_rows.append({"method": method, "scenario": scenario, "seed": seed,
                                     "episode": index, **episode})
            bar.advance(note=f"{method} / {scenario} / seed {seed}")

    from study.report import write_report  # the top of the experiment layer

    out_dir = Path(out_root) / config.name
    write_text_atomic(out_dir / "results.csv", csv_text(rows, RESULT_COLUMNS))
    write_text_atomic(
        out_dir / "episodes.csv",
        csv_text(episode_rows, ("method", "scenario", "seed", "episode", *METRIC_NAMES, "steps")),
    )
    write_text_atomic(out_dir / "study.toml", _to_toml(config.model_dump(mode="json")))
    for name, scenario_config in scenarios.items():
        write_text_atomic(out_dir / "scenarios" / f"{name}.toml", scenario_to_toml(scenario_config))
    write_report(out_dir, config)
    return out_dir
