"""low_effort: the swing-up with each step's |torque| paid for, from swing_up's starts."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from nodempc.config import LowEffortTask, MPCParams
from nodempc.planning.costs import CostFn
from nodempc.planning.tasks.base import register, torque_paid
from nodempc.planning.tasks.swing_up import SwingUp


@register
class LowEffort(SwingUp):
    """swing_up's task (its starts, the line as success), its cost plus ``effort_weight`` x |torque| per planned step
    before the line, with a cap of its own."""

    name = "low_effort"
    params = LowEffortTask

    def make_cost(self, mpc: MPCParams) -> CostFn:
        base = super().make_cost(mpc)
        w = self.settings.effort_weight

        def low_effort_cost(s: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
            return base(s) + w * torque_paid(s, actions).sum(1)

        return low_effort_cost

    @classmethod
    def describe(cls, t: Mapping[str, Any], mpc: Mapping[str, Any]) -> tuple[str, str, str, str]:
        return ("tip above the line", f"`{mpc['start']}`", f"ends at the line, cap {t['max_steps']}",
                f"`{mpc['cost']['kind']}` + {t['effort_weight']:g} x abs(torque) per step")
