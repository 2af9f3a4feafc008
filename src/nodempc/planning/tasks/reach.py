"""reach: both joint angles within ``tolerance`` [rad] of ``target`` (th1, th2), from Gymnasium's reset."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from nodempc.config import MPCParams, ReachTask
from nodempc.planning.costs import CostFn, alive_mask
from nodempc.planning.episodes import Episode
from nodempc.planning.tasks.base import Task, register
from nodempc.plants import acrobot

ENERGY_SPAN = 2 * acrobot.UPRIGHT_ENERGY  # [J] from hanging still to upright rest


def angle_distance(states: Any, target: Sequence[float]) -> Any:
    """max(|wrap(th1 - t1)|, |wrap(th2 - t2)|) [rad] of (..., 4) states from the target (t1, t2)."""
    d1 = acrobot.wrap_angle(states[..., 0] - target[0])
    d2 = acrobot.wrap_angle(states[..., 1] - target[1])
    if isinstance(states, torch.Tensor):
        return torch.maximum(d1.abs(), d2.abs())
    return np.maximum(np.abs(d1), np.abs(d2))


def potential_at(target: Sequence[float]) -> float:
    """Mechanical energy [J] of the configuration (t1, t2) at rest: the least energy that reaches it."""
    return float(acrobot.energy(np.array([target[0], target[1], 0.0, 0.0])))


@register
class Reach(Task):
    """1 per step until there, plus weighted angle distance and gap to the target's energy at rest."""

    name = "reach"
    params = ReachTask
    figure = "min_distance"
    trace_label = "distance to the target angles [rad]"

    def __init__(self, settings: ReachTask, mpc: MPCParams) -> None:
        super().__init__(settings, mpc)
        tol = settings.tolerance
        self.until = lambda x: self.trace(x) <= tol
        self.trace_goal = tol

    def make_cost(self, mpc: MPCParams) -> CostFn:
        target, tol, dw, ew = list(self.settings.target), self.settings.tolerance, self.settings.distance_weight, self.settings.energy_weight
        e_target = potential_at(target)

        def reach_cost(s: torch.Tensor, _actions: torch.Tensor | None = None) -> torch.Tensor:
            dist = angle_distance(s, target)
            alive = alive_mask(s, dist <= tol)
            return (alive * (1.0 + dw * dist / math.pi + ew * (acrobot.energy(s) - e_target).abs() / ENERGY_SPAN)).sum(1)

        return reach_cost

    def trace(self, states: np.ndarray) -> np.ndarray:
        return angle_distance(states, list(self.settings.target))

    def own_figure(self, episode: Episode) -> float:
        return float(self.trace(episode.states).min())

    @classmethod
    def describe(cls, t: Mapping[str, Any], mpc: Mapping[str, Any]) -> tuple[str, str, str, str]:
        return (f"(th1, th2) within {t['tolerance']:g} rad of ({', '.join(f'{x:g}' for x in t['target'])})", "reset",
                f"ends there, cap {t['max_steps']}, through the line", "1 + angle distance + gap to the target's energy at rest")

    @classmethod
    def figure_text(cls, d: Mapping[str, Any]) -> str:
        return f"closest {d['mean_min_distance']:.2f} rad"
