"""Random-action Acrobot transitions: start distributions, true rollouts and the collection."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pyarrow as pa
from tqdm import tqdm

from nodempc.data.table import NEXT_COLUMNS, SCHEMA, START_KINDS, STATE_COLUMNS
from nodempc.plants import acrobot

_REJECTION_BATCH = 65_536


def sample_starts(kind: str, n: int, rng: np.random.Generator, max_energy: float = 20.0) -> np.ndarray:
    """Draw (n, 4) start states.

    ``reset`` is Gymnasium's reset, U(-0.1, 0.1) per component (cast to float32 as it does);
    ``box`` is uniform over the whole valid state box; ``energy_bounded`` is that box rejection-
    sampled to mechanical energy below ``max_energy`` [J].
    """
    if kind == "reset":
        return rng.uniform(-0.1, 0.1, size=(n, 4)).astype(np.float32).astype(np.float64)
    if kind == "box":
        return rng.uniform(-acrobot.STATE_HIGH, acrobot.STATE_HIGH, size=(n, 4))
    if kind == "energy_bounded":
        if max_energy <= -acrobot.UPRIGHT_ENERGY:
            raise ValueError(f"max_energy {max_energy} J is below the lowest energy {-acrobot.UPRIGHT_ENERGY:.1f} J")
        found: list[np.ndarray] = []
        count = 0
        while count < n:
            cand = rng.uniform(-acrobot.STATE_HIGH, acrobot.STATE_HIGH, size=(_REJECTION_BATCH, 4))
            keep = cand[acrobot.energy(cand) < max_energy]
            found.append(keep)
            count += len(keep)
        return np.concatenate(found)[:n]
    raise ValueError(f"unknown start distribution {kind!r}; choose one of {START_KINDS}")


def rollout_true(
    starts: np.ndarray, actions: np.ndarray, progress: bool = False, dt: float | np.ndarray = acrobot.DT, exact: bool = False
) -> np.ndarray:
    """The plant, batched: (B, 4) starts and (B, T) actions -> (B, T + 1, 4) states.

    ``dt`` [s] is the plant's step (Gymnasium's ``env.unwrapped.dt``): a number, or (B, T) one per
    transition. ``exact`` integrates the exact flow over each step (``acrobot.exact_step``, a number dt
    only) instead of the plant's one RK4 step.
    """
    states = np.empty((starts.shape[0], actions.shape[1] + 1, 4))
    states[:, 0] = starts
    per_step = isinstance(dt, np.ndarray)
    if exact and per_step:
        raise ValueError("rollout_true: the exact flow takes one dt for the whole batch")
    for t in tqdm(range(actions.shape[1]), desc="collect", disable=not progress, unit="step"):
        if exact:
            states[:, t + 1] = acrobot.exact_step(states[:, t], actions[:, t], dt)
        else:
            states[:, t + 1] = acrobot.step(states[:, t], actions[:, t], dt[:, t] if per_step else dt)
    return states


def episodes_per_start(start: str, mixture: Mapping[str, float], n_episodes: int) -> dict[str, int]:
    """Allocate episodes to start distributions by fraction (largest remainder, deterministic)."""
    fractions = dict(mixture) if start == "mixture" else {start: 1.0}
    raw = {k: f * n_episodes for k, f in fractions.items() if f > 0}
    counts = {k: int(np.floor(v)) for k, v in raw.items()}
    for k in sorted(raw, key=lambda k: (counts[k] - raw[k], k))[: n_episodes - sum(counts.values())]:
        counts[k] += 1
    return counts


def collect(
    samples: int,
    episode_length: int,
    start: str,
    mixture: Mapping[str, float],
    max_energy: float,
    seed: int,
    progress: bool = False,
    timing: str = "fixed",
    dt_range: tuple[float, float] = (0.05, 0.4),
) -> pa.Table:
    """Collect ``samples`` uniformly-random-action transitions in trajectories of ``episode_length``.

    ``timing="fixed"`` steps the plant by Acrobot-v1's 0.2 s; ``"irregular"`` gives every transition its
    own step, uniform over ``dt_range`` [s] (drawn after the actions, so the fixed data's draws stay as they were).
    """
    rng = np.random.default_rng(seed)
    n_episodes = -(-samples // episode_length)
    counts = episodes_per_start(start, mixture, n_episodes)
    kinds = np.concatenate([[k] * c for k, c in counts.items()])
    starts = np.concatenate([sample_starts(k, c, rng, max_energy) for k, c in counts.items()])
    actions = rng.integers(0, acrobot.N_ACTIONS, size=(n_episodes, episode_length))
    if timing == "fixed":
        dts = np.full(actions.shape, acrobot.DT)
    elif timing == "irregular":
        dts = rng.uniform(dt_range[0], dt_range[1], size=actions.shape)
    else:
        raise ValueError(f"unknown timing {timing!r}; choose fixed or irregular")
    states = rollout_true(starts, actions, progress, dt=acrobot.DT if timing == "fixed" else dts)  # (E, L + 1, 4)
    episode = np.repeat(np.arange(n_episodes, dtype=np.int32), episode_length)
    t = np.tile(np.arange(episode_length, dtype=np.int32), n_episodes)
    cols: dict[str, np.ndarray] = {"episode": episode, "t": t, "start": np.repeat(kinds, episode_length)}
    for i, c in enumerate(STATE_COLUMNS):
        cols[c] = states[:, :-1, i].reshape(-1)
    cols["action"] = actions.reshape(-1).astype(np.int8)
    cols["dt"] = dts.reshape(-1)
    for i, c in enumerate(NEXT_COLUMNS):
        cols[c] = states[:, 1:, i].reshape(-1)
    table = pa.table(cols, schema=SCHEMA)
    return table.slice(0, samples)
