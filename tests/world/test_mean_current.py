"""Eq. 6: a move's energy is the power at the mean of the through-water velocity at its start,
midpoint and end (study.world.energy.mean_relative_velocity, which the step calls).

The current here is a background drift plus a Lamb–Oseen vortex, so it differs between a move's
start, midpoint and end. The expected energy is worked out with a second formula of the current
(the vortex in polar form, v_θ(r) = Γ/(2πr)·(1 − e^{−r²/ϱ²}) along the tangent) and of the
power (k‖v‖³ with k = ½ρC_dS/η written out).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from study.world.config import EnergyConfig, load_scenario
from study.world.energy import (
    drag_exponent,
    drag_force_n,
    drag_power_coefficient,
    mean_relative_velocity,
    power_w,
    propulsion_power_w,
)
from tests.worlds import action_for, placed_core

CENTRE, GAMMA, RHO = (100.0, 100.0), 60.0, 8.0  # the vortex: centre (m), Γ (m²/s), ϱ (m)
DRIFT = (0.1, -0.05)  # the background current, m/s
K = 0.5 * 1025.0 * 0.42 * 0.0284 / 0.5  # ½ ρ C_d S / η = 12.2262 W/(m/s)³


def current(x: float, y: float) -> np.ndarray:
    """V_c at (x, y): the drift plus the vortex's swirl, anticlockwise along the tangent."""
    dx, dy = x - CENTRE[0], y - CENTRE[1]
    r = math.hypot(dx, dy)
    swirl = GAMMA / (2 * math.pi * r) * (1 - math.exp(-(r * r) / (RHO * RHO)))
    theta = math.atan2(dy, dx)
    return np.array([DRIFT[0] - swirl * math.sin(theta), DRIFT[1] + swirl * math.cos(theta)])


def scenario(dt: float = 4.0):
    return load_scenario(
        "calm", n_auvs=2, n_nodes=1, dt_s=dt, nodes__failure_rate_per_s=0.0,
        current={"background_mps": DRIFT,
                 "vortices": [{"x_m": CENTRE[0], "y_m": CENTRE[1],
                               "circulation_m2ps": GAMMA, "core_radius_m": RHO}]})


def expected_move_energy(start: np.ndarray, velocity: np.ndarray, dt: float) -> float:
    """Eqs. 6-7 for a move at ground velocity ``velocity`` (within the thrust limit)."""
    end = start + velocity * dt
    middle = (start + end) / 2
    through_water = [velocity - current(*point) for point in (start, middle, end)]
    mean = (through_water[0] + through_water[1] + through_water[2]) / 3
    return K * math.hypot(*mean) ** 3 * dt


def test_the_second_formula_of_the_current_differs_along_the_move():
    start, end = np.array([106.0, 100.0]), np.array([106.0, 108.0])
    c0, cm, c1 = current(*start), current(*((start + end) / 2)), current(*end)
    assert np.linalg.norm(c0 - cm) > 0.1 and np.linalg.norm(cm - c1) > 0.05


@pytest.mark.parametrize("dt", [1.0, 4.0])
def test_a_moves_energy_is_the_power_at_the_mean_through_water_velocity(dt):
    config = scenario(dt)
    start = np.array([106.0, 100.0])  # 6 m east of the centre: inside the vortex's strong ring
    holder = np.array([30.0, 170.0])  # far away, holding station against the current
    core = placed_core(config, [tuple(start), tuple(holder)], [(180.0, 20.0)], [False])
    np.testing.assert_allclose(core.current_here[0, 0], current(*start), rtol=1e-12)
    north = action_for(config, 2.0, math.pi / 2)
    hold = action_for(config, 0.0, 0.0)
    out = core.step(np.stack([north, hold])[None])
    velocity = np.array([2.0 * math.cos(math.pi / 2), 2.0])
    np.testing.assert_allclose(core.position[0, 0], start + velocity * dt, rtol=1e-12)
    assert out.energy_j[0, 0] == pytest.approx(expected_move_energy(start, velocity, dt),
                                               rel=1e-12)
    # Holding station the through-water velocity is −V_c at one point, start to end.
    assert out.energy_j[0, 1] == pytest.approx(K * math.hypot(*current(*holder)) ** 3 * dt,
                                               rel=1e-12)
    np.testing.assert_allclose(core.position[0, 1], holder, rtol=1e-12)
    # The start's current counted twice, or the end's left out, gives another energy.
    end = start + velocity * dt
    middle = (start + end) / 2
    twice_the_start = (3 * velocity - 2 * current(*start) - current(*end)) / 3
    wrong = K * math.hypot(*twice_the_start) ** 3 * dt
    assert abs(wrong - out.energy_j[0, 0]) > 1e-3 * out.energy_j[0, 0]
    two_points = (2 * velocity - current(*start) - current(*middle)) / 2
    assert abs(K * math.hypot(*two_points) ** 3 * dt - out.energy_j[0, 0]) > 1e-6


def test_the_mean_of_three_velocities_by_hand():
    assert mean_relative_velocity(1.0, 2.0, 6.0) == 3.0
    assert mean_relative_velocity(-3.0, 0.0, 0.0) == -1.0
    np.testing.assert_allclose(
        mean_relative_velocity(np.array([3.0, 0.0]), np.array([0.0, 3.0]), np.array([0.0, 0.0])),
        [1.0, 1.0])


def test_drag_and_power_by_hand():
    config = EnergyConfig()
    # ½ · 1025 · 2² · 0.0284 · 0.42 = 24.4524 N at 2 m/s
    assert drag_force_n(2.0, config) == pytest.approx(24.4524, rel=1e-12)
    np.testing.assert_allclose(drag_force_n(np.array([0.0, 1.0]), config), [0.0, 6.1131])
    assert drag_power_coefficient(config) == pytest.approx(12.2262, rel=1e-12)
    assert drag_power_coefficient(config.model_copy(update={"efficiency": 0.25})) == (
        pytest.approx(24.4524, rel=1e-12))
    assert drag_exponent(config) == 3
    literal = config.model_copy(update={"drag_law": "paper_literal"})
    assert drag_exponent(literal) == 4
    assert power_w(2.0, config) == pytest.approx(97.8096, rel=1e-12)  # 12.2262 · 8
    assert power_w(2.0, literal) == pytest.approx(195.6192, rel=1e-12)  # 12.2262 · 16
    hotel = config.model_copy(update={"hotel_power_w": 15.0})
    assert power_w(0.0, hotel) == 15.0
    assert power_w(1.0, hotel) == pytest.approx(27.2262, rel=1e-12)
    np.testing.assert_allclose(power_w(np.array([0.5, 1.0]), config), [1.528275, 12.2262])
    assert propulsion_power_w(3.0, 2.0, 2, 1.0) == 19.0
