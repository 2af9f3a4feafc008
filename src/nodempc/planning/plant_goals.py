"""The goal of each plant of the cross-plant study: its planning cost, its success test and what the cost knows.

A cost maps predicted states (N, H, D) after each of the action sequences (N, H) to (N,) costs, lower is better,
as every nodempc cost does (planning/costs.py). Each reads the plant's reward and termination as Gymnasium
defines them, and at most a shaping term named in its ``KNOWS`` label:

=============  =============================================================  ==========================================
plant          cost                                                           success (``success``)
=============  =============================================================  ==========================================
pendulum       minus Gymnasium's reward, summed over the horizon (reward)     within 0.1 rad of upright for the last 50
                                                                              of 200 steps
cartpole       the steps the horizon loses to termination, plus a shaping     500 steps without termination
               toward the track's centre and the pole upright (shaping)
mountain_car   the steps before the goal, plus the energy the car still       the goal within 200 steps
               lacks at the horizon's end (shaping: energy)
=============  =============================================================  ==========================================

Pendulum's reward is of the state before each step; the cost reads it of the state after each action (the same
sum but for the plan's first state, which no action changes, and the last one).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from nodempc.planning.costs import CostFn
from nodempc.planning.episodes import Episode
from nodempc.plants import cartpole, mountain_car, pendulum

KNOWS = {
    "pendulum": "reward",
    "cartpole": "shaping: termination, the pole's angle and the cart's position",
    "mountain_car": "shaping: termination and the car's energy",
}
UPRIGHT_TOL = 0.1  # [rad] Pendulum: within this of upright ...
UPRIGHT_STEPS = 50  # ... for the last 50 steps of its 200
CARTPOLE_SHAPING = 0.1  # weight of the squared angle and position (over their thresholds) per step alive
MOUNTAIN_CAR_ENERGY_WEIGHT = 50.0  # [steps] per unit of the energy gap to the goal, over that gap at rest at the bottom


def _alive(terminal: torch.Tensor) -> torch.Tensor:
    """(N, H) whether no predicted state up to and including step t has terminated."""
    return (torch.cumsum(terminal.to(torch.int32), 1) == 0).to(torch.float64)


def pendulum_cost(states: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
    """Minus Pendulum-v1's reward of each predicted state under its action, summed over the horizon."""
    torque = torch.zeros(states.shape[:2], dtype=states.dtype, device=states.device) if actions is None else actions.to(states.dtype)
    return -pendulum.reward(states, torque).to(torch.float64).sum(1)


def cartpole_cost(states: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:  # noqa: ARG001
    """The steps lost to termination over the horizon, plus ``CARTPOLE_SHAPING`` x ((theta / 12 deg)^2 + (x / 2.4 m)^2) while alive."""
    alive = _alive(cartpole.is_terminal(states))
    x, theta = states[..., 0].to(torch.float64), states[..., 2].to(torch.float64)
    shaping = (theta / cartpole.THETA_THRESHOLD) ** 2 + (x / cartpole.X_THRESHOLD) ** 2
    return ((1.0 - alive) + CARTPOLE_SHAPING * alive * shaping).sum(1)


_BOTTOM_ENERGY = float(mountain_car.energy(np.array([-np.pi / 6, 0.0])))  # at rest in the valley (3 x = -pi / 2)
_ENERGY_GAP = mountain_car.GOAL_ENERGY - _BOTTOM_ENERGY


def mountain_car_cost(states: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:  # noqa: ARG001
    """The steps before the goal within the horizon, plus ``MOUNTAIN_CAR_ENERGY_WEIGHT`` x the energy still missing at its
    end (over the gap between rest in the valley and rest at the goal), where the goal is not reached."""
    alive = _alive(mountain_car.is_terminal(states))
    missing = ((mountain_car.GOAL_ENERGY - mountain_car.energy(states[:, -1]).to(torch.float64)) / _ENERGY_GAP).clamp_min(0.0)
    return alive.sum(1) + MOUNTAIN_CAR_ENERGY_WEIGHT * alive[:, -1] * missing


COSTS: dict[str, CostFn] = {"pendulum": pendulum_cost, "cartpole": cartpole_cost, "mountain_car": mountain_car_cost}


def pendulum_success(episode: Episode) -> bool:
    """Within ``UPRIGHT_TOL`` of upright at every one of the last ``UPRIGHT_STEPS`` states of a full 200-step episode."""
    last = episode.states[-UPRIGHT_STEPS:]
    return episode.steps >= pendulum.MAX_EPISODE_STEPS and bool(np.all(pendulum.upright(last, UPRIGHT_TOL)))


def cartpole_success(episode: Episode) -> bool:
    """Balanced for all of CartPole-v1's 500 steps (truncated, never terminated)."""
    return episode.steps >= cartpole.MAX_EPISODE_STEPS and not episode.terminated


def mountain_car_success(episode: Episode) -> bool:
    """At the goal before MountainCar-v0's 200 steps run out."""
    return bool(episode.terminated)


SUCCESS: dict[str, Callable[[Episode], bool]] = {"pendulum": pendulum_success, "cartpole": cartpole_success,
                                                  "mountain_car": mountain_car_success}
