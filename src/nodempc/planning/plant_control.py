"""Another plant's controllers (``plant`` other than acrobot): its oracle or a learned model, one sampling planner, the
plant's own goal (``plant_goals``), run on the plant's real Gymnasium environment, summarised per controller.

Shared by the root pipeline's stages (``plant: pendulum`` and the like) and the cross-plant study, so that both run the
same controller on the same episodes."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from nodempc import parallel
from nodempc.models.training import load_checkpoint
from nodempc.planning.episodes import latency, run_episodes, summarize_seeds
from nodempc.planning.mpc import ModelDynamics, MPCController, PlantDynamics
from nodempc.planning.optimizers import CEM, GaussianCEM
from nodempc.planning.plant_goals import COSTS, KNOWS, SUCCESS
from nodempc.plants import get_plant
from nodempc.plants.settings import PlantSettings

REFERENCE = "oracle"


def controller(plant_name: str, s: PlantSettings, model_path: str | None) -> MPCController:
    """The planner of ``s.planner`` on the plant's dynamics (``model_path`` None) or a trained model's."""
    plant = get_plant(plant_name)
    p = s.planner
    if plant.ACTION_KIND == "continuous":
        optimizer: Any = GaussianCEM(p["samples"], p["iterations"], p["elite_fraction"], p["smoothing"], plant.ACTION_LOW, plant.ACTION_HIGH,
                                     init_std=p["init_std"], min_std=p["min_std"], beta=p["beta"])
    else:
        optimizer = CEM(p["samples"], p["iterations"], p["elite_fraction"], p["smoothing"], p["prob_floor"])
    context = 0
    if model_path is None:
        dynamics: Any = PlantDynamics(plant)
    else:
        model = load_checkpoint(model_path)[0]
        dynamics = ModelDynamics(model)  # (no fused form for these plants: model.rollout, measured in the summary's ms_per_plan)
        context = s.window - 1 if model.recurrent else 0
    return MPCController(dynamics, COSTS[plant.NAME], optimizer, p["horizon"], context=context, n_actions=max(plant.N_ACTIONS, 1))


def control_one(args: tuple[str, PlantSettings, str, int, str | None, list[int]]) -> dict[str, Any]:
    """One controller (the oracle, or one model seed) on the evaluation episodes of the plant's real environment."""
    plant_name, s, name, seed, model_path, episode_seeds = args
    plant = get_plant(plant_name)
    ctrl = controller(plant_name, s, model_path)
    tic = time.perf_counter()
    eps = run_episodes(ctrl, episode_seeds, max_steps=plant.MAX_EPISODE_STEPS, plant=plant)
    return {"model": name, "seed": seed, "episodes": eps, "seconds": time.perf_counter() - tic, **latency(eps)}


def summarize_controls(plant_name: str, controls: Sequence[dict[str, Any]], names: Sequence[str]) -> dict[str, Any]:
    """Per controller: ``summarize_seeds`` over its model seeds with the plant's success test, minus the return as the
    cost compared (lower is better), what it knows, its time."""
    out: dict[str, Any] = {}
    for m in names:
        rows = sorted((c for c in controls if c["model"] == m), key=lambda c: c["seed"])
        entry = summarize_seeds([r["episodes"] for r in rows], None if m == REFERENCE else [r["seed"] for r in rows], success=SUCCESS[plant_name])
        entry["outcomes"]["cost"] = [[-r for r in row] for row in entry["outcomes"]["return"]]  # minus the return: lower is better
        entry["seeds"] = entry.pop("model_seeds")
        entry["knows"] = "physics" if m == REFERENCE else KNOWS[plant_name]
        entry["seconds"] = float(sum(r["seconds"] for r in rows))
        entry["ms_per_plan"] = float(np.median([r["ms_per_plan"] for r in rows]))
        out[m] = entry
    return out


def run_all(fn: Callable[[Any], Any], items: Sequence[Any], jobs: int, pin_kernels: bool = False, desc: str = "work") -> list[Any]:
    """``[fn(x) for x in items]`` by ``nodempc.parallel.map``: one torch thread each, so the numbers do not depend on
    ``jobs``; ``pin_kernels`` for training (the train stage's kernels), the native ones for planning and prediction,
    as their stages."""
    return parallel.map(fn, items, jobs, pin=pin_kernels, desc=desc)
