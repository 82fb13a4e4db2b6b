"""Eq. 10 worked out by hand: P_r = Σ_j (δ μ_j − σ C_j) − Σ_j ω G_j, with G_j in kJ.

Two AUVs play a six-step episode in still water whose every number follows from the scenario's
constants: their energies (propulsion k‖v‖³ and a hotel load), one repair and two collisions.
Every weight of the net profit is non-zero, so each term shows. Then the metrics of a core
whose state is set by hand, and ``net_profit`` on arrays.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from study.world.config import ProfitConfig, load_scenario
from study.world.core import NodeRepairCore
from study.world.metrics import METRIC_NAMES, episode_metrics, net_profit
from tests.worlds import action_for, placed_core

DELTA, SIGMA, OMEGA = 80.0, 3.0, 40.0  # δ per unit of repair rate, σ per collision, ω per kJ
HOTEL_W = 10.0

# k of P = k‖v‖³ for the default REMUS-100-class AUV: ½ ρ C_d S / η
#   = 0.5 · 1025 · 0.42 · 0.0284 / 0.5 = 12.2262 W/(m/s)³
K = 12.2262
CRUISE_J = K * 2.0**3 + HOTEL_W  # one 1 s step at 2 m/s: 97.8096 + 10 = 107.8096 J
HOLD_J = HOTEL_W  # one 1 s step holding still (or hovering) in still water: 10 J


def scenario():
    return load_scenario(
        "calm", n_auvs=2, n_nodes=3, max_steps=6, dt_s=1.0,
        nodes__failure_rate_per_s=0.0, nodes__repair_time_s=2.0,
        energy__hotel_power_w=HOTEL_W,
        profit__delta=DELTA, profit__sigma=SIGMA, profit__omega_per_kj=OMEGA)


def play_the_episode():
    """AUV 0 starts 4 m from node 0, inside the 6 m repair radius; AUV 1 starts 6 m from AUV 0
    (the collision distance is 5 m) and bounces: 2 m towards it, back, towards it again, then
    holds. Every node is damaged, with the same backlog and rates, so the allocator goes by
    distance alone: AUV 0 takes node 0."""
    config = scenario()
    assert config.auv.collision_distance_m == 5.0 and config.nodes.repair_radius_m == 6.0
    assert config.energy.drag_law == "physical"
    core = placed_core(config, [(60.0, 104.0), (60.0, 110.0)],
                       [(60.0, 100.0), (140.0, 100.0), (100.0, 20.0)], [True, True, True])
    core.state.backlog[0] = 1000.0
    core.state.arrival_rate[0] = 5.0
    core.state.severity[0] = 0.2
    core.refresh()
    assert core.target[0, 0] == 0
    hold = action_for(config, 0.0, 0.0)
    down, up = action_for(config, 2.0, -math.pi / 2), action_for(config, 2.0, math.pi / 2)
    step_energy = []
    for auv1 in (down, up, down, hold, hold, hold):
        out = core.step(np.stack([hold, auv1])[None])
        step_energy.append(out.energy_j[0])
    assert out.truncated[0] and not out.terminated[0]
    return core, np.array(step_energy)


def test_eq10_on_a_played_episode_by_hand():
    core, step_energy = play_the_episode()
    # AUV 0: step 1 holds still (10 J, travelling) and ends inside the radius: the repair
    # starts; steps 2-3 hover (10 J each) and the repair of 2 s is done; steps 4-6 hold (10 J).
    # AUV 1: three moves at 2 m/s (107.8096 J each), then three steps holding (10 J each).
    np.testing.assert_allclose(step_energy[:, 0], [HOLD_J] * 6, rtol=1e-12)
    np.testing.assert_allclose(step_energy[:, 1], [CRUISE_J] * 3 + [HOLD_J] * 3, rtol=1e-12)
    g_j = np.array([6 * HOLD_J, 3 * CRUISE_J + 3 * HOLD_J])  # [60, 353.4288] J
    np.testing.assert_allclose(g_j, [60.0, 353.4288], rtol=1e-12)
    # μ_j: AUV 0 repaired 1 of the 3 damaged nodes, AUV 1 none.
    # C_j: at 4 m after steps 1 and 3, at 6 m after step 2: two approaches, each AUV in both.
    # P_r = δ (1/3 + 0) − σ (2 + 2) − ω (0.06 + 0.3534288)
    #     = 26.6666… − 12 − 16.537152 = −1.8704853…
    expected = DELTA / 3.0 - SIGMA * 4 - OMEGA * (60.0 + 353.4288) / 1000.0
    assert expected == pytest.approx(-1.870485333, abs=1e-8)

    metrics = episode_metrics(core)
    assert metrics["net_profit"][0] == pytest.approx(expected, rel=1e-12)
    assert metrics["repair_rate"][0] == pytest.approx(1 / 3, rel=1e-12)
    assert metrics["energy_kj"][0] == pytest.approx(0.4134288, rel=1e-12)
    assert metrics["collisions"][0] == 2.0
    assert metrics["nodes_to_repair"][0] == 3 and metrics["nodes_repaired"][0] == 1
    assert metrics["steps"][0] == 6
    np.testing.assert_allclose(metrics["repair_rate_per_auv"][0], [1 / 3, 0.0], rtol=1e-12)
    np.testing.assert_allclose(metrics["energy_j_per_auv"][0], g_j, rtol=1e-12)
    np.testing.assert_allclose(metrics["hover_energy_j_per_auv"][0], [2 * HOLD_J, 0.0],
                               rtol=1e-12)
    np.testing.assert_array_equal(metrics["collisions_per_auv"][0], [2, 2])


def set_state_core():
    """Two worlds whose end-of-episode state is written by hand."""
    core = NodeRepairCore(scenario(), batch_size=2)
    core.reset([0, 1])
    s = core.state
    s.to_repair[:] = [4, 5]
    s.repaired[:] = [[2, 1], [0, 3]]
    s.collisions[:] = [[1, 1], [2, 2]]
    s.energy_nav[:] = [[30_000.0, 12_000.0], [8_000.0, 40_000.0]]
    s.energy_hover[:] = [[6_000.0, 2_000.0], [0.0, 4_000.0]]
    s.episode_return[:] = [[1.5, -2.0], [0.0, 4.0]]
    s.t[:] = [120, 300]
    return core


def test_eq10_on_a_state_set_by_hand():
    metrics = episode_metrics(set_state_core())
    # World 0: μ = (2/4, 1/4), C = (1, 1), G = (36, 14) kJ
    #   P_r = 80 · 0.75 − 3 · 2 − 40 · 50 = 60 − 6 − 2000 = −1946
    # World 1: μ = (0, 3/5), C = (2, 2), G = (8, 44) kJ
    #   P_r = 80 · 0.6 − 3 · 4 − 40 · 52 = 48 − 12 − 2080 = −2044
    np.testing.assert_allclose(metrics["net_profit"], [-1946.0, -2044.0], rtol=1e-12)
    np.testing.assert_allclose(metrics["repair_rate"], [0.75, 0.6], rtol=1e-12)
    np.testing.assert_allclose(metrics["repair_rate_per_auv"], [[0.5, 0.25], [0.0, 0.6]],
                               rtol=1e-12)
    np.testing.assert_allclose(metrics["energy_kj"], [50.0, 52.0], rtol=1e-12)
    np.testing.assert_allclose(metrics["energy_j_per_auv"], [[36_000, 14_000], [8_000, 44_000]])
    np.testing.assert_allclose(metrics["hover_energy_j_per_auv"], [[6_000, 2_000], [0, 4_000]])
    np.testing.assert_allclose(metrics["collisions"], [1.0, 2.0])  # each event counts twice
    np.testing.assert_array_equal(metrics["collisions_per_auv"], [[1, 1], [2, 2]])
    np.testing.assert_allclose(metrics["cumulative_reward"], [-0.25, 2.0])  # mean over AUVs
    np.testing.assert_allclose(metrics["return_per_auv"], [[1.5, -2.0], [0.0, 4.0]])
    np.testing.assert_array_equal(metrics["nodes_to_repair"], [4, 5])
    np.testing.assert_array_equal(metrics["nodes_repaired"], [3, 3])
    np.testing.assert_array_equal(metrics["steps"], [120, 300])
    assert set(METRIC_NAMES) <= set(metrics)


def test_the_metrics_are_copies_not_views_of_the_core():
    core = set_state_core()
    metrics = episode_metrics(core)
    for key in ("nodes_to_repair", "steps", "energy_j_per_auv", "hover_energy_j_per_auv",
                "collisions_per_auv", "return_per_auv"):
        metrics[key][...] = -7
    assert core.to_repair.tolist() == [4, 5] and core.t.tolist() == [120, 300]
    assert core.energy_nav[0, 0] == 30_000.0 and core.energy_hover[1, 1] == 4_000.0
    assert core.collisions[0].tolist() == [1, 1] and core.episode_return[1, 1] == 4.0


def test_nothing_to_repair_is_a_repair_rate_of_zero():
    core = set_state_core()
    core.state.to_repair[:] = 0
    core.state.repaired[:] = 0
    metrics = episode_metrics(core)
    np.testing.assert_array_equal(metrics["repair_rate"], [0.0, 0.0])
    # Only the collisions and the energy are left: −3 · 2 − 40 · 50 and −3 · 4 − 40 · 52.
    np.testing.assert_allclose(metrics["net_profit"], [-2006.0, -2092.0], rtol=1e-12)


def test_net_profit_sums_over_the_last_axis_only():
    profit = ProfitConfig(delta=10.0, sigma=2.0, omega_per_kj=0.5)
    mu = np.array([[[0.5, 0.25, 0.0]], [[0.0, 0.0, 1.0]]])  # [2, 1, 3 AUVs]
    collisions = np.array([[[1, 0, 1]], [[0, 0, 0]]])
    energy_j = np.array([[[2_000.0, 4_000.0, 0.0]], [[1_000.0, 0.0, 500.0]]])
    # [0]: 10 · 0.75 − 2 · 2 − 0.5 · 6 = 7.5 − 4 − 3 = 0.5
    # [1]: 10 · 1 − 0 − 0.5 · 1.5 = 9.25
    result = net_profit(mu, collisions, energy_j, profit)
    assert result.shape == (2, 1)
    np.testing.assert_allclose(result, [[0.5], [9.25]], rtol=1e-12)
