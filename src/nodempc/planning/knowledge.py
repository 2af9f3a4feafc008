"""What a controller knows beyond what Acrobot-v1 gives every agent, and the cost that knows least.

Every controller and loop carries one of three labels (``knows`` in its entry):

* ``physics``: its cost uses the plant's masses, inertias or g (``hybrid`` and ``energy``: the mechanical energy;
  ``tip_energy``: g and the joint velocities);
* ``shaping``: hand-made terms computed from the predicted angles and their changes alone (tip height, tip speed
  from consecutive predicted tip positions), with weights chosen on tuning episodes, no masses or g;
* ``reward``: the env's termination and -1 per step only, everything else learned (DQN, QR-DQN, a random policy,
  the ``value`` cost: steps to the line plus a value learned by fitted Q iteration, nodempc.models.value).

``shaping_cost`` is the swing-up cost at the ``shaping`` level: one per step alive (time to the line, the env's own
termination test on the predicted angles) plus the tip's height gap and the gap of a speed-aware height,
``h + v^2 / (2 speed_scale)``, to the line's, where v is the tip's speed from consecutive predicted tip positions.
``speed_scale`` [m/s^2] is a shaping weight chosen on the tuning episodes (``benchmarks/loop_tuning.py``).
"""

from __future__ import annotations

from typing import Literal

import torch

from nodempc.planning.costs import CostFn, alive_mask, height_gap
from nodempc.plants import acrobot

Knows = Literal["physics", "shaping", "reward"]
KNOWS: dict[str, Knows] = {
    "hybrid": "physics", "energy": "physics", "tip_energy": "physics",
    "height": "shaping", "time": "shaping", "report": "shaping", "shaping": "shaping",
    "value": "reward",  # the env's termination on the predicted angles plus a value learned from transitions and the reward
}


def knows(controller: str, cost: str) -> Knows:
    """The label of a controller planning with ``cost`` (a random policy knows only the reward it is scored on)."""
    if controller == "random":
        return "reward"
    if cost not in KNOWS:
        raise ValueError(f"unknown cost {cost!r}: label it in KNOWS")
    return KNOWS[cost]


def tip_positions(states: torch.Tensor) -> torch.Tensor:
    """(..., 4) states -> (..., 2) the tip's (x, height) from the two angles and the link lengths."""
    th1, th12 = states[..., 0], states[..., 0] + states[..., 1]
    x = acrobot.LINK_LENGTH_1 * torch.sin(th1) + acrobot.LINK_LENGTH_2 * torch.sin(th12)
    y = -acrobot.LINK_LENGTH_1 * torch.cos(th1) - acrobot.LINK_LENGTH_2 * torch.cos(th12)
    return torch.stack([x, y], -1)


def tip_speed(states: torch.Tensor, dt: float = acrobot.DT) -> torch.Tensor:
    """(M, H, 4) predicted states -> (M, H) the tip's speed [m/s] between consecutive predicted positions.

    The first state takes the speed of the first step (no earlier position is in the plan); one state: zero."""
    p = tip_positions(states)
    if states.shape[1] < 2:
        return torch.zeros(states.shape[:2], dtype=states.dtype, device=states.device)
    v = (p[:, 1:] - p[:, :-1]).norm(dim=-1) / dt
    return torch.cat([v[:, :1], v], 1)


def shaping_cost(height_weight: float = 1.0, speed_weight: float = 1.0, speed_scale: float = 10.0) -> CostFn:
    """The ``shaping`` swing-up cost (module docstring), over predicted states every 0.2 s; (M, H, 4) -> (M,)."""
    reach = acrobot.LINK_LENGTH_1 + acrobot.LINK_LENGTH_2

    def cost(states: torch.Tensor, _actions: torch.Tensor | None = None) -> torch.Tensor:
        h = tip_positions(states)[..., 1]
        speed_height = h + tip_speed(states) ** 2 / (2 * speed_scale)
        gap = (speed_height - reach).abs() / (2 * reach)
        return (alive_mask(states) * (1.0 + height_weight * height_gap(states) + speed_weight * gap)).sum(1)

    return cost
