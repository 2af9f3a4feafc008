"""Stage tasks' work: every controller of ``tasks.controllers`` on one task, its planning cost and its tasks.json entry.

Every controller runs the same episode seeds (paired); the learned ones once per model seed, all episodes of
a (controller, model seed) planned together. The planning cost is counted, not timed: one-step predictions per
executed action (after prefix sharing) and, for a model, the multiply-accumulates they take.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import torch

from nodempc.config import PlannerParams
from nodempc.data import STATE_COLUMNS
from nodempc.models import TransitionModel, macs_per_step
from nodempc.planning import make_controller
from nodempc.planning.episodes import Episode, run_episodes
from nodempc.planning.tasks.base import Task
from nodempc.planning.tasks.summary import summarize
from nodempc.plants import acrobot

DATA_QUANTILE = 99  # [%] a visited state lies beyond the training data above this percentile of its energies


def data_energy(table: pa.Table) -> float:
    """The ``DATA_QUANTILE`` percentile of the mechanical energy [J] of the states in a transitions table."""
    states = np.stack([table.column(c).to_numpy() for c in STATE_COLUMNS], 1)
    return float(np.percentile(acrobot.energy(states), DATA_QUANTILE))


def planning_cost(controller: object, episodes: Sequence[Episode], model: torch.nn.Module | None, device: torch.device) -> dict[str, float]:
    """One-step predictions per executed action (after prefix sharing) and, for a model, its multiply-accumulates."""
    dynamics = getattr(controller, "dynamics", None)
    if dynamics is None:  # random
        return {}
    per_action = dynamics.predictions / sum(e.steps for e in episodes)
    out = {"predictions_per_action": per_action}
    if model is not None:
        sample = torch.tensor(np.stack([e.states[0] for e in episodes[:8]]), dtype=torch.float32, device=device)
        out["macs_per_action"] = per_action * macs_per_step(model, sample, torch.zeros(len(sample), dtype=torch.long, device=device))
    return out


def run_controller(task: Task, kind: str, planner: PlannerParams, models: Sequence[TransitionModel] | None, seeds: Sequence[int],
                   planner_seed: int, device: torch.device) -> tuple[list[list[Episode]], dict[str, float], float]:
    """Controller ``kind`` on ``task``'s episodes ``seeds``, once per model (``models``; None for the oracle and random).

    Returns (episodes per model seed, mean planning cost over the model seeds, wall seconds).
    """
    tic = time.perf_counter()
    by_seed, cost = [], {}
    for m in models or [None]:
        ctrl = make_controller(kind, task.planner(planner), task.cost, m, seed=planner_seed, device=device)
        eps = run_episodes(ctrl, seeds, task.max_steps, task.start, until=task.until, line_ends=task.line_ends)
        by_seed.append(eps)
        for k, v in planning_cost(ctrl, eps, m, device).items():
            cost.setdefault(k, []).append(v)
    return by_seed, {k: float(np.mean(v)) for k, v in cost.items()}, time.perf_counter() - tic


def entry(task: Task, by_seed: Sequence[Sequence[Episode]], model_seeds: Sequence[int] | None, cost: Mapping[str, float], beyond: float,
          files: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The tasks.json entry of one controller: ``summarize``'s statistics, its planning cost, the share of the states
    its episodes visit with more energy than ``beyond`` [J] (where the training data thins out) and the model files read."""
    s = summarize(task, by_seed, model_seeds)
    s.update(cost)
    energies = np.concatenate([acrobot.energy(e.states) for eps in by_seed for e in eps])
    s["share_beyond_data"], s["data_energy_p99"] = float((energies > beyond).mean()), beyond
    if files is not None:
        s["model_files"] = dict(files)
    return s
