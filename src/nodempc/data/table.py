"""The transitions' Parquet layout: its schema, validated reading, atomic writing, the split and windows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from nodempc.io import atomic_path
from nodempc.plants import acrobot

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


class DataError(ValueError):
    """A data file is missing, unreadable, of the wrong schema or holds invalid values."""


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
