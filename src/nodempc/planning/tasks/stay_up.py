"""stay_up: the tip above the line for as much of a fixed episode as possible, from Gymnasium's reset."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from nodempc.config import MPCParams, StayUpTask
from nodempc.planning.costs import CostFn, energy_gap, height_gap
from nodempc.planning.episodes import Episode
from nodempc.planning.tasks.base import Task, fraction_up, register
from nodempc.plants import acrobot


@register
class StayUp(Task):
    """Pays every step below the line over the whole horizon (not absorbing), plus height and energy gaps;
    an episode runs its whole cap and succeeds when its fraction of steps up reaches ``success_fraction``."""

    name = "stay_up"
    params = StayUpTask
    figure = "fraction_up"
    merit = "fraction_up"
    merit_higher_is_better = True
    score = "fraction_up"

    def make_cost(self, mpc: MPCParams) -> CostFn:
        hw, ew = self.settings.height_weight, self.settings.energy_weight

        def stay_up_cost(s: torch.Tensor, _actions: torch.Tensor | None = None) -> torch.Tensor:
            return ((~acrobot.is_terminal(s)).to(s.dtype) + hw * height_gap(s) + ew * energy_gap(s)).sum(1)

        return stay_up_cost

    def own_figure(self, episode: Episode) -> float:
        return fraction_up(episode.states)

    def success(self, episode: Episode) -> float:
        return float(fraction_up(episode.states) >= self.settings.success_fraction)

    @classmethod
    def describe(cls, t: Mapping[str, Any], mpc: Mapping[str, Any]) -> tuple[str, str, str, str]:
        return (f"tip above the line for >= {t['success_fraction']:.0%} of the steps", "reset", f"fixed {t['max_steps']} steps, through the line",
                "steps below the line + height gap + energy gap")
