"""Another plant's data (``plant`` other than acrobot): random-action episodes, their Parquet layout, the split and windows.

The layout is Acrobot's (``table.SCHEMA``) with the plant's own state names: ``episode``, ``t``, ``start``, the state
(``plant.STATE_NAMES``), ``action`` (int8 for discrete actions, float64 torques for continuous ones), ``dt`` and the
next state (``next_<name>``). For Acrobot it is ``SCHEMA`` itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from nodempc.data.table import DataError, read_parquet
from nodempc.io import atomic_path
from nodempc.plants import PLANTS
from nodempc.plants.settings import CENTRE, PlantSettings


@dataclass
class Episodes:
    """Random-action episodes of one plant: states (T_i + 1, D), actions (T_i,), and where each started."""

    states: list[np.ndarray]
    actions: list[np.ndarray]
    starts: list[str]

    def subset(self, idx: Sequence[int]) -> Episodes:
        return Episodes([self.states[i] for i in idx], [self.actions[i] for i in idx], [self.starts[i] for i in idx])

    @property
    def transitions(self) -> int:
        return int(sum(len(a) for a in self.actions))


def collect(plant: ModuleType, s: PlantSettings, seed: int) -> Episodes:
    """``s.episodes`` episodes of uniform random actions through the plant's batched dynamics, each ended at its
    termination (the terminating step included) or after ``s.episode_length`` steps. Deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    n_reset = round(s.reset_fraction * s.episodes)
    centre = np.zeros(plant.STATE_DIM)
    centre[0] = CENTRE[plant.NAME]
    cover = np.asarray(s.cover)
    starts = np.concatenate([plant.reset_states(rng, n_reset),
                             rng.uniform(np.maximum(centre - cover, plant.STATE_LOW), np.minimum(centre + cover, plant.STATE_HIGH),
                                         size=(s.episodes - n_reset, plant.STATE_DIM))])
    kinds = ["reset"] * n_reset + ["cover"] * (s.episodes - n_reset)
    if plant.ACTION_KIND == "continuous":
        actions = rng.uniform(plant.ACTION_LOW, plant.ACTION_HIGH, size=(s.episodes, s.episode_length))
    else:
        actions = rng.integers(0, plant.N_ACTIONS, size=(s.episodes, s.episode_length))
    states = np.empty((s.episodes, s.episode_length + 1, plant.STATE_DIM))
    states[:, 0] = plant.wrap_and_clip(starts)
    for t in range(s.episode_length):
        states[:, t + 1] = plant.wrap_and_clip(plant.step(states[:, t], actions[:, t]))
    ended = plant.is_terminal(states[:, 1:])  # (E, L)
    length = np.where(ended.any(1), ended.argmax(1) + 1, s.episode_length)
    return Episodes([states[i, : length[i] + 1] for i in range(s.episodes)], [actions[i, : length[i]] for i in range(s.episodes)], kinds)


def split_indices(n: int, fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """(kept, held out) indices of ``n`` episodes: a seeded permutation, ``fraction`` of them (at least one) held out."""
    order = np.random.default_rng(seed).permutation(n)
    n_out = max(1, round(fraction * n))
    return sorted(order[n_out:].tolist()), sorted(order[:n_out].tolist())


def split(episodes: Episodes, fraction: float, seed: int) -> tuple[Episodes, Episodes]:
    """(kept, held out): ``split_indices`` of the episodes."""
    kept, out = split_indices(len(episodes.states), fraction, seed)
    return episodes.subset(kept), episodes.subset(out)


def windows(episodes: Episodes, length: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every window of ``length`` transitions of every episode long enough: states (N, L + 1, D), actions (N, L), steps (N, L)."""
    s, a = [], []
    for states, actions in zip(episodes.states, episodes.actions, strict=True):
        for t in range(len(actions) - length + 1):
            s.append(states[t : t + length + 1])
            a.append(actions[t : t + length])
    if not s:
        raise DataError(f"no episode holds a window of {length} steps: collect longer episodes")
    actions_arr = np.array(a)
    return np.array(s), actions_arr, np.full(actions_arr.shape, dt)


# -- Parquet ------------------------------------------------------------------------------------------------------

def schema(plant: ModuleType) -> pa.Schema:
    """The plant's transitions layout (Acrobot's is ``table.SCHEMA``)."""
    action = pa.float64() if plant.ACTION_KIND == "continuous" else pa.int8()
    return pa.schema([
        pa.field("episode", pa.int32(), nullable=False),
        pa.field("t", pa.int32(), nullable=False),
        pa.field("start", pa.string(), nullable=False),
        *[pa.field(c, pa.float64(), nullable=False) for c in plant.STATE_NAMES],
        pa.field("action", action, nullable=False),
        pa.field("dt", pa.float64(), nullable=False),
        *[pa.field(f"next_{c}", pa.float64(), nullable=False) for c in plant.STATE_NAMES],
    ])


def to_table(episodes: Episodes, plant: ModuleType, ids: Sequence[int] | None = None) -> pa.Table:
    """One row per transition; episode ``k`` is numbered ``ids[k]`` (default: k)."""
    ids = list(range(len(episodes.states))) if ids is None else list(ids)
    n = [len(a) for a in episodes.actions]
    s = np.concatenate([x[:-1] for x in episodes.states])
    nxt = np.concatenate([x[1:] for x in episodes.states])
    act = np.concatenate(episodes.actions)
    sch = schema(plant)
    cols = {"episode": np.repeat(np.asarray(ids, np.int32), n), "t": np.concatenate([np.arange(k, dtype=np.int32) for k in n]),
            "start": np.repeat(np.asarray(episodes.starts, dtype=object), n).tolist(),
            **{c: s[:, j] for j, c in enumerate(plant.STATE_NAMES)},
            "action": act.astype(np.float64 if plant.ACTION_KIND == "continuous" else np.int8),
            "dt": np.full(len(act), float(plant.DT)), **{f"next_{c}": nxt[:, j] for j, c in enumerate(plant.STATE_NAMES)}}
    return pa.Table.from_pydict(cols, schema=sch)


def from_table(table: pa.Table, plant: ModuleType) -> tuple[Episodes, list[int]]:
    """The episodes of a table ``to_table`` wrote (in episode order), and their numbers."""
    ep, t = table["episode"].to_numpy(), table["t"].to_numpy()
    s = np.stack([table[c].to_numpy() for c in plant.STATE_NAMES], -1)
    nxt = np.stack([table[f"next_{c}"].to_numpy() for c in plant.STATE_NAMES], -1)
    act, start = table["action"].to_numpy(), table["start"].to_pylist()
    ids = sorted(set(ep.tolist()))
    states, actions, starts = [], [], []
    for e in ids:
        rows = np.flatnonzero(ep == e)
        rows = rows[np.argsort(t[rows], kind="stable")]
        states.append(np.concatenate([s[rows], nxt[rows[-1:]]]))
        actions.append(act[rows].astype(np.float64 if plant.ACTION_KIND == "continuous" else np.int64))
        starts.append(start[rows[0]])
    return Episodes(states, actions, starts), ids


def write(table: pa.Table, path: str | Path, plant: ModuleType) -> None:
    if not table.schema.equals(schema(plant)):
        raise DataError(f"{path}: refusing to write a table whose schema is not {plant.NAME}'s")
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def read(path: str | Path, plant: ModuleType) -> pa.Table:
    """Read and validate one plant's transitions; ``DataError`` names the file and the problem (another plant's columns,
    a missing column, a wrong type, non-finite values, broken episodes)."""
    path = Path(path)
    table = read_parquet(path)
    names = set(table.schema.names)
    sch = schema(plant)
    missing = [f.name for f in sch if f.name not in names]
    if missing:
        other = [p for p, m in PLANTS.items() if p != plant.NAME and set(m.STATE_NAMES) <= names]
        hint = f" (it holds {other[0]}'s states: rerun collect for plant {plant.NAME}, dvc repro)" if other else ""
        raise DataError(f"{path}: missing columns {missing}{hint}")
    for f in sch:
        if table.schema.field(f.name).type != f.type:
            raise DataError(f"{path}: column {f.name!r} has type {table.schema.field(f.name).type}, expected {f.type}")
    table = table.select(sch.names)
    if table.num_rows == 0:
        raise DataError(f"{path}: holds no rows")
    for c in (*plant.STATE_NAMES, *(f"next_{c}" for c in plant.STATE_NAMES), "action"):
        values = table[c].to_numpy().astype(np.float64)
        if not np.isfinite(values).all():
            raise DataError(f"{path}: column {c!r} holds {int((~np.isfinite(values)).sum())} NaN or infinite values")
    ep, t = table["episode"].to_numpy(), table["t"].to_numpy()
    s = np.stack([table[c].to_numpy() for c in plant.STATE_NAMES], -1)
    nxt = np.stack([table[f"next_{c}"].to_numpy() for c in plant.STATE_NAMES], -1)
    for e in np.unique(ep):
        rows = np.flatnonzero(ep == e)
        rows = rows[np.argsort(t[rows], kind="stable")]
        if not np.array_equal(t[rows], np.arange(len(rows))):
            raise DataError(f"{path}: episode {int(e)}'s steps are not 0..{len(rows) - 1}")
        if not np.array_equal(nxt[rows[:-1]], s[rows[1:]]):
            raise DataError(f"{path}: episode {int(e)} is not a trajectory (a next state differs from the following state)")
    return table
