"""The pipeline's training of observation-history models under partial observation (stage train, ``observe``).

The observe study (``nodempc.studies.observe``) observes the true states itself, several copies at random drop and noise
levels; the pipeline trains on the observations the collect stage wrote (``data.observed_trajectories``: no state column
is read), one condition, the one of params.yaml's ``observe``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nodempc import parallel
from nodempc.models.belief import BeliefModel
from nodempc.models.belief_training import (
    REFERENCE,
    BeliefTrainConfig,
    BeliefTrainResult,
    Observed,
    build_belief_model,
    load_belief,
    train_belief,
)
from nodempc.models.training import seed_files
from nodempc.seeding import seed_everything


def from_trajectories(episodes: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> Observed:
    """Episodes as ``data.observed_trajectories`` reads them (obs, mask, actions each), stacked: those of the full length
    (``collect.episode_length``; a shorter last episode of the collection is left out, never a cut of the others)."""
    length = max(len(a) for _, _, a in episodes)
    full = [e for e in episodes if len(e[2]) == length]
    return Observed(np.stack([o for o, _, _ in full]).astype(np.float32), np.stack([m for _, m, _ in full]), np.stack([a for _, _, a in full]))


def split_episodes(episodes: Sequence[Any], val_fraction: float, seed: int) -> tuple[list[Any], list[Any]]:
    """(train, validation) episodes: a seeded ``val_fraction`` held out to pick the checkpoint (at least one each side)."""
    n_val = min(len(episodes) - 1, max(1, round(val_fraction * len(episodes))))
    held = set(np.random.default_rng([seed, 99]).permutation(len(episodes))[:n_val].tolist())
    return [e for i, e in enumerate(episodes) if i not in held], [e for i, e in enumerate(episodes) if i in held]


Job = tuple[str, int, dict[str, Any], Sequence[Any], float, BeliefTrainConfig, int, int]  # fit_belief's arguments


def fit_seeds(jobs: Sequence[Job], workers: int) -> list[BeliefTrainResult]:
    """``fit_belief`` of every job with the train stage's pinned kernels and one torch thread, in ``workers`` spawned
    processes (``nodempc.parallel``)."""
    return parallel.map(fit_belief, jobs, workers, pin=True, desc=f"train {len(jobs)} belief models")


def fit_belief(args: Job) -> BeliefTrainResult:
    """One model seed: (name, obs dim, arch, observed episodes, val_fraction, settings, seed, split seed) -> its result
    (pool-friendly). The split seed holds out the same validation episodes for every model seed, as the full-state
    models' training does: the seeds differ in their initial weights and batches only."""
    name, obs_dim, arch, episodes, val_fraction, cfg, seed, split_seed = args
    train, val = split_episodes(episodes, val_fraction, split_seed)
    generator = seed_everything(seed)
    model = build_belief_model(name, obs_dim, **arch)
    return train_belief(name, model, from_trajectories(train), from_trajectories(val), cfg, generator)


def load_history_models(folder: str | Path, names: Sequence[str], obs_dim: int, estimator_context: int) -> dict[str, list[BeliefModel]]:
    """Every seed (``<folder>/<name>/seed<k>.pt``, stage train's) of each trained model, then the ``estimator`` reference."""
    models: dict[str, list[BeliefModel]] = {}
    for name in names:
        models[name] = [load_belief(p)[0] for p in seed_files(folder, name)]
    models[REFERENCE] = [build_belief_model(REFERENCE, obs_dim, context=estimator_context)]
    return models
