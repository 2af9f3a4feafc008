"""The transitions' Parquet layout: its schema, validated reading, atomic writing, the split and windows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from nodempc.io import atomic_path
from nodempc.observation import DIMS, ObservationModel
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



def observation_columns(dim: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The names of a transition's observation channels at its start and its end: (obs_0.., next_obs_0..)."""
    return tuple(f"obs_{k}" for k in range(dim)), tuple(f"next_obs_{k}" for k in range(dim))


def observation_schema(dim: int) -> pa.Schema:
    """``SCHEMA`` with the observations of partial observation (``observe``): each channel NaN where the step was not
    observed, and the masks ``observed`` / ``next_observed``. The true state stays beside them, for evaluation only."""
    now, nxt = observation_columns(dim)
    return pa.schema([*SCHEMA, *[pa.field(c, pa.float64(), nullable=False) for c in now], pa.field("observed", pa.bool_(), nullable=False),
                      *[pa.field(c, pa.float64(), nullable=False) for c in nxt], pa.field("next_observed", pa.bool_(), nullable=False)])


SCHEMAS = {None: SCHEMA, **{d: observation_schema(d) for d in sorted(set(DIMS.values()))}}  # by observation dim (None: none)


def observation_dim(table: pa.Table | pa.Schema) -> int | None:
    """The observation dim of a table written under partial observation; None for the full state's table.

    Raises ``DataError`` for some observation columns without the rest."""
    names = set(table.schema.names if isinstance(table, pa.Table) else table.names)
    extra = {n for n in names if n.startswith(("obs_", "next_obs_")) or n in ("observed", "next_observed")}
    if not extra:
        return None
    dims = [d for d in SCHEMAS if d is not None and extra == set(SCHEMAS[d].names) - set(SCHEMA.names)]
    if not dims:
        raise DataError(f"observation columns {sorted(extra)} are not a whole set (obs_0.., observed, next_obs_0.., next_observed)")
    return dims[0]


def with_observations(table: pa.Table, model: ObservationModel) -> pa.Table:
    """The transitions with what ``model`` shows of each step beside the true state: every episode's states observed
    with the episode's own draws (``model.rng(episode)``), its reset always observed."""
    ep, t = table["episode"].to_numpy(), table["t"].to_numpy()
    s = np.stack([table[c].to_numpy() for c in STATE_COLUMNS], -1)
    s_next = np.stack([table[c].to_numpy() for c in NEXT_COLUMNS], -1)
    obs = np.full((table.num_rows, model.dim), np.nan)
    obs_next, seen, seen_next = obs.copy(), np.zeros(table.num_rows, bool), np.zeros(table.num_rows, bool)
    for e in np.unique(ep):
        rows = np.flatnonzero(ep == e)
        rows = rows[np.argsort(t[rows])]
        o, m = model.observe(np.concatenate([s[rows], s_next[rows[-1:]]]), model.rng(int(e)))
        obs[rows], seen[rows], obs_next[rows], seen_next[rows] = o[:-1], m[:-1], o[1:], m[1:]
    now, nxt = observation_columns(model.dim)
    cols = {**{c: table[c] for c in SCHEMA.names}, **{c: pa.array(obs[:, k]) for k, c in enumerate(now)}, "observed": pa.array(seen),
            **{c: pa.array(obs_next[:, k]) for k, c in enumerate(nxt)}, "next_observed": pa.array(seen_next)}
    return pa.Table.from_pydict(cols, schema=observation_schema(model.dim))


def observed_trajectories(table: pa.Table) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Each episode as a model under partial observation sees it: (T + 1, D) observations (NaN rows where dropped),
    their (T + 1,) mask and the (T,) actions, in episode order. It reads no state column."""
    dim = observation_dim(table)
    if dim is None:
        raise DataError("the transitions hold no observations: collect them under partial observation (params.yaml observe)")
    now, nxt = observation_columns(dim)
    ep, t = table["episode"].to_numpy(), table["t"].to_numpy()
    o = np.stack([table[c].to_numpy() for c in now], -1)
    o_next = np.stack([table[c].to_numpy() for c in nxt], -1)
    m, m_next = table["observed"].to_numpy(), table["next_observed"].to_numpy()
    a = table["action"].to_numpy().astype(np.int64)
    out = []
    for e in np.unique(ep):
        rows = np.flatnonzero(ep == e)
        rows = rows[np.argsort(t[rows])]
        out.append((np.concatenate([o[rows], o_next[rows[-1:]]]), np.concatenate([m[rows], m_next[rows[-1:]]]), a[rows]))
    return out


class DataError(ValueError):
    """A data file is missing, unreadable, of the wrong schema or holds invalid values."""


def write_table(table: pa.Table, path: str | Path) -> None:
    """Write a transitions table to Parquet atomically (byte-identical for identical tables)."""
    if not table.schema.equals(SCHEMAS[observation_dim(table)]):
        raise DataError(f"{path}: refusing to write a table whose schema differs from nodempc's")
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def read_parquet(path: str | Path) -> pa.Table:
    """A Parquet file's table; ``DataError`` where the file is missing or not Parquet."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found (run the stage that writes it: dvc repro)")
    try:
        return pq.read_table(path)
    except (pa.ArrowException, OSError) as err:
        raise DataError(f"{path}: not a readable Parquet file ({err})") from None


def read_table(path: str | Path) -> pa.Table:
    """Read and validate a transitions Parquet file; raise ``DataError`` naming the file and problem."""
    path = Path(path)
    table = read_parquet(path)
    names = set(table.schema.names)
    missing = [f.name for f in SCHEMA if f.name not in names]
    if missing:
        raise DataError(f"{path}: missing columns {missing}")
    try:
        observation_dim(table)
    except DataError as err:
        raise DataError(f"{path}: {err}") from None
    for field in SCHEMA:
        got = table.schema.field(field.name).type
        if got != field.type:
            raise DataError(f"{path}: column {field.name!r} has type {got}, expected {field.type}")
    dim = observation_dim(table)
    schema = SCHEMAS[dim]
    for field in schema:
        if field.name not in SCHEMA.names and table.schema.field(field.name).type != field.type:
            raise DataError(f"{path}: column {field.name!r} has type {table.schema.field(field.name).type}, expected {field.type}")
    table = table.select(schema.names)
    if dim is not None:
        for mask, cols in (("observed", observation_columns(dim)[0]), ("next_observed", observation_columns(dim)[1])):
            seen = table[mask].to_numpy()
            values = np.stack([table[c].to_numpy() for c in cols], -1)
            if not (np.isfinite(values[seen]).all() and np.isnan(values[~seen]).all()):
                raise DataError(f"{path}: observation columns {cols[0]}..{cols[-1]} must be finite where {mask!r} and NaN elsewhere")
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
