"""Analytic checks of the physics: energy (Eqs. 3-8), the current, and Eq. 2's ordering."""

import math

import numpy as np
import pytest

from study.world.config import CurrentConfig, EnergyConfig, VortexConfig, load_scenario
from study.world.core import action_for as core_action_for
from study.world.energy import drag_force_n, drag_power_coefficient, power_w
from study.world.nodes import repair_priority
from study.world.ocean import CurrentField
from tests.worlds import action_for, placed_core, still_water


def cruise_power(energy: EnergyConfig, speed: float, exponent: int = 3) -> float:
    rho, c_d, area, eta = (energy.water_density, energy.drag_coefficient,
                           energy.frontal_area_m2, energy.efficiency)
    return 0.5 * rho * c_d * area * speed**exponent / eta


@pytest.mark.parametrize("speed", [0.5, 1.0, 1.7, 2.0])
def test_still_water_navigation_energy_per_step(speed):
    config = still_water(nodes__damaged_fraction=0.0, dt_s=0.5)
    core = placed_core(config, [(50.0, 100.0), (50.0, 150.0)])
    actions = np.array([[action_for(config, speed, 0.0), action_for(config, speed, 0.0)]])
    for _ in range(5):
        out = core.step(actions)
        expected = cruise_power(config.energy, speed) * config.dt_s
        np.testing.assert_allclose(out.energy_j[0], expected, rtol=1e-12)
    np.testing.assert_allclose(core.velocity[0, :, 0], speed, rtol=1e-12)


def test_paper_literal_drag_law_is_fourth_power():
    config = still_water(nodes__damaged_fraction=0.0, energy__drag_law="paper_literal")
    core = placed_core(config, [(50.0, 100.0), (50.0, 150.0)])
    out = core.step(np.array([[action_for(config, 1.5, 0.0)] * 2]))
    np.testing.assert_allclose(out.energy_j[0], cruise_power(config.energy, 1.5, 4), rtol=1e-12)


def test_drag_force_and_power_functions():
    energy = EnergyConfig()
    # ½ρC_dSv² with EnergyConfig's REMUS-100-class defaults (ρ 1025 kg/m³, C_d 0.42,
    # S 0.0284 m², η 0.5; docs/model.md): ≈ 24 N at 2 m/s, so 24 N × 2 m/s / η ≈ 98 W.
    assert drag_force_n(2.0, energy) == pytest.approx(24.0, rel=0.03)
    assert power_w(2.0, energy) == pytest.approx(98.0, rel=0.03)
    assert drag_power_coefficient(energy) * 8 == pytest.approx(power_w(2.0, energy))


def repairing_core(config):
    """One AUV placed on a damaged node: it starts repairing at the end of step 1."""
    n = config.n_nodes
    nodes = [(100.0, 100.0)] + [(20.0 + 5 * i, 20.0) for i in range(n - 1)]
    damaged = [True] + [False] * (n - 1)
    return placed_core(config, [(100.0, 100.0)], nodes, damaged)


def test_hover_energy_is_zero_in_still_water():
    config = still_water(n_auvs=1, nodes__repair_time_s=5.0)
    core = repairing_core(config)
    stop = np.array([[action_for(config, 0.0, 0.0)]])
    core.step(stop)  # arrive (already within the radius)
    assert core.repairing[0, 0]
    for _ in range(4):
        out = core.step(np.ones((1, 1, 2)))  # the action is ignored while repairing
        assert out.energy_j[0, 0] == 0.0
        np.testing.assert_array_equal(core.position[0, 0], [100.0, 100.0])
    out = core.step(np.ones((1, 1, 2)))
    assert core.repaired[0, 0] == 1 and not core.damaged[0, 0]
    assert core.energy_hover[0, 0] == 0.0


def test_hover_energy_holds_station_against_the_current():
    drift = (0.3, -0.4)  # 0.5 m/s uniform current
    config = still_water(n_auvs=1, nodes__repair_time_s=5.0,
                         current={"background_mps": drift})
    core = repairing_core(config)
    stop = np.array([[action_for(config, 0.0, 0.0)]])
    core.step(stop)  # commanding zero ground speed already holds station
    assert core.repairing[0, 0]
    out = core.step(np.ones((1, 1, 2)))
    np.testing.assert_allclose(core.position[0, 0], [100.0, 100.0], atol=1e-12)
    expected = cruise_power(config.energy, 0.5) * config.dt_s  # Eq. 5 at ‖V_c‖ = 0.5 m/s
    assert out.energy_j[0, 0] == pytest.approx(expected, rel=1e-12)
    assert core.energy_hover[0, 0] == pytest.approx(expected, rel=1e-12)


def test_thrust_limit_caps_the_through_water_speed():
    # A 2 m/s head-on current: commanding 2 m/s upstream needs 4 m/s through the water, but
    # the thrust limit is 2.5 m/s, so the AUV makes only 0.5 m/s over ground.
    config = still_water(n_auvs=1, nodes__damaged_fraction=0.0,
                         current={"background_mps": (-2.0, 0.0)})
    core = placed_core(config, [(50.0, 100.0)])
    out = core.step(np.array([[action_for(config, 2.0, 0.0)]]))
    assert core.velocity[0, 0, 0] == pytest.approx(0.5)
    assert out.energy_j[0, 0] == pytest.approx(cruise_power(config.energy, 2.5))


def test_border_stops_the_auv():
    config = still_water(n_auvs=1, nodes__damaged_fraction=0.0)
    core = placed_core(config, [(199.0, 100.0)])
    core.step(np.array([[action_for(config, 2.0, 0.0)]]))
    np.testing.assert_allclose(core.position[0, 0], [200.0, 100.0])
    assert core.velocity[0, 0, 0] == pytest.approx(1.0)  # it moved 1 m, not 2


def single_vortex(gamma=100.0, core_radius=12.0) -> CurrentField:
    vortex = VortexConfig(x_m=0.0, y_m=0.0, circulation_m2ps=gamma, core_radius_m=core_radius)
    return CurrentField(CurrentConfig(vortices=(vortex,)))


def test_lamb_oseen_peak_speed_and_radius():
    field = single_vortex(100.0, 12.0)
    radii = np.linspace(0.1, 60.0, 60001)
    points = np.stack([radii, np.zeros_like(radii)], axis=-1)
    speed = np.linalg.norm(field.velocity(points), axis=-1)
    peak = int(np.argmax(speed))
    assert radii[peak] == pytest.approx(1.1209 * 12.0, rel=1e-3)
    assert speed[peak] == pytest.approx(0.1016 * 100.0 / 12.0, rel=1e-3)
    assert field.peak_speed() == pytest.approx((0.1016 * 100 / 12, 1.1209 * 12))
    # Far away it is the point vortex Γ/(2πr); at the centre it vanishes.
    far = field.velocity(np.array([[500.0, 0.0]]))[0]
    assert far[1] == pytest.approx(100.0 / (2 * math.pi * 500.0), rel=1e-9)
    np.testing.assert_array_equal(field.velocity(np.zeros((1, 2))), [[0.0, 0.0]])


def test_current_is_divergence_free():
    field = CurrentField(load_scenario("turbulent").current)
    rng = np.random.default_rng(3)
    points = rng.uniform(0, 200, size=(500, 2))
    h = 1e-4
    ex, ey = np.array([h, 0.0]), np.array([0.0, h])
    du_dx = (field.velocity(points + ex)[:, 0] - field.velocity(points - ex)[:, 0]) / (2 * h)
    dv_dy = (field.velocity(points + ey)[:, 1] - field.velocity(points - ey)[:, 1]) / (2 * h)
    vorticity_scale = np.abs(
        (field.velocity(points + ex)[:, 1] - field.velocity(points - ex)[:, 1]) / (2 * h)
    ).max()
    assert vorticity_scale > 1e-3  # the field does rotate, so the check is not vacuous
    np.testing.assert_allclose(du_dx + dv_dy, 0.0, atol=1e-7)


def test_current_evaluates_arrays_of_any_leading_shape():
    field = CurrentField(load_scenario("turbulent").current)
    points = np.random.default_rng(0).uniform(0, 200, size=(4, 3, 5, 2))
    flat = field.velocity(points.reshape(-1, 2))
    np.testing.assert_array_equal(field.velocity(points).reshape(-1, 2), flat)
    calm = CurrentField(load_scenario("calm").current)
    np.testing.assert_array_equal(calm.velocity(points), 0.0)


def test_vortex_makes_crossing_cost_more_than_calm():
    """The reason AUVs learn to avoid vortices (Figs. 5-6): crossing a core costs energy."""
    calm = still_water(n_auvs=1, nodes__damaged_fraction=0.0)
    swirl = still_water(
        n_auvs=1, nodes__damaged_fraction=0.0,
        current={"vortices": [{"x_m": 100.0, "y_m": 100.0, "circulation_m2ps": 150.0,
                               "core_radius_m": 15.0}]},
    )
    spent = []
    for config in (calm, swirl):
        core = placed_core(config, [(40.0, 105.0)])
        action = np.array([[action_for(config, 1.5, 0.0)]])
        for _ in range(80):
            core.step(action)
        spent.append(core.energy[0, 0])
    assert spent[1] > 1.2 * spent[0]


def test_priority_orders_nodes_as_documented():
    """Eq. 2: fuller buffers (less free storage), slower links and nearer AUVs come first."""
    kwargs = dict(storage_max=5000.0, epsilon=50.0, epsilon_prime=0.5, xi=0.005)
    base = repair_priority(2500.0, 2.0, 50.0, **kwargs)
    assert repair_priority(500.0, 2.0, 50.0, **kwargs) > base  # less free storage
    assert repair_priority(2500.0, 0.5, 50.0, **kwargs) > base  # slower link
    assert repair_priority(2500.0, 2.0, 10.0, **kwargs) > base  # nearer
    expected = 5000.0 / ((2500.0 + 50.0) * (2.0 + 0.5)) - 0.005 * 50.0
    assert base == pytest.approx(expected)
    # Finite at θ = 0 and ℓ = 0 thanks to ε and ε'.
    assert repair_priority(0.0, 0.0, 0.0, **kwargs) == pytest.approx(5000.0 / (50.0 * 0.5))


# ------------------------------------------------------------------------------ action modes
# Raw actions → the ground velocity reached in still water (one step, no border in reach).
ACTION_MAPPINGS = [
    ("cartesian", (0.5, 0.0), (1.0, 0.0)),
    ("cartesian", (0.3, -0.4), (0.6, -0.8)),
    ("cartesian", (1.0, 1.0), (math.sqrt(2.0), math.sqrt(2.0))),  # norm clipped to v_max
    ("cartesian", (0.0, 0.0), (0.0, 0.0)),
    ("cartesian", (3.0, 0.0), (2.0, 0.0)),  # components clipped to [-1, 1] first
    ("polar", (0.0, 0.5), (0.0, 1.0)),  # speed 1 m/s, heading π/2
    ("polar", (1.0, 1.0), (-2.0, 0.0)),  # heading π
    ("polar", (-1.0, 0.3), (0.0, 0.0)),  # a0 = −1: v_min
]


@pytest.mark.parametrize(("mode", "action", "velocity"), ACTION_MAPPINGS)
def test_action_modes_map_actions_to_ground_velocity(mode, action, velocity):
    config = still_water(n_auvs=1, nodes__damaged_fraction=0.0, auv__action_mode=mode)
    core = placed_core(config, [(100.0, 100.0)])
    core.step(np.array([[action]], dtype=float))
    np.testing.assert_allclose(core.velocity[0, 0], velocity, atol=1e-12)


@pytest.mark.parametrize("mode", ["cartesian", "polar"])
def test_a_nonzero_minimum_speed_holds_in_both_modes(mode):
    # v_min = 0.5: a cartesian norm r ∈ [0, 1] maps onto [v_min, v_max] along its direction,
    # as the polar a0 does; a zero vector commands v_min along +x (the polar a1 = 0).
    config = still_water(n_auvs=1, nodes__damaged_fraction=0.0, auv__action_mode=mode,
                         auv__speed_min_mps=0.5)
    core = placed_core(config, [(100.0, 100.0)])
    slow = {"cartesian": (0.0, 0.0), "polar": (-1.0, 0.0)}[mode]
    core.step(np.array([[slow]]))
    np.testing.assert_allclose(core.velocity[0, 0], [0.5, 0.0], atol=1e-12)
    half = {"cartesian": (0.0, -0.5), "polar": (0.0, -0.5)}[mode]
    core.step(np.array([[half]]))
    np.testing.assert_allclose(core.velocity[0, 0], [0.0, -1.25], atol=1e-12)


@pytest.mark.parametrize("mode", ["cartesian", "polar"])
@pytest.mark.parametrize(("speed", "heading"), [(0.0, 0.0), (0.7, 2.5), (2.0, -1.0),
                                                 (1.3, math.pi)])
def test_action_for_inverts_the_mapping(mode, speed, heading):
    config = still_water(n_auvs=1, nodes__damaged_fraction=0.0, auv__action_mode=mode)
    core = placed_core(config, [(100.0, 100.0)])
    action = action_for(config, speed, heading)
    assert np.all(np.abs(action) <= 1.0)
    core.step(action[None, None])
    np.testing.assert_allclose(core.velocity[0, 0],
                               [speed * math.cos(heading), speed * math.sin(heading)],
                               atol=1e-12)


# ------------------------------------------------------------------------------ target frame
def _one_auv_north_of_its_target(mode: str):
    """One AUV at (100, 100), its only damaged node 50 m due south: the target frame's x axis
    points to −y."""
    config = still_water(n_auvs=1, n_nodes=2, auv__action_mode=mode,
                         auv__action_frame="target")
    core = placed_core(config, [(100.0, 100.0)], node_positions=[(100.0, 50.0), (20.0, 20.0)],
                       damaged=[True, False])
    assert core.state.target[0, 0] == 0
    return config, core


@pytest.mark.parametrize(("mode", "action", "velocity"), [
    ("cartesian", (0.5, 0.0), (0.0, -1.0)),  # straight at the target, 1 m/s
    ("cartesian", (0.0, 0.5), (1.0, 0.0)),  # to its left, seen from the AUV
    ("polar", (0.0, 0.0), (0.0, -1.0)),  # heading 0: at the target
    ("polar", (1.0, 0.5), (2.0, 0.0)),  # heading π/2 from it
])
def test_the_target_frame_reads_directions_relative_to_the_way_to_the_target(mode, action,
                                                                            velocity):
    _, core = _one_auv_north_of_its_target(mode)
    core.step(np.array([[action]], dtype=float))
    np.testing.assert_allclose(core.velocity[0, 0], velocity, atol=1e-12)


@pytest.mark.parametrize("mode", ["cartesian", "polar"])
def test_action_for_inverts_the_target_frame_with_the_observed_direction(mode):
    config, core = _one_auv_north_of_its_target(mode)
    frame = core.refresh()[0, 0, core.layout.target_direction]
    np.testing.assert_allclose(frame, [0.0, -1.0], atol=1e-7)
    action = core_action_for(config, 1.3, np.array([0.6, 0.8]), frame=frame)
    core.step(action[None, None])
    np.testing.assert_allclose(core.velocity[0, 0], [0.78, 1.04], atol=1e-6)
    with pytest.raises(ValueError, match="needs the frame"):
        core_action_for(config, 1.3, np.array([0.6, 0.8]))


def test_without_a_target_the_target_frame_is_the_world_frame():
    config = still_water(n_auvs=1, nodes__damaged_fraction=0.0, auv__action_mode="cartesian",
                         auv__action_frame="target")
    core = placed_core(config, [(100.0, 100.0)])
    core.step(np.array([[(0.5, 0.0)]]))
    np.testing.assert_allclose(core.velocity[0, 0], [1.0, 0.0], atol=1e-12)
