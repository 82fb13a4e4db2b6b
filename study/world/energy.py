"""AUV energy model (the paper, Eqs. 3-8).

Drag on a body moving through water at relative speed v (Eqs. 3-4): λ = ½ ρ_s ‖v‖² S_a Ψ_d.
Power is drag times speed divided by the conversion efficiency ϑ (= ζ):

    physical      P(v) = ½ ρ C_d S ‖v‖³ / η
    paper_literal P(v) = ½ ρ C_d S ‖v‖⁴ / η    (the paper's Eqs. 5 and 7 as printed: force × ‖v‖²)

Hovering over a node (Eq. 5) means holding station against the local current, so its
relative speed is ‖V_c(x)‖. Moving (Eqs. 6-7) uses the mean of the through-water velocity at
the start, midpoint and end of the move. Eq. 8 sums hover power × hover time and move power ×
move time; the simulator does that step by step, and so do these functions: they compile for
scalars (inside the simulator's step) and for arrays (elsewhere).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from study.world.config import EnergyConfig


def drag_force_n(relative_speed: np.ndarray, config: EnergyConfig) -> np.ndarray:
    """Eqs. 3-4: hydrodynamic drag (N) at a through-water speed (m/s)."""
    rho, area, c_d = config.water_density, config.frontal_area_m2, config.drag_coefficient
    return 0.5 * rho * np.asarray(relative_speed) ** 2 * area * c_d


def drag_power_coefficient(config: EnergyConfig) -> float:
    """The constant k of P = k‖v‖^p: ½ ρ C_d S / η."""
    rho, area, c_d = config.water_density, config.frontal_area_m2, config.drag_coefficient
    return 0.5 * rho * c_d * area / config.efficiency


def drag_exponent(config: EnergyConfig) -> int:
    """p of P = k‖v‖^p: 3 for physical power, 4 for the paper's literal Eqs. 5/7."""
    return 3 if config.drag_law == "physical" else 4


@njit(cache=True)
def propulsion_power_w(relative_speed, coefficient, exponent, hotel_power_w):
    """Eqs. 5/7: electrical power (W) at a through-water speed, k‖v‖^p plus the hotel load."""
    return coefficient * relative_speed**exponent + hotel_power_w


@njit(cache=True)
def mean_relative_velocity(start, midpoint, end):
    """Eq. 6: the mean of the through-water velocity at the start, midpoint and end of a move.

    The one home of Eq. 6: the simulator's step (``study.world.core._move_and_spend``) calls it
    once per axis."""
    return (start + midpoint + end) / 3.0


def power_w(relative_speed: np.ndarray | float, config: EnergyConfig) -> np.ndarray | float:
    """Propulsion power of a scenario's AUV (W) at a through-water speed (m/s)."""
    return propulsion_power_w(
        relative_speed, drag_power_coefficient(config), drag_exponent(config), config.hotel_power_w
    )
