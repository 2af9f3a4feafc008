"""Random-action Acrobot transitions: collection, the Parquet layout, validation and the split."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from nodempc import acrobot
from nodempc.io import atomic_path

log = logging.getLogger(__name__)

STATE_COLUMNS = ("th1", "th2", "dth1", "dth2")
NEXT_COLUMNS = tuple(f"next_{c}" for c in STATE_COLUMNS)
START_KINDS = ("reset", "energy_bounded", "box")
SCHEMA = pa.schema(
    [
        pa.field("episode", pa.int32(), nullable=False),
        pa.field("t", pa.int32(), nullable=False),
        pa.field("start", pa.string(), nullable=False),
        *[pa.field(c, pa.float64(), nullable=False) for c in STATE_COLUMNS],
        pa.field("action", pa.int8(), nullable=False),
        pa.field("dt", pa.float64(), nullable=False),  # [s] the transition's step (0.2 under collect.timing: fixed)
        *[pa.field(c, pa.float64(), nullable=False) for c in NEXT_COLUMNS],
    ]
)
_REJECTION_BATCH = 65_536


class DataError(ValueError):
    """A data file is missing, unreadable, of the wrong schema or holds invalid values."""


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


def write_table(table: pa.Table, path: str | Path) -> None:
    """Write a transitions table to Parquet atomically (byte-identical for identical tables)."""
    if not table.schema.equals(SCHEMA):
        raise DataError(f"{path}: refusing to write a table whose schema differs from nodempc's")
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def read_table(path: str | Path) -> pa.Table:
    """Read and validate a transitions Parquet file; raise ``DataError`` naming the file and problem."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found (run the stage that writes it: dvc repro)")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as err:
        raise DataError(f"{path}: not a readable Parquet file ({err})") from None
    names = set(table.schema.names)
    missing = [f.name for f in SCHEMA if f.name not in names]
    if missing:
        raise DataError(f"{path}: missing columns {missing}")
    for field in SCHEMA:
        got = table.schema.field(field.name).type
        if got != field.type:
            raise DataError(f"{path}: column {field.name!r} has type {got}, expected {field.type}")
    table = table.select(SCHEMA.names)
    if table.num_rows == 0:
        raise DataError(f"{path}: holds no rows")
    for c in (*STATE_COLUMNS, *NEXT_COLUMNS):
        values = table[c].to_numpy()
        if not np.isfinite(values).all():
            raise DataError(f"{path}: column {c!r} holds {int((~np.isfinite(values)).sum())} NaN or infinite values")
    dts = table["dt"].to_numpy()
    if not (np.isfinite(dts).all() and (dts > 0).all()):
        raise DataError(f"{path}: column 'dt' holds {int((~(np.isfinite(dts) & (dts > 0))).sum())} values that are not positive and finite")
    actions = table["action"].to_numpy()
    if actions.min() < 0 or actions.max() >= acrobot.N_ACTIONS:
        raise DataError(f"{path}: column 'action' holds values outside 0..{acrobot.N_ACTIONS - 1}")
    return table


def split_by_episode(table: pa.Table, test_fraction: float, seed: int) -> tuple[pa.Table, pa.Table]:
    """Split whole episodes into (train, test), seeded; both sides must be non-empty."""
    episodes = np.unique(table["episode"].to_numpy())
    n_test = int(round(test_fraction * len(episodes)))
    if n_test < 1 or n_test >= len(episodes):
        raise DataError(
            f"split: test_fraction {test_fraction} of {len(episodes)} episodes leaves an empty side "
            f"({n_test} test, {len(episodes) - n_test} train); collect more episodes"
        )
    rng = np.random.default_rng(seed)
    test_eps = rng.permutation(episodes)[:n_test]
    is_test = np.isin(table["episode"].to_numpy(), test_eps)
    return table.filter(pa.array(~is_test)), table.filter(pa.array(is_test))


def to_windows(table: pa.Table, length: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All contiguous windows of ``length`` transitions within an episode.

    Returns:
        states: (N, length + 1, 4), actions: (N, length) and steps dt [s]: (N, length), with N windows over all episodes.
    """
    ep = table["episode"].to_numpy()
    s = np.stack([table[c].to_numpy() for c in STATE_COLUMNS], -1)
    s_next = np.stack([table[c].to_numpy() for c in NEXT_COLUMNS], -1)
    a = table["action"].to_numpy().astype(np.int64)
    # A window may start at row i when rows i .. i+length-1 are consecutive steps of one episode.
    t = table["t"].to_numpy()
    n = len(ep) - length + 1
    dts = table["dt"].to_numpy()
    if n <= 0:
        return np.empty((0, length + 1, 4)), np.empty((0, length), dtype=np.int64), np.empty((0, length))
    ok = (ep[length - 1 :] == ep[:n]) & (t[length - 1 :] - t[:n] == length - 1)
    idx = np.flatnonzero(ok)
    offsets = np.arange(length)
    rows = idx[:, None] + offsets  # (N, length)
    states = np.concatenate([s[rows], s_next[rows[:, -1:]]], 1)
    return states, a[rows], dts[rows]
