"""The prompts of the design loop and the extraction of candidate code from the answers.

The system message is the environment's abstraction (what an AUV observes, the per-step state a
reward may read, the scenario's constants), the objectives (Eq. 10 and its parts) and the rules
(signature, imports, output format). The user message asks for one candidate; from the second
round on it carries the reflection on the previous rounds: each candidate's verdict, the
statistics of its rewards and of its training, and the best reward so far. Every number is
printed with 4 significant digits so that a replay on the same machine asks the same question.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

from study.world.config import ScenarioConfig
from study.world.core import REWARD_TERMS, ObservationLayout
from study.world.rewards.state import STATE_FIELDS

SIGNATURE = "def reward(state: dict[str, numpy.ndarray]) -> numpy.ndarray"

def _g(value: float) -> str:
    return f"{value:.4g}"


def system_message(config: ScenarioConfig) -> str:
    layout = ObservationLayout.of(config)
    observation = "\n".join(  # the layout's own table of slots (study.world.core)
        f"- {name} (index {_index(getattr(layout, name))}): {text}"
        for name, _, text in ObservationLayout.slots())
    fields = "\n".join(f"- `{f.name}` {f.shape}, {f.unit}: {f.description}"
                       for f in STATE_FIELDS)
    profit, auv = config.profit, config.auv
    return f"""\
You design dense reward functions for multi-agent reinforcement learning.

## The task
{config.n_auvs} autonomous underwater vehicles (AUVs) repair the damaged sensor nodes of an
underwater network ({config.n_nodes} nodes in a {_g(config.width_m)} m x {_g(config.height_m)} m
region, ocean currents {"with vortices" if config.current.vortices else "without vortices"}).
A target allocator assigns each free AUV a damaged node every step; an AUV that ends a step
within {_g(config.nodes.repair_radius_m)} m of its damaged target holds station for
{_g(config.nodes.repair_time_s)} s and repairs it. Nodes also fail during the episode. An
episode lasts at most {config.max_steps} steps of {_g(config.dt_s)} s and ends early when
nothing is left to repair. Each AUV is its own learner (independent SAC) and chooses a speed and
a heading every step from its own observation of {layout.size} numbers in [-1, 1]:
{observation}

## The objectives
The trained team is scored by its net profit (Eq. 10), to be maximised:
  net_profit = {_g(profit.delta)} * repair_rate - {_g(profit.sigma)} * collisions_per_auv_summed
               - {_g(profit.omega_per_kj)} * energy_kJ
where repair_rate is the fraction of damaged nodes repaired, a collision is two AUVs closer
than {_g(auv.collision_distance_m)} m (AUVs should stay {_g(auv.safety_distance_m)} m apart),
and energy is the propulsion and hovering energy of all AUVs. Repairing early matters: the
damaged nodes' backlogs grow and nodes with full, slow buffers have the highest priority.

## What your reward reads
Write exactly this function: `{SIGNATURE}`.
It is called on a batch of T transitions at once and must return a float array of shape
[T, N] (N = {config.n_auvs}), one reward per AUV per transition, every value finite. `state`
holds these float64 arrays (values after the step unless stated):
{fields}

## Rules
- Only `import math` and `import numpy as np` are allowed; no other module, no file, network
  or process access, no `open`, `exec`, `eval`, `getattr`, `globals`, no names or attributes
  beginning with an underscore. The code runs in a sandbox with CPU, memory and time limits.
- Use vectorised numpy over the whole batch; do not loop over transitions.
- Keep rewards of order 1 per step; no printing.
- Answer with one short explanation and exactly one fenced ```python code block holding the
  complete module (imports, constants, `def reward(state)`)."""


def _index(where: Any) -> str:
    if isinstance(where, slice):
        return f"{where.start}-{where.stop - 1}"
    return str(where)


def user_message(round_index: int, candidate_index: int, candidates: int,
                 reflection: str) -> str:
    ask = (f"Write candidate {candidate_index + 1} of {candidates} of round {round_index + 1}. "
           "Make it differ from the other candidates in how it trades the objectives.")
    if not reflection:
        return ask
    return f"{reflection}\n\n{ask} Improve on the best reward so far, using the feedback above."


def build_messages(config: ScenarioConfig, round_index: int, candidate_index: int,
                   candidates: int, reflection: str) -> list[dict[str, str]]:
    return [{"role": "system", "content": system_message(config)},
            {"role": "user", "content": user_message(round_index, candidate_index, candidates,
                                                     reflection)}]


_FENCE = re.compile(r"```[ \t]*(?:python|py)?[ \t]*\n(.*?)```", re.DOTALL | re.IGNORECASE)


def extract_code(content: str) -> str | None:
    """The first fenced code block that defines ``reward`` (else the first block, else the
    whole answer if it defines ``reward``), or None."""
    blocks = [b.strip("\n") + "\n" for b in _FENCE.findall(content)]
    for block in blocks:
        if re.search(r"^def\s+reward\s*\(", block, re.MULTILINE):
            return block
    if blocks:
        return blocks[0]
    if re.search(r"^def\s+reward\s*\(", content, re.MULTILINE):
        return content.strip("\n") + "\n"
    return None


# ------------------------------------------------------------------------------ reflection

METRICS_SHOWN = ("net_profit", "repair_rate", "energy_kj", "collisions")


def reflection_text(results: Sequence[dict[str, Any]], best: dict[str, Any] | None) -> str:
    """Feedback on the candidates of the rounds so far (``loop.CandidateResult.to_dict()``)."""
    if not results:
        return ""
    lines = ["## Feedback on the previous candidates"]
    for result in results:
        head = f"### Round {result['round'] + 1}, candidate {result['candidate'] + 1}: "
        if result["verdict"] != "accepted":
            lines.append(head + f"REJECTED ({result['verdict']}): {result['reason']}")
            continue
        lines.append(head + f"net profit {_g(result['score'])}")
        lines.append(_evaluation_line(result["evaluation"]))
        probe = result["probe"]
        lines.append(f"- its reward per step on probe rollouts: mean {_g(probe['mean'])}, std "
                     f"{_g(probe['std'])}, min {_g(probe['min'])}, max {_g(probe['max'])}")
        correlations = ", ".join(f"{term} {_g(probe['correlation'][term])}"
                                 for term in REWARD_TERMS)
        lines.append(f"- its correlation with the paper's reward terms: {correlations}")
        training = result["training"]
        lines.append(f"- during training ({training['steps']} steps): its reward per step mean "
                     f"{_g(training['reward_mean'])}, std {_g(training['reward_std'])}; "
                     f"repairs {_g(training['repairs'])}, collisions "
                     f"{_g(training['collisions'])}, energy {_g(training['energy_kj'])} kJ")
    if best is not None:
        lines.append(f"### The best reward so far (round {best['round'] + 1}, candidate "
                     f"{best['candidate'] + 1}, net profit {_g(best['score'])}):")
        lines.append(f"```python\n{best['source']}```")
    return "\n".join(lines)


def _evaluation_line(evaluation: dict[str, float]) -> str:
    parts = ", ".join(f"{name} {_g(evaluation[name])}" for name in METRICS_SHOWN)
    return f"- evaluation of the trained policy: {parts}"
