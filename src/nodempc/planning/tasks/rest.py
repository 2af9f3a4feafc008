"""rest: bring the mechanical energy within ``tolerance`` [J] of hanging still, from energetic uniform starts."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from nodempc.config import MPCParams, RestTask
from nodempc.planning.costs import CostFn, alive_mask
from nodempc.planning.episodes import Episode
from nodempc.planning.tasks.base import Task, register
from nodempc.planning.tasks.reach import ENERGY_SPAN
from nodempc.plants import acrobot

REST_ENERGY = -acrobot.UPRIGHT_ENERGY  # [J] hanging still: all potential, none kinetic
START_BATCHES = 1000  # rejection-sampling batches of 256 before an energy band counts as out of reach


def energetic_start(low: float, high: float) -> Callable[[int], np.ndarray]:
    """Starts uniform over the state box, rejection-sampled to mechanical energy in [low, high] J, seeded by the episode."""

    def start(seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        for _ in range(START_BATCHES):
            cand = rng.uniform(-acrobot.STATE_HIGH, acrobot.STATE_HIGH, size=(256, 4))
            e = acrobot.energy(cand)
            ok = np.flatnonzero((e >= low) & (e <= high))
            if ok.size:
                return cand[ok[0]]
        raise ValueError(f"tasks.rest.start_energy: no state of the box with energy in [{low:g}, {high:g}] J in "
                         f"{256 * START_BATCHES:,} draws (episode seed {seed}); widen the band")

    return start


@register
class Rest(Task):
    """1 per step until at rest, plus the energy gap to rest."""

    name = "rest"
    params = RestTask
    figure = "final_energy"
    trace_label = "mechanical energy [J]"

    def __init__(self, settings: RestTask, mpc: MPCParams) -> None:
        super().__init__(settings, mpc)
        tol = settings.tolerance
        self.start = energetic_start(*settings.start_energy)
        self.until = lambda x: np.abs(acrobot.energy(x) - REST_ENERGY) <= tol
        self.trace_goal = REST_ENERGY + tol

    def make_cost(self, mpc: MPCParams) -> CostFn:
        tol = self.settings.tolerance

        def rest_cost(s: torch.Tensor, _actions: torch.Tensor | None = None) -> torch.Tensor:
            gap = (acrobot.energy(s) - REST_ENERGY).abs()
            return (alive_mask(s, gap <= tol) * (1.0 + gap / ENERGY_SPAN)).sum(1)

        return rest_cost

    def trace(self, states: np.ndarray) -> np.ndarray:
        return acrobot.energy(states)

    def own_figure(self, episode: Episode) -> float:
        return float(acrobot.energy(episode.states[-1]))

    @classmethod
    def describe(cls, t: Mapping[str, Any], mpc: Mapping[str, Any]) -> tuple[str, str, str, str]:
        return (f"energy within {t['tolerance']:g} J of hanging still ({REST_ENERGY:.1f} J)",
                f"uniform, energy in [{t['start_energy'][0]:g}, {t['start_energy'][1]:g}] J", f"ends there, cap {t['max_steps']}, through the line",
                "1 + energy gap to rest per step until there")

    @classmethod
    def figure_text(cls, d: Mapping[str, Any]) -> str:
        return f"final energy {d['mean_final_energy']:.1f} J"
