"""Multi-AUV underwater node repair: a PettingZoo ``ParallelEnv`` (environment card).

N AUVs repair damaged sensor nodes of an underwater network in a region with ocean currents,
after Sections II-III of "Advanced Framework for Underwater Node Repair via Multi-AUV Based on
Multi-Agent Offline Reinforcement Learning". This class is a thin view over the batched core
(``study.world.core.NodeRepairCore``) with one world; it adds no dynamics of its own.

| Property          | Value                                                                      |
|-------------------|----------------------------------------------------------------------------|
| Agents            | ``auv_0`` … ``auv_{N-1}`` (N = ``n_auvs``, 1-16 = ``MAX_AUVS``; default 2) |
| Action space      | ``Box(-1, 1, (2,), float32)``, a commanded *ground* velocity; by default   |
|                   | (``auv.action_mode="polar"``) speed ``(a0+1)/2·(v_max−v_min)+v_min``,      |
|                   | heading ``a1·π``; ``"cartesian"``: ``(a0, a1)·v_max``, norm ≤ v_max        |
|                   | (v5, ``auv.assignment="scores"``: then K scores, ``Box(-1, 1, (2 + K,))``) |
| Observation space | ``Box(-1, 1, (19 + 2(N−1),), float32)``, local to the AUV, see below       |
|                   | (v5, ``auv.assignment="scores"``: then K candidate rows of 9, ``+ 9K``)    |
| Reward            | R1 + R2 + R3 + R4 of Eqs. 15-18, terms in ``info["reward_terms"]``        |
| Episode end       | terminated: no damaged node and no failure pending; truncated: time limit |
| Creation          | ``study.world.env.parallel_env(scenario="calm", **overrides)``            |

**Observation** of AUV j (``study.world.core.ObservationLayout``), each entry clipped to [-1, 1]
(the rows are checked against the layout by tests/world/test_layout_card.py):

| Index       | Slot                 | Value                                                 |
|-------------|----------------------|-------------------------------------------------------|
| ``[0:2]``   | ``position``         | own position, 2x/W − 1 and 2y/H − 1                   |
| ``[2:4]``   | ``velocity``         | own ground velocity / v_max                           |
| ``[4:6]``   | ``current``          | the current at its position / v_max                   |
| ``[6:8]``   | ``target_offset``    | offset to its target node / region diagonal           |
| ``[8]``     | ``has_target``       | 1 if a target is assigned                             |
| ``[9]``     | ``target_backlog``   | the target's backlog fraction 1 − θ/θ_max             |
| ``[10]``    | ``target_deficit``   | the target's transmission deficit 1 − ℓ/ℓ_max         |
| ``[11]``    | ``repairing``        | 1 while holding station to repair                     |
| ``[12]``    | ``repair_progress``  | fraction of the repair time done                      |
| ``[13]``    | ``near_border``      | 1 within the border margin                            |
| ``[14]``    | ``damaged_fraction`` | fraction of nodes damaged                             |
| ``[15]``    | ``time_left``        | fraction of the episode left                          |
| ``[16:18]`` | ``target_direction`` | unit vector towards the target                        |
| ``[18]``    | ``target_distance``  | its distance / the approach radius d_r of Eq. 18, ≤ 1 |
| ``[19:]``   | ``others_start``     | the other AUVs' offsets / diagonal, 2 each, in order  |
|             |                      | (``auv.others_offsets="squashed"``: / (d + d_s))      |

Every ``target_*`` slot and ``has_target`` are 0 without a target; d_r is 30 m by default.

**Target allocation.** Each step every free AUV is assigned one damaged node, each node at most
one AUV, maximising the summed repair priority of Eq. 2 (Eqs. 12-13); the allocator is chosen
by the scenario's ``allocator`` field. An AUV that ends a step within the repair radius of its
damaged target holds station (its action is ignored) for the repair time, then the node is
repaired and counted for that AUV.

**Learned assignment (v5, ``auv.assignment="scores"``).** The AUVs choose, the allocator keeps
the choice within Eqs. 12-13. Each free AUV observes K = ``auv.candidates`` candidate nodes
(row 0 its current target if it has one, then the open nodes of highest Eq. 2 priority for it;
``study.world.core.CANDIDATE_SLOTS``), and its action's numbers 2 … 2+K−1 score them. At the
start of the step the allocator turns the team's scores into an assignment (a node only for
an AUV that lists it; as many pairs as possible, the highest scores first with the greedy
allocator), and then the AUVs move, the motion read in the frame of the target just chosen
(scores need ``auv.action_frame="target"``). Each candidate row: ``valid`` (1), ``direction``
(2, unit vector to the node), ``distance`` (/ diagonal), ``priority`` (Eq. 2's Q for this AUV
as Q/(1+|Q|)), ``backlog``, ``deficit``, ``claimed`` (1 if another AUV has it as its target),
``nearest_other`` (the nearest other free AUV's distance to it / diagonal); an empty row is
zeros. The greedy controller scoring each row by its ``priority`` flies the allocator mode's
episodes (tests/world/test_score_assignment.py).

**Info** of each agent at every step: ``energy_j`` (joules spent this step), ``reward_terms``
(``energy``, ``repair``, ``collision``, ``priority``), ``repaired`` (nodes this AUV has repaired),
``collisions`` (its collision events so far), ``target`` (node index or −1), ``position`` (m),
``velocity`` (ground, m/s). The step that ends the episode adds ``episode``: the metrics of
``study.world.metrics`` (team ``repair_rate``, ``energy_kj``, ``collisions``, ``net_profit``,
``cumulative_reward``, and this AUV's own share of each).

**Arguments.** ``scenario``: a preset name (``calm``, ``turbulent``), a TOML path or a
``ScenarioConfig``; any keyword overrides a field (``n_auvs=4``, ``nodes__repair_time_s=10``,
``energy={"drag_law": "paper_literal"}``).

**Version history.** v0: first release; ``auv.action_mode="cartesian"`` added (the default,
``polar``, is the first release's mapping). v1: the observation gains the target's direction
and its distance at the approach scale (``[16:19]``; the other AUVs' offsets move from ``[16:]``
to ``[19:]``): with the offset / diagonal alone, the last 6 m of an approach spanned ±0.02 of
the input and the learned experts headed only loosely for their targets. v2:
``auv.action_frame="target"`` added (the default, ``"world"``, is v1's): an action's direction
is then read in the frame whose x axis points at the AUV's target (the observation's
``target_direction``; the world frame without a target), so heading straight for the target
is one constant action and the speed along the way one number (docs/experiment-log.md, "Thrift").
v3: ``auv.others_offsets="squashed"`` added (the default, ``"diagonal"``, is v1's): each other
AUV's offset is divided by d + d_s (its distance plus the safety distance of Eq. 17), a vector
of length d / (d + d_s), so the 5-10 m between a collision and the safety distance span 0.33-0.5
of the input where the diagonal scale gives 0.018-0.035 (the learned experts flew into AUVs
holding station to repair: docs/experiment-log.md, "Thrift"). v4: ``auv.idle="hold"`` added (the
default, ``"free"``, is v3's): an AUV without a target holds station, its action ignored, as
while repairing. The learned experts never met an idle AUV in training (nothing was left to
repair before their budget ran out), so what they did without a target was an untrained guess:
they drifted at 0.1-0.8 m/s and met the next failure further away than a stop would have left
them (docs/experiment-log.md, "Idle AUVs"). v5: ``auv.assignment="scores"`` added (the default,
``"allocator"``, is v4's): the AUVs' scores pick the targets (above). In v4 the allocator
decided every step which node each AUV went to, so a learner could only choose its speed and
path; the plan's lead over the greedy controller on the hard scenarios comes from which node
each AUV visits and when, the choice Eq. 11 optimises over β (docs/model.md, "The learned
assignment"). v6: ``auv.reassign="when_free"`` added (the default, ``"every_step"``, is v5's):
under scores an AUV on its way keeps its node, and its scores choose only while it has no
target (at the start, after its repair). In v5 the LNS plan kept its row 0 on 98% of its steps,
and the learners trained on it kept it on all of them, missing the 2% where the plan changes
its mind (docs/experiment-log.md, "Where the learners leave the plan"); with a choice only
where one is due, no mid-way switch can be taken by mistake, and none is left to miss. On
validation episodes it did not pay: the plan lost more than the learners gained (no preset
uses it; docs/experiment-log.md, "A choice only where one is due").
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from study.world.config import ScenarioConfig, load_scenario
from study.world.core import REWARD_TERMS, SPACE_BOUNDS, NodeRepairCore
from study.world.metrics import episode_metrics


class NodeRepairParallelEnv(ParallelEnv):
    """The node-repair world for N AUVs, one world of the batched core."""

    metadata: ClassVar[dict[str, Any]] = {
        "name": "node_repair_v1",
        "render_modes": [],
        "is_parallelizable": True,
    }

    def __init__(self, config: ScenarioConfig) -> None:
        self.config = config
        self.core = NodeRepairCore(config, batch_size=1)
        self.possible_agents = [f"auv_{j}" for j in range(config.n_auvs)]
        self.agents: list[str] = []
        self.render_mode = None
        obs_dim = self.core.layout.size
        # PettingZoo requires the same space object on every call: build them once.
        self._observation_spaces = {
            a: spaces.Box(*SPACE_BOUNDS, (obs_dim,), np.float32) for a in self.possible_agents
        }
        self._action_spaces = {
            a: spaces.Box(*SPACE_BOUNDS, (self.core.action_size,), np.float32)
            for a in self.possible_agents
        }
        self._actions = np.zeros((1, config.n_auvs, self.core.action_size))
        self._last_observations = np.zeros((config.n_auvs, obs_dim), dtype=np.float32)
        self.np_random = np.random.default_rng()

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        observations = self.core.reset([self.np_random])[0]
        self._last_observations = observations
        self.agents = list(self.possible_agents)
        infos = self._infos(None, np.zeros((1, self.config.n_auvs)))
        return dict(zip(self.agents, observations, strict=True)), infos

    def step(self, actions: dict[str, np.ndarray]) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        if not self.agents:
            raise RuntimeError("step() called on a finished episode: call reset() first")
        for j, agent in enumerate(self.possible_agents):
            self._actions[0, j] = actions[agent]
        out = self.core.step(self._actions)
        self._last_observations = out.observations[0]
        agents = self.agents
        observations = dict(zip(agents, out.observations[0], strict=True))
        rewards = dict(zip(agents, out.rewards[0].tolist(), strict=True))
        terminated = bool(out.terminated[0])
        truncated = bool(out.truncated[0])
        terminations = dict.fromkeys(agents, terminated)
        truncations = dict.fromkeys(agents, truncated)
        infos = self._infos(out.reward_terms, out.energy_j)
        if terminated or truncated:
            self._add_episode_metrics(infos)
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def _infos(
        self, terms: dict[str, np.ndarray] | None, energy_j: np.ndarray
    ) -> dict[str, dict[str, Any]]:
        core = self.core
        n = self.config.n_auvs
        if terms is None:  # at reset nothing has been earned yet
            term_lists = {name: [0.0] * n for name in REWARD_TERMS}
        else:
            term_lists = {name: values[0].tolist() for name, values in terms.items()}
        energy = energy_j[0].tolist()
        repaired = core.repaired[0].tolist()
        collisions = core.collisions[0].tolist()
        target = core.target[0].tolist()
        return {
            agent: {
                "energy_j": energy[j],
                "reward_terms": {name: values[j] for name, values in term_lists.items()},
                "repaired": repaired[j],
                "collisions": collisions[j],
                "target": target[j],
                "position": core.position[0, j].copy(),
                "velocity": core.velocity[0, j].copy(),
            }
            for j, agent in enumerate(self.possible_agents)
        }

    def _add_episode_metrics(self, infos: dict[str, dict[str, Any]]) -> None:
        metrics = episode_metrics(self.core)
        for j, agent in enumerate(self.possible_agents):
            episode: dict[str, float] = {}
            for name, values in metrics.items():
                row = values[0]
                episode[name] = float(row[j]) if np.ndim(row) else float(row)
            infos[agent]["episode"] = episode

    def state(self) -> np.ndarray:
        """Global state: every AUV's latest observation, concatenated in agent order."""
        return self._last_observations.reshape(-1).copy()

    def close(self) -> None:
        pass


def parallel_env(
    scenario: str | Path | ScenarioConfig = "calm", **overrides: Any
) -> NodeRepairParallelEnv:
    """Create the node-repair ``ParallelEnv`` from a preset, a TOML path or a config."""
    return NodeRepairParallelEnv(load_scenario(scenario, **overrides))
