"""Swing-up costs over predicted trajectories (lower is better).

A cost maps predicted states (M, H, 4) and the action sequences (M, H) that produced them to (M,)
costs; the swing-up costs read the states only (their ``actions`` may be omitted), a task's cost
(nodempc.planning.tasks) may charge the actions too. All but ``report`` treat reaching the line as absorbing:
a sequence pays nothing from the first predicted state above the line on, as the episode would have
ended there.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from nodempc.plants import acrobot

CostFn = Callable[..., torch.Tensor]  # (states (M, H, 4), actions (M, H) int64) -> (M,)
COSTS = ("height", "energy", "hybrid", "tip_energy", "time", "report", "value")
Value = Callable[[torch.Tensor], torch.Tensor]  # (M, 4) states -> (M,) learned steps-to-go (nodempc.models.value)


def alive_mask(states: torch.Tensor, reached: torch.Tensor | None = None) -> torch.Tensor:
    """(M, H, 4) predicted states -> (M, H) 1.0 while no state up to and including t is terminal.

    ``reached`` (M, H) bool: another end test than the line's (a task's goal), evaluated on the states."""
    reached = acrobot.is_terminal(states) if reached is None else reached  # (M, H)
    return (~(reached.cumsum(1) > 0)).to(states.dtype)


def height_gap(states: torch.Tensor) -> torch.Tensor:
    """(2 - tip height) / 4 in [0, 1]: 0 with the tip straight up."""
    return (2.0 - acrobot.tip_height(states)) / 4.0


def energy_gap(states: torch.Tensor) -> torch.Tensor:
    """|E - E_upright| / (2 E_upright): 0 at the energy of upright rest, 1 hanging still."""
    return (acrobot.energy(states) - acrobot.UPRIGHT_ENERGY).abs() / (2 * acrobot.UPRIGHT_ENERGY)


def tip_energy_gap(states: torch.Tensor) -> torch.Tensor:
    """|e - e_upright| / (4 g) of the tip's energy per unit mass, e = g h + |v|^2 / 2: 0 upright at rest, 1 hanging still.

    Unlike ``energy_gap`` it needs no masses or inertias: the tip height and velocity follow from the
    link lengths and the joint velocities alone (a reward a user can write without knowing the plant).
    """
    l1, l2, g = acrobot.LINK_LENGTH_1, acrobot.LINK_LENGTH_2, acrobot.GRAVITY
    dth1, w2 = states[..., 2], states[..., 2] + states[..., 3]  # link 2's absolute angular velocity
    speed2 = (l1 * dth1) ** 2 + (l2 * w2) ** 2 + 2 * l1 * l2 * dth1 * w2 * torch.cos(states[..., 1])
    specific = g * acrobot.tip_height(states) + 0.5 * speed2  # [J/kg]
    return (specific - g * (l1 + l2)).abs() / (2 * g * (l1 + l2))


def value_cost(value: Value) -> CostFn:
    """Steps to the line over the plan plus the learned steps-to-go ``value`` at its end (undiscounted, in 0.2 s steps).

    A plan that crosses at its k-th step costs k (that step counts: Acrobot-v1 pays -1 for it); one that stays
    below the line for all H steps costs H + V(s_H). The env's termination test on the predicted angles and a
    value learned from the reward are all it knows (``knows: reward``)."""

    def cost(states: torch.Tensor, _actions: torch.Tensor | None = None) -> torch.Tensor:
        alive = alive_mask(states)  # (M, H)
        steps = 1.0 + alive[:, :-1].sum(1)
        return steps + alive[:, -1] * value(states[:, -1])

    return cost


def make_cost(kind: str, height_weight: float = 1.0, energy_weight: float = 1.0, dt: float = acrobot.DT,
              value: Value | None = None) -> CostFn:
    """Build a cost (states (M, H, 4), actions) -> (M,), over predicted states every ``dt`` [s].

    Every cost counts time in units of Acrobot-v1's 0.2 s step: each predicted state weighs dt / 0.2, so
    a plan at another rate pays the same for the same motion (at 0.2 s the weight is exactly 1); the
    ``time`` cost's final-state tie-break is not a running cost and keeps its weight.

    * ``height``: summed height gap while alive.
    * ``energy``: summed energy gap while alive.
    * ``hybrid``: one per step alive (time to the line) plus weighted height and energy gaps; the energy
      term uses the plant's true masses and inertias (a known-reward assumption).
    * ``tip_energy``: ``hybrid`` with the tip's energy per unit mass in place of the mechanical energy:
      link lengths and velocities only, no masses or inertias.
    * ``time``: steps alive (time to the line), with the final height gap as a tie-break.
    * ``report``: the report's L2 of (tip height - 1) over the horizon, not absorbing.
    * ``value``: steps to the line plus a learned steps-to-go ``value`` at the horizon's end (``value_cost``);
      at Acrobot-v1's 0.2 s step only (the value counts its steps).
    """
    if kind == "value":
        if value is None:
            raise ValueError("cost 'value' needs a learned value (stage value's data/value/value.pt)")
        if abs(dt - acrobot.DT) > 1e-12:
            raise ValueError(f"cost 'value' counts Acrobot-v1's {acrobot.DT} s steps; it cannot plan at dt = {dt:g} s")
        return value_cost(value)
    cost = _per_step_cost(kind, height_weight, energy_weight)
    weight = dt / acrobot.DT
    if weight == 1.0:
        return cost
    if kind == "time":  # only its running part (steps alive) counts time; the terminal tie-break does not

        def scaled_time(s: torch.Tensor, _actions: torch.Tensor | None = None) -> torch.Tensor:
            alive = alive_mask(s)
            return weight * alive.sum(1) + 0.5 * alive[:, -1] * height_gap(s[:, -1])

        return scaled_time
    return lambda s, _actions=None: weight * cost(s)


def _per_step_cost(kind: str, height_weight: float, energy_weight: float) -> CostFn:
    if kind == "report":
        return lambda s, _actions=None: ((acrobot.tip_height(s) - 1.0) ** 2).sum(1)
    if kind == "height":
        return lambda s, _actions=None: (alive_mask(s) * height_gap(s)).sum(1)
    if kind == "energy":
        return lambda s, _actions=None: (alive_mask(s) * energy_gap(s)).sum(1)
    if kind == "hybrid":
        return lambda s, _actions=None: (alive_mask(s) * (1.0 + height_weight * height_gap(s) + energy_weight * energy_gap(s))).sum(1)
    if kind == "tip_energy":
        return lambda s, _actions=None: (alive_mask(s) * (1.0 + height_weight * height_gap(s) + energy_weight * tip_energy_gap(s))).sum(1)
    if kind == "time":

        def time_cost(s: torch.Tensor, _actions: torch.Tensor | None = None) -> torch.Tensor:
            alive = alive_mask(s)
            return alive.sum(1) + 0.5 * alive[:, -1] * height_gap(s[:, -1])

        return time_cost
    raise ValueError(f"unknown cost {kind!r}; choose one of {COSTS}")
