"""The registry of designed rewards: named reward functions with the fixed signature.

Every designed reward is Python source defining

    def reward(state: dict[str, numpy.ndarray]) -> numpy.ndarray   # [T, N]

over the fields of ``study.world.rewards.state.STATE_FIELDS``. The default entry, ``paper``, is
the paper's final reward (Eqs. 15-19) written in that signature with the paper's weights and
this project's readings of it (docs/model.md): on real rollouts it equals the simulator's
built-in reward under the default ``[reward]`` settings (tested). The formula is written twice
by necessity (compiled in ``study.world.core``, and here as the source a sandbox runs and an
LLM reads); its constants once: the sources below are filled from ``RewardConfig`` and
``ProfitConfig``'s defaults.

A reward written by the design loop is loaded from the loop's output folder
(``load_designed_reward``) and registered under its name (``register_designed_reward``); the
study names a designed reward by that name and gets it from ``get_designed_reward``. Built-in
entries are project code (``trusted``) and may run in-process; anything else runs only in the
sandbox (``study.world.rewards.sandbox``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

from study.world.config import NodeConfig, ProfitConfig, RewardConfig, ScenarioConfig

DEFAULT_DESIGNED_REWARD = "paper"
DESIGNED_REWARD_FILE = "designed_reward.json"

_REWARD = RewardConfig()
_PROFIT = ProfitConfig()

# A built-in reward is keyed by its name and version (``reward_key``), not by its text: its
# comments can be reworded freely, and a change to what it computes bumps its version.

# R3 and R4 (Eqs. 17-18) as every built-in reward computes them: one text, shared.
_SAFETY_AND_APPROACH_WEIGHTS = f'''\
COLLISION_WEIGHT = {_REWARD.collision_weight!r}
PRIORITY_WEIGHT = {_REWARD.priority_weight!r}
PRIORITY_OFFSET_M = {_REWARD.priority_offset_m!r}
PRIORITY_RADIUS_M = {_REWARD.priority_radius_m!r}
'''
_SAFETY_AND_APPROACH_TERMS = '''\
    # R3 (Eq. 17) read as min(d, d_s)/d_s - 1, averaged over the other AUVs (inf: itself).
    distance = state["pair_distance"]
    safety = state["safety_distance_m"]
    closeness = (np.minimum(distance, safety) / safety - 1.0).sum(axis=2)
    r3 = COLLISION_WEIGHT * closeness / max(distance.shape[1] - 1, 1)
    # R4 (Eq. 18): 1/(D + o) within d_r of the target being approached.
    d = state["target_distance"]
    r4 = np.where(d <= PRIORITY_RADIUS_M, PRIORITY_WEIGHT / (d + PRIORITY_OFFSET_M), 0.0)
'''


def paper_reward_source(energy_weight: float = _REWARD.energy_weight) -> str:
    """The paper's final reward (Eqs. 15-19) as designed-reward source, with R1's weight
    ``energy_weight`` (the paper's: 2)."""
    return f'''\
import numpy as np

# The paper's weights (Eqs. 15-18) and the project's normalisations (docs/model.md).
ENERGY_WEIGHT = {energy_weight!r}
ENERGY_SCALE_J = {_REWARD.energy_scale_j!r}
REPAIR_WEIGHT = {_REWARD.repair_weight!r}
{_SAFETY_AND_APPROACH_WEIGHTS}

def reward(state):
    # R1 (Eq. 15): this step's energy, normalised to about one cruise step.
    r1 = -ENERGY_WEIGHT * state["energy_j"] / ENERGY_SCALE_J
    # R2 (Eq. 16): the team repair rate as a level, every step; the step that ends the
    # episode also pays the level of the steps it saved, so finishing never loses to loitering.
    mu = state["repair_rate"]
    r2 = REPAIR_WEIGHT * mu * (1.0 + state["terminated"] * state["steps_left"])
{_SAFETY_AND_APPROACH_TERMS}    return r1 + r2 + r3 + r4
'''


PAPER_REWARD_SOURCE = paper_reward_source()


@dataclass(frozen=True)
class DesignedReward:
    """A named reward function (``source`` defines ``reward(state)``) and where it came from."""

    name: str
    source: str
    description: str
    origin: str  # "built-in: ..." or "design loop: <log>, round r, candidate k"
    trusted: bool = False  # project code: may run in-process; never true for generated code

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.source.encode("utf-8")).hexdigest()

    def to_json(self) -> str:
        return json.dumps({**asdict(self), "trusted": False, "sha256": self.sha256}, indent=2)


_REGISTRY: dict[str, DesignedReward] = {}


def register_designed_reward(reward: DesignedReward, replace: bool = False) -> DesignedReward:
    if not replace and reward.name in _REGISTRY and _REGISTRY[reward.name] != reward:
        raise ValueError(f"a different designed reward is already registered as {reward.name!r}")
    _REGISTRY[reward.name] = reward
    return reward


def designed_reward_names() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def get_designed_reward(name: str = DEFAULT_DESIGNED_REWARD) -> DesignedReward:
    """The registered designed reward ``name``, or the one a design-loop folder or its
    ``designed_reward.json`` holds (registered on the way). KeyError names the choices."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    path = Path(name)
    if path.is_dir() or path.name == DESIGNED_REWARD_FILE:
        return register_designed_reward(load_designed_reward(path))
    raise KeyError(f"unknown designed reward {name!r}; registered: "
                   f"{', '.join(designed_reward_names())}, or a design-reward output folder")


# The version of each built-in reward, and the job key of each version (study.pipeline hashes
# it into every job that trains or records with the reward). Version 1's key is the SHA-256 of
# the reward's source as it was when versions began, so that every job trained before keeps its
# key; a later version's key is its name and number. tests/world/test_designed_reward_versions.py
# holds each version's rewards on a fixed rollout: change what a reward computes and it fails
# until the version here is bumped (and the new outputs recorded there).
BUILT_IN_VERSIONS: dict[str, int] = {}  # filled as the built-ins register, below
_VERSION_1_KEYS = {
    "net-profit-steps": "460b85964e618b54e15b3e414f21662661df1eff3a6a53b8591f1ff7cebc07b7",
    "net-profit-steps-cruise10": "bbf9cbd5a3e1295ff9b13656ade525134d4d2d94f1cd34bd62c843cac4f29c21",
    "net-profit-steps-cruise20": "f01d178707e6148725dc5b7b8a38d26455d07733e3b2f9d824a7382945d7ba7d",
    "net-profit-steps-cruise40": "c2a55fce98a75289962f9827ab57f6c55928dbc0444c1247205ee4879f9f1fc9",
    "net-profit-steps-energy10": "aa0d67c902d005203a7d37c70b3d4bfea770141ed0dcd6006035f5f95a1b28a9",
    "net-profit-steps-energy15": "d7ae576a549dcaaed77ac58debf9c891e55703e70bce3ac1c5184b618ca929bf",
    "net-profit-steps-energy20": "7bd7fecc38ae33703ed1d602d8155b114d438b8dcbcb1f5d903f294d3b03a4ba",
    "net-profit-steps-energy5": "3f0666a8d8563ec0da35abf6b1578f72fe1356ca0760eccad7f5c7203e7922ae",
    "net-profit-steps-speed10": "66f757dfe358beac6e83ddd3ef6f7a1b8fdab33a85bc234a9d6b67e3039a0d97",
    "net-profit-steps-speed20": "c274cc8d605f2a838390672a1ea5ddb6678dfd5d4f70e94b0a4b53aa39484ebf",
    "net-profit-steps-speed40": "84784704153a1b0462e869b2859ca1abfdf79c5977c0f350ea4ec5bc115625b5",
    "net-profit-steps-speed40-above1.25":
        "de40adc37e8059ca207f64273f26e923a72bb839e95750abe4512f9201d5bcc8",
    "net-profit-steps-speed40-above1.5":
        "647aab8bbe0fb8c9b10aae4ae93081339b5b7656af43b8fc6eaf7768655923fa",
    "net-profit-steps-speed40-deadline":
        "24b8f9f357c43d9a66f76d9be9dca8c4c93d4608267fa3b1708da7fedf4e8b7e",
    "paper-light-energy": "2add53c0b1ed47cfc3130f99d99b9f8469caf00c9bb2a8fdcbcbf4905c4cd159",
}


def reward_key(name: str) -> str:
    """What a study job's key records of the designed reward ``name``: a built-in's version
    key, or the SHA-256 of any other reward's source (a design-loop reward: its text is all
    there is)."""
    reward = get_designed_reward(name)
    version = BUILT_IN_VERSIONS.get(name) if reward.trusted else None
    if version is None:
        return reward.sha256
    if version == 1 and name in _VERSION_1_KEYS:
        return _VERSION_1_KEYS[name]
    return hashlib.sha256(f"{name} version {version}".encode()).hexdigest()


def _built_in(reward: DesignedReward, version: int = 1) -> None:
    """Register a built-in (project code, trusted) reward at ``version``."""
    register_designed_reward(reward)
    BUILT_IN_VERSIONS[reward.name] = version


def load_designed_reward(path: Path) -> DesignedReward:
    """Read the reward a design run wrote (its folder, or the JSON file itself). The file's
    SHA-256 of the source is checked; a loaded reward is never trusted."""
    path = Path(path)
    file = path / DESIGNED_REWARD_FILE if path.is_dir() else path
    try:
        data = json.loads(file.read_text(encoding="utf-8"))
        reward = DesignedReward(name=str(data["name"]), source=str(data["source"]),
                                description=str(data["description"]),
                                origin=str(data["origin"]), trusted=False)
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise KeyError(f"{file}: not a designed reward file ({err})") from None
    if data.get("sha256") != reward.sha256:
        raise KeyError(f"{file}: the source does not match its sha256")
    return reward


_built_in(DesignedReward(
    name=DEFAULT_DESIGNED_REWARD, source=PAPER_REWARD_SOURCE,
    description="the paper's final reward, Eqs. 15-19: energy, team repair rate (level), "
                "safety distance, approach to the target",
    origin="built-in: the paper's Eqs. 15-19 with this project's readings",
    trusted=True,
))

# The paper's reward with a tenth of its energy weight. Under the paper's weight a repair is worth
# less, once discounted, than the energy of flying to it, so SAC learns to stand still
# (docs/model.md, "Why the expert trains with a lighter energy weight"); the study presets
# train with this one. Evaluation and Table I keep the simulator's own reward either way.
LIGHT_ENERGY_REWARD = "paper-light-energy"
_built_in(DesignedReward(
    name=LIGHT_ENERGY_REWARD,
    source=paper_reward_source(energy_weight=_REWARD.energy_weight / 10),
    description="Eqs. 15-19 with the energy weight 0.2 instead of the paper's 2",
    origin="built-in: the paper's Eqs. 15-19, energy weight lowered after measuring "
           "(docs/model.md)",
    trusted=True,
))

# Eq. 10's net profit paid as it accrues, for training. The paper's R2 pays the team's repair
# *level* every step, so a critic must fit values of 5·μ/(1 − γ) ≈ 10³ that depend on μ, which
# no AUV observes, and the finishing bonus (the level of the steps saved) reaches 10³-10⁴ in one
# step: the few units by which one action beats another drown in that. Paying each gain of the
# repair rate once, at Eq. 10's prices ×10, keeps what a repair is worth and removes both.
NET_PROFIT_STEPS_REWARD = "net-profit-steps"


def net_profit_steps_source(omega_per_kj: float = _PROFIT.omega_per_kj,
                            cruise_knee: tuple[float, float, float] | None = None,
                            speed_knee: tuple[float, float, float] | None = None,
                            deadline_repair_s: float | None = None) -> str:
    """Eq. 10's net profit paid as it accrues (×10), plus R3 and R4, with the energy price
    ``omega_per_kj`` (Eq. 10's ω: 0.1 per kJ). ``cruise_knee`` = (speed m/s, its energy in J
    per step, factor): a step's energy up to the knee at ω, above it at factor × ω.
    ``speed_knee`` = (speed m/s, J per step per (m/s)³, factor): Eq. 10's energy, plus
    (factor − 1) × ω for the still-water energy of the ground speed above the knee. With
    ``deadline_repair_s`` (a node's repair time, s) the speed knee rises to the speed that
    still reaches the AUV's target and repairs it before the time limit."""
    if cruise_knee is not None and speed_knee is not None:
        raise ValueError("a cruise knee or a speed knee, not both")
    if deadline_repair_s is not None and speed_knee is None:
        raise ValueError("a deadline moves the speed knee: give one")
    energy, knee = 'state["energy_j"]', ""
    if speed_knee is not None:
        speed, joules_per_mps3, factor = speed_knee
        knee = (f"# Ground speed above a cruise at {speed!r} m/s pays, on top of the energy, "
                f"(ABOVE_KNEE − 1) × ω\n# for the still-water energy of the excess (Eqs. 3-8: "
                f"∝ v³): speeding costs more than it\n# does; fighting or riding a current "
                f"costs what it does.\nCRUISE_MPS = {speed!r}\n"
                f"STILL_WATER_J_PER_MPS3 = {joules_per_mps3!r}  # J per step\n"
                f"ABOVE_KNEE = {factor!r}\n")
        cruise = "CRUISE_MPS"
        if deadline_repair_s is not None:
            knee += (f"# Near the time limit the knee rises to the speed that still reaches "
                     f"the target and\n# repairs it in the time left: a late failure is "
                     f"worth the dash (Eq. 10 pays it).\nREPAIR_TIME_S = "
                     f"{deadline_repair_s!r}\n")
            cruise = "knee_mps"
        energy = ('(state["energy_j"] + (ABOVE_KNEE - 1) * STILL_WATER_J_PER_MPS3\n'
                  + ' ' * 44 + f'* np.maximum(state["speed_mps"] ** 3 - {cruise} ** 3, 0.0))')
    if cruise_knee is not None:
        speed, knee_j, factor = cruise_knee
        knee = (f"# A step's energy above a cruise at {speed!r} m/s through still water "
                f"(Eqs. 3-8) is priced\n# ABOVE_KNEE × ω, below it at Eq. 10's own price: "
                f"speeding costs more than it does,\n# crawling earns no more than it does.\n"
                f"KNEE_J = {knee_j!r}  # J per step\nABOVE_KNEE = {factor!r}\n")
        energy = ('(np.minimum(state["energy_j"], KNEE_J)\n' + ' ' * 44
                  + '+ ABOVE_KNEE * np.maximum(state["energy_j"] - KNEE_J, 0.0))')
    deadline = "" if deadline_repair_s is None else (
        '    # The speed that reaches the target with its repair time to spare (none: cruise).\n'
        '    time_to_go_s = np.maximum(state["steps_left"] * state["dt_s"] - REPAIR_TIME_S,\n'
        '                              state["dt_s"])\n'
        '    needed_mps = np.where(np.isfinite(state["target_distance"]),\n'
        '                          state["target_distance"] / time_to_go_s, 0.0)\n'
        '    knee_mps = np.maximum(CRUISE_MPS, needed_mps)\n')
    return f'''\
import numpy as np

# Eq. 10's prices (docs/model.md), ×10 so that a step's terms are O(0.1-10); the paper's
# weights of R3 and R4.
SCALE = 10.0
DELTA = {_PROFIT.delta!r}  # per unit of team repair rate
OMEGA_PER_KJ = {omega_per_kj!r}  # per kJ of energy
SIGMA = {_PROFIT.sigma!r}  # per collision
{knee}{_SAFETY_AND_APPROACH_WEIGHTS}

def reward(state):
{deadline}    # The team's repair-rate gain this step, paid to every AUV (R2's team reading); a drop
    # from a new failure is nobody's doing and pays nothing.
    gain = np.maximum(state["repair_rate"] - state["repair_rate_previous"], 0.0)
    profit = (DELTA * gain - OMEGA_PER_KJ * {energy} / 1000.0
              - SIGMA * state["new_collisions"])
{_SAFETY_AND_APPROACH_TERMS}    return SCALE * profit + r3 + r4
'''


NET_PROFIT_STEPS_SOURCE = net_profit_steps_source()
_built_in(DesignedReward(
    name=NET_PROFIT_STEPS_REWARD,
    source=NET_PROFIT_STEPS_SOURCE,
    description="Eq. 10's net profit paid as it accrues, ×10 (the team's repair-rate gains, "
                "energy, collisions), plus the paper's R3 and R4",
    origin="built-in: the paper's Eq. 10 and Eqs. 17-18, measured (docs/model.md)",
    trusted=True,
))

# The same with energy priced K times Eq. 10's ω in training, K in THRIFT_FACTORS. Under the
# discount (γ = 0.995) and the approach shaping, which both pay for arriving sooner, the expert
# trained at Eq. 10's own price flies at full speed; a dearer energy slows it down, at the risk
# of repairs missed by the time limit (docs/experiment-log.md, "Thrift", measures each K).
THRIFT_FACTORS = (5, 10, 15, 20)
for _factor in THRIFT_FACTORS:
    _built_in(DesignedReward(
        name=f"{NET_PROFIT_STEPS_REWARD}-energy{_factor}",
        source=net_profit_steps_source(_PROFIT.omega_per_kj * _factor),
        description=f"{NET_PROFIT_STEPS_REWARD} with energy priced {_factor}× Eq. 10's ω",
        origin="built-in: the paper's Eq. 10 with a dearer energy, measured (docs/model.md)",
        trusted=True,
    ))


# Energy priced at Eq. 10's ω up to the energy of a 1 m/s cruise, and K × ω above it, K in
# CRUISE_FACTORS. A uniformly dearer price (above) also pays for crawling: in turbulent water
# the energy×20 expert drifted with the current and missed repairs. 1 m/s is the cruise at
# which the greedy controller scores best in both quick scenarios (docs/experiment-log.md,
# "Thrift").
# Above the knee a step's charge grows by 3·0.01225·K·v² per m/s (×10 scale), against the
# approach shaping's 1 per m/s: K = 20 still pays to fly at ≈ 1.17 m/s, K = 40 puts the
# best speed at the knee itself.
CRUISE_SPEED_MPS = 1.0
CRUISE_FACTORS = (10, 20, 40)


def cruise_step_energy_j(speed_mps: float = CRUISE_SPEED_MPS) -> float:
    """The energy (J) of one step at ``speed_mps`` through still water, for the default AUV and
    time step (Eqs. 3-8: P = ½ρC_dS·v³/η)."""
    from study.world.energy import power_w

    scenario = ScenarioConfig()
    return float(power_w(speed_mps, scenario.energy)) * scenario.dt_s


def _register_speed_price(factor: int, cruise_mps: float, name: str,
                          deadline: bool = False) -> None:
    repair_s = NodeConfig().repair_time_s if deadline else None
    _built_in(DesignedReward(
        name=name,
        source=net_profit_steps_source(speed_knee=(cruise_mps,
                                                   round(cruise_step_energy_j(1.0), 4), factor),
                                       deadline_repair_s=repair_s),
        description=f"{NET_PROFIT_STEPS_REWARD} with ground speed above a {cruise_mps} m/s "
                    f"cruise charged {factor}× Eq. 10's ω for its still-water energy"
                    + (", the knee raised to the speed the time left asks" if deadline else ""),
        origin="built-in: the paper's Eq. 10 with a dearer speed above a cruise, measured "
               "(docs/model.md)",
        trusted=True,
    ))


# The same price on the ground speed alone ("-speedK"): as "-cruiseK", in turbulent water, the
# energy of holding a course against the current was priced as speeding is, and the expert
# drifted again. The speed's still-water energy is J per step per (m/s)³: the energy at 1 m/s.
for _factor in CRUISE_FACTORS:
    _built_in(DesignedReward(
        name=f"{NET_PROFIT_STEPS_REWARD}-cruise{_factor}",
        source=net_profit_steps_source(cruise_knee=(CRUISE_SPEED_MPS,
                                                    round(cruise_step_energy_j(), 4), _factor)),
        description=f"{NET_PROFIT_STEPS_REWARD} with a step's energy above a {CRUISE_SPEED_MPS} "
                    f"m/s cruise priced {_factor}× Eq. 10's ω",
        origin="built-in: the paper's Eq. 10 with a dearer energy above a cruise, measured "
               "(docs/model.md)",
        trusted=True,
    ))
    _register_speed_price(_factor, CRUISE_SPEED_MPS, f"{NET_PROFIT_STEPS_REWARD}-speed{_factor}")


# A knee a little above the best cruise: the learned path is less direct than the
# controller's straight line, so the expert keeps some speed in hand for the time limit.
FAST_CRUISE_SPEEDS_MPS = (1.25, 1.5)
for _cruise in FAST_CRUISE_SPEEDS_MPS:
    _register_speed_price(40, _cruise, f"{NET_PROFIT_STEPS_REWARD}-speed40-above{_cruise}")
# The knee raised near the time limit: a node that fails late is reached at the speed its
# deadline asks, priced at Eq. 10's own ω, rather than missed.
_register_speed_price(40, CRUISE_SPEED_MPS, f"{NET_PROFIT_STEPS_REWARD}-speed40-deadline",
                      deadline=True)
