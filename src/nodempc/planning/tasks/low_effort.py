"""low_effort: the swing-up with each step's |torque| paid for, from swing_up's starts."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from nodempc.config import LowEffortTask, MPCParams
from nodempc.planning.costs import CostFn, make_cost
from nodempc.planning.episodes import Episode
from nodempc.planning.tasks.base import Task, register, torque_paid


@register
class LowEffort(Task):
    """mpc.cost plus ``effort_weight`` x |torque| per planned step before the line; success is the line."""

    name = "low_effort"
    params = LowEffortTask
    line_ends = True

    def __init__(self, settings: LowEffortTask, mpc: MPCParams) -> None:
        super().__init__(settings, mpc)
        self.start = mpc.start  # swing_up's starts

    def make_cost(self, mpc: MPCParams) -> CostFn:
        base = make_cost(mpc.cost.kind, mpc.cost.height_weight, mpc.cost.energy_weight)
        w = self.settings.effort_weight

        def low_effort_cost(s: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
            return base(s) + w * torque_paid(s, actions).sum(1)

        return low_effort_cost

    def success(self, episode: Episode) -> float:
        return float(episode.terminated)

    @classmethod
    def describe(cls, t: Mapping[str, Any], mpc: Mapping[str, Any]) -> tuple[str, str, str, str]:
        return ("tip above the line", f"`{mpc['start']}`", f"ends at the line, cap {t['max_steps']}",
                f"`{mpc['cost']['kind']}` + {t['effort_weight']:g} x abs(torque) per step")
