"""tip_height: the tip above ``height`` [m], from Gymnasium's reset, through the line when the height lies beyond it."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from nodempc.config import MPCParams, TipHeightTask
from nodempc.planning.costs import CostFn, alive_mask, energy_gap
from nodempc.planning.episodes import Episode
from nodempc.planning.tasks.base import Task, register
from nodempc.plants import acrobot


@register
class TipHeight(Task):
    """1 per step until the tip is above ``height``, plus weighted gaps to that height and to the upright energy."""

    name = "tip_height"
    params = TipHeightTask
    figure = "max_tip_height"

    def __init__(self, settings: TipHeightTask, mpc: MPCParams) -> None:
        super().__init__(settings, mpc)
        h = settings.height
        self.until = lambda x: acrobot.tip_height(x) > h
        self.trace_goal = h

    def make_cost(self, mpc: MPCParams) -> CostFn:
        h, hw, ew = self.settings.height, self.settings.height_weight, self.settings.energy_weight

        def tip_height_cost(s: torch.Tensor, _actions: torch.Tensor | None = None) -> torch.Tensor:
            height = acrobot.tip_height(s)
            alive = alive_mask(s, height > h)
            gap = (h - height).clamp(min=0) / (h + acrobot.LINK_LENGTH_1 + acrobot.LINK_LENGTH_2)
            return (alive * (1.0 + hw * gap + ew * energy_gap(s))).sum(1)

        return tip_height_cost

    def own_figure(self, episode: Episode) -> float:
        return float(acrobot.tip_height(episode.states).max())

    @classmethod
    def describe(cls, t: Mapping[str, Any], mpc: Mapping[str, Any]) -> tuple[str, str, str, str]:
        return (f"tip above {t['height']:g} m", "reset", f"ends there, cap {t['max_steps']}, through the line",
                "1 + height gap + energy gap per step until there")

    @classmethod
    def figure_text(cls, d: Mapping[str, Any]) -> str:
        return f"max tip {d['mean_max_tip_height']:.2f} m"
