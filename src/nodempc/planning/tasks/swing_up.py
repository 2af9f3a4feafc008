"""swing_up: the mpc stage's task, the tip above the line (Acrobot-v1's own end), from mpc.start."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from nodempc.config import MPCParams, SwingUpTask
from nodempc.planning.costs import CostFn, make_cost
from nodempc.planning.episodes import Episode
from nodempc.planning.tasks.base import Task, register


@register
class SwingUp(Task):
    """mpc.cost, mpc.planner, mpc.start and mpc.max_steps, unless tasks.swing_up sets a horizon or a cap."""

    name = "swing_up"
    params = SwingUpTask
    line_ends = True

    def __init__(self, settings: SwingUpTask, mpc: MPCParams) -> None:
        super().__init__(settings, mpc)
        self.max_steps = settings.max_steps or mpc.max_steps
        self.start = mpc.start

    def make_cost(self, mpc: MPCParams) -> CostFn:
        return make_cost(mpc.cost.kind, mpc.cost.height_weight, mpc.cost.energy_weight)

    def success(self, episode: Episode) -> float:
        return float(episode.terminated)

    @classmethod
    def describe(cls, t: Mapping[str, Any], mpc: Mapping[str, Any]) -> tuple[str, str, str, str]:
        return ("tip above the line (Acrobot-v1's termination)", f"`{mpc['start']}`", f"ends at the line, cap {t['max_steps'] or mpc['max_steps']}",
                f"the mpc stage's `{mpc['cost']['kind']}`")
