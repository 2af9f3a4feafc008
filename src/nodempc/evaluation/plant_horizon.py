"""Another plant's valid horizon (``plant`` other than acrobot): open-loop prediction along the oracle's evaluation
trajectories (the states control visits), on their own actions, from every ``predict_every``-th step, until the
largest position error passes ``threshold`` of that position's range (Acrobot's 0.5 rad is 0.08 of its 2 pi).

Shared by the root pipeline's horizon stage and the cross-plant study."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from nodempc.data.codec import state_difference
from nodempc.evaluation.horizon import valid_horizon
from nodempc.models.training import load_checkpoint
from nodempc.planning.episodes import Episode
from nodempc.planning.plant_control import REFERENCE, control_one
from nodempc.plants import get_plant
from nodempc.plants.settings import PlantSettings


def prediction_starts(episodes: Sequence[Episode], context: int, steps: int, every: int) -> list[tuple[int, int]]:
    """(episode, step) starts every ``every`` steps with ``context`` observed steps before and ``steps`` after."""
    return [(i, t) for i, e in enumerate(episodes) for t in range(context, e.steps - steps + 1, every)]


@torch.inference_mode()
def position_errors(plant_name: str, model_path: str, episodes: Sequence[Episode], starts: Sequence[tuple[int, int]], context: int,
                    steps: int) -> np.ndarray:
    """(N, steps + 1) the largest position error (each over its range; angles wrapped, ``codec.state_difference``) of
    open-loop prediction on the episodes' own actions; a recurrent model first reads the ``context`` steps before each start."""
    plant = get_plant(plant_name)
    model = load_checkpoint(model_path)[0]
    x0 = torch.tensor(np.array([episodes[i].states[t] for i, t in starts]), dtype=torch.float32)
    adtype = torch.float32 if plant.ACTION_KIND == "continuous" else torch.int64
    acts = torch.tensor(np.array([episodes[i].actions[t : t + steps] for i, t in starts]), dtype=adtype)
    hidden = None
    if model.recurrent and context:
        hist_s = torch.tensor(np.array([episodes[i].states[t - context : t] for i, t in starts]), dtype=torch.float32)
        hist_a = torch.tensor(np.array([episodes[i].actions[t - context : t] for i, t in starts]), dtype=adtype)
        hidden = model.filter(hist_s, hist_a)
    pred = model.rollout(x0, acts, hidden).double()  # (N, steps, D)
    true = torch.as_tensor(np.array([episodes[i].states[t + 1 : t + steps + 1] for i, t in starts]), dtype=torch.float64)
    pos = list(plant.POSITIONS)
    diff = state_difference(pred, true, plant)[..., pos].numpy()
    scaled = np.abs(diff) / (plant.STATE_HIGH[pos] - plant.STATE_LOW[pos])
    return np.concatenate([np.zeros((len(starts), 1)), scaled.max(-1)], 1)


def oracle_episodes(plant_name: str, s: PlantSettings) -> list[Episode]:
    """The oracle's episodes predicted along: seeds ``s.predict_seed + i`` of the real environment."""
    seeds = [s.predict_seed + i for i in range(s.predict_episodes)]
    return control_one((plant_name, s, REFERENCE, 0, None, seeds))["episodes"]


def predict_one(args: tuple[str, PlantSettings, str, int, str, list[Episode]]) -> dict[str, Any]:
    """One model seed's valid horizons from every start along ``episodes``."""
    plant_name, s, name, seed, model_path, episodes = args
    plant = get_plant(plant_name)
    context = s.window - 1
    starts = prediction_starts(episodes, context, s.predict_steps, s.predict_every)
    err = position_errors(plant_name, model_path, episodes, starts, context, s.predict_steps)
    vh = valid_horizon(err, s.threshold)
    return {"model": name, "seed": seed, "valid_horizon": vh.tolist(), "valid_horizon_s": float(np.median(vh)) * plant.DT,
            "censored": float(np.mean(vh >= s.predict_steps)), "starts": len(starts)}


def by_model(preds: Sequence[dict[str, Any]], names: Sequence[str]) -> dict[str, np.ndarray]:
    """Per model: its seeds' valid horizons (seeds, starts), in seed order."""
    return {m: np.array([p["valid_horizon"] for p in sorted((q for q in preds if q["model"] == m), key=lambda q: q["seed"])]) for m in names}


def horizon_rows(plant_name: str, s: PlantSettings, horizons: dict[str, np.ndarray]) -> dict[str, Any]:
    """Per model: the mean over seeds of each seed's median valid horizon, in steps and seconds, and the censored share."""
    dt = get_plant(plant_name).DT
    return {m: {"valid_horizon_steps": float(np.median(h, 1).mean()), "valid_horizon_s": float(np.median(h, 1).mean()) * dt,
                "valid_horizon_s_per_seed": (np.median(h, 1) * dt).tolist(), "censored": float(np.mean(h >= s.predict_steps)),
                "starts": int(h.shape[1]), "seeds": int(h.shape[0])} for m, h in horizons.items()}
