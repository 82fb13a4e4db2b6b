"""Typed, validated configuration of the learners (defaults and their sources documented)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, ValidationError

from study.config import ConfigError, _one_line, _Strict


class SACConfig(_Strict):
    """One AUV's SAC (Stable-Baselines3). Defaults: SB3's SAC defaults and the CQL reference
    settings of CORL and d3rlpy: 2×256 networks, batch 256, γ 0.99, τ 0.005, lr 3e-4,
    automatic entropy with target −|A|."""

    learning_rate: float = Field(3e-4, gt=0, le=1.0)
    buffer_size: int = Field(200_000, ge=1_000, le=10_000_000,
                             description="transitions kept per agent (all worlds together)")
    learning_starts: int = Field(5_000, ge=0, description="joint transitions of random actions "
                                 "before learning starts")
    batch_size: int = Field(256, ge=1, le=65_536)
    tau: float = Field(0.005, gt=0, le=1)
    gamma: float = Field(0.99, gt=0, le=1)
    gradient_steps: int = Field(1, ge=1, le=1_000,
                                description="gradient steps per agent per batched step")
    hidden: tuple[int, ...] = Field((256, 256), min_length=1, description="hidden layer sizes")
    ent_coef: str | float = Field("auto", description="'auto' (learned) or a fixed float")


class ExpertConfig(_Strict):
    """A MAISAC training run: independent SAC learners, one per AUV, in one environment."""

    scenario: str = "turbulent"
    overrides: dict[str, Any] = Field(default_factory=dict,
                                      description="scenario overrides, e.g. {'max_steps': 200}")
    steps: int = Field(200_000, ge=1, description="joint environment transitions in all (all "
                       "worlds together)")
    seed: int = 0
    n_worlds: int = Field(4, ge=1, le=4096, description="worlds stepped side by side")
    checkpoint_every: int = Field(20_000, ge=1, description="joint transitions between "
                                  "checkpoints")
    eval_episodes: int = Field(10, ge=1, le=10_000, description="deterministic evaluation "
                               "episodes at the end")
    warmup: Literal["random", "greedy"] = Field(
        "random", description="actions before learning starts: uniform random, or the scripted "
        "greedy controller plus Gaussian noise (a demonstration warm start of the buffers)")
    warmup_noise: float = Field(0.2, ge=0, le=2, description="noise std of the greedy warm-up")
    reward_scale: float = Field(1.0, gt=0, le=1e6, description="rewards are multiplied by "
                                "this before they enter the replay buffers (curves and "
                                "evaluations keep the true rewards)")
    approach_shaping: float = Field(
        0.0, ge=0, le=1e3, description="potential-based shaping of the buffer rewards, "
        "γΦ(s') − Φ(s) with Φ = −this × the distance (m) to the AUV's target (0: off); it "
        "leaves the optimal policy unchanged (curves and evaluations keep the true rewards)")
    sac: SACConfig = Field(default_factory=SACConfig)


def load_expert_config(source: str = "expert config", **fields: Any) -> ExpertConfig:
    """Validate fields as an ``ExpertConfig``; one-line ``ConfigError`` naming the field."""
    try:
        return ExpertConfig.model_validate(fields)
    except ValidationError as err:
        raise ConfigError(_one_line(err, source, ExpertConfig)) from None
