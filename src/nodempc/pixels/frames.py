"""Frames of Acrobot-v1 from its own ``render()``: grayscale, downsampled, stored beside the true states.

Gymnasium's ``AcrobotEnv.render()`` (``render_mode="rgb_array"``) draws a 500x500 picture of the two links, the
joints and the goal line from the two angles alone: a frame carries no velocity, so pixels are a partial
observation like ``observe.kind: angles`` (``nodempc.observation``). A frame here is that picture in grayscale,
inverted (the white background 0, the black goal line 255, the links about 112), box-filtered down to ``size`` x
``size`` pixels (PIL's ``Image.reduce``-like area average through ``resize(..., BOX)``): uint8, deterministic given the
state, byte-identical on every rerun.

Rendering costs about 7-10 ms a frame on this machine kind (``docs/pixels.md``), so ``render_states`` spreads the
states over worker processes, each with an env of its own, in fixed chunks: the result does not depend on the
number of workers.

The episodes are stored one row per step (``FRAME_SCHEMA``): the frame as ``size * size`` bytes, the true state
(evaluation and diagnostics only: no model or planner of ``nodempc.pixels`` reads it), the action taken after the
frame (-1 at an episode's last frame) and the env's ``terminated`` signal at that step (the tip above the line).
``read_frames`` validates every part and names the file and the problem.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from nodempc import parallel
from nodempc.data.table import NEXT_COLUMNS, STATE_COLUMNS, DataError
from nodempc.io import atomic_path
from nodempc.plants import acrobot

CHUNK = 256  # states per render task: the split of the work never changes a frame
SIZES = (16, 32, 48, 64)  # [px] frame sizes nodempc renders (16: tests; 48 or 64: the study)
STUDIES = Path("presets/studies.yaml")
SPEC_KEYS = ("size", "train_episodes", "test_episodes")  # what the frames stage renders: pixels.study's keys (its DVC params)


@dataclass(frozen=True)
class FrameSpec:
    """The frames the ``frames`` stage renders: ``size`` px, of ``train_episodes`` / ``test_episodes`` split episodes."""

    size: int
    train_episodes: int
    test_episodes: int


def read_spec(path: str | Path = STUDIES) -> FrameSpec:
    """``presets/studies.yaml``'s ``pixels.study`` size and episode counts; each must be set there (the stage's params)."""
    path = Path(path)
    try:
        spec: Any = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise DataError(f"{path}: not readable ({err})") from None
    for key in ("pixels", "study"):
        spec = spec.get(key) if isinstance(spec, dict) else None
        if not isinstance(spec, dict):
            raise DataError(f"{path}: pixels.study must be a mapping holding {list(SPEC_KEYS)}")
    missing = [k for k in SPEC_KEYS if k not in spec]
    if missing:
        raise DataError(f"{path}: pixels.study must set {missing} (the frames stage renders what they say)")
    bad = [k for k in SPEC_KEYS if not isinstance(spec[k], int) or isinstance(spec[k], bool) or spec[k] < 1]
    if bad:
        raise DataError(f"{path}: pixels.study.{bad[0]}: a whole number >= 1, got {spec[bad[0]]!r}")
    if spec["size"] not in SIZES:
        raise DataError(f"{path}: pixels.study.size: {spec['size']} px; choose one of {list(SIZES)}")
    return FrameSpec(**{k: spec[k] for k in SPEC_KEYS})


def split_episodes(table: pa.Table, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` full-length episodes of a transitions table, evenly spaced over it: (E, T + 1, 4) states, (E, T) actions, ids.

    Evenly spaced, not the first ``n``: a split's episodes come grouped by start distribution, and only the
    ``energy_bounded`` starts reach the line (the termination head's positives). An episode cut short (the last one
    of a collection) is left out; fewer than ``n`` full-length episodes is a ``DataError``.
    """
    ep, t = table["episode"].to_numpy(), table["t"].to_numpy()
    order = np.lexsort((t, ep))
    ids, first, counts = np.unique(ep[order], return_index=True, return_counts=True)
    length = int(counts.max())
    full = np.flatnonzero(counts == length)
    if len(full) < n:
        raise DataError(f"{len(full)} full-length episodes, {n} asked for")
    full = full[np.unique(np.linspace(0, len(full) - 1, min(n, len(full))).round().astype(int))]
    rows = order[first[full][:, None] + np.arange(length)]  # (E, T) row indices, each episode's steps in order
    if not np.array_equal(t[rows], np.broadcast_to(t[rows[:, :1]] + np.arange(length), rows.shape)):
        raise DataError("an episode's steps are not consecutive")
    s = np.stack([table[c].to_numpy() for c in STATE_COLUMNS], -1)
    last = np.stack([table[c].to_numpy() for c in NEXT_COLUMNS], -1)[rows[:, -1]]
    states = np.concatenate([s[rows], last[:, None]], 1)
    return states, table["action"].to_numpy()[rows].astype(np.int64), ids[full].astype(np.int64)


def frame_schema(size: int) -> pa.Schema:
    """One step of an episode: its frame (``size * size`` uint8 bytes, row-major), true state, action and termination."""
    return pa.schema(
        [
            pa.field("episode", pa.int32(), nullable=False),
            pa.field("t", pa.int32(), nullable=False),
            *[pa.field(c, pa.float64(), nullable=False) for c in STATE_COLUMNS],
            pa.field("action", pa.int8(), nullable=False),  # after this frame; -1 at the episode's last frame
            pa.field("terminated", pa.bool_(), nullable=False),  # Acrobot-v1's signal at this step: the tip above the line
            pa.field("frame", pa.binary(size * size), nullable=False),
        ],
        metadata={b"nodempc.frame_size": str(size).encode()},
    )


def _check_size(size: int) -> None:
    if size not in SIZES:
        raise ValueError(f"frame size {size}: choose one of {list(SIZES)} px")


_ENV = None


def _env():  # noqa: ANN202 - a worker's own Acrobot-v1, made once per process
    global _ENV
    if _ENV is None:
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        import gymnasium as gym

        _ENV = gym.make("Acrobot-v1", render_mode="rgb_array")
        _ENV.reset(seed=0)
    return _ENV


def _render_chunk(args: tuple[np.ndarray, int]) -> np.ndarray:
    """(n, 4) states -> (n, size, size) uint8 frames, rendered by Acrobot-v1 itself (module docstring)."""
    from PIL import Image

    states, size = args
    env = _env().unwrapped
    out = np.empty((len(states), size, size), dtype=np.uint8)
    for i, s in enumerate(states):
        env.state = np.asarray(s, dtype=np.float64)
        rgb = env.render()
        gray = Image.fromarray(np.ascontiguousarray(rgb)).convert("L").resize((size, size), Image.Resampling.BOX)
        out[i] = 255 - np.asarray(gray, dtype=np.uint8)
    return out


def render_states(states: np.ndarray, size: int, workers: int = 1) -> np.ndarray:
    """(N, 4) states -> (N, size, size) uint8 frames; ``workers`` processes (1: here), the same bytes for any count."""
    _check_size(size)
    states = np.asarray(states, dtype=np.float64).reshape(-1, 4)
    chunks = [(states[i : i + CHUNK], size) for i in range(0, len(states), CHUNK)]
    if not chunks:
        return np.empty((0, size, size), dtype=np.uint8)
    parts = parallel.map(_render_chunk, chunks, workers, pin=None, threads=None, desc=f"render {len(states)} frames", every=30)
    return np.concatenate(parts)


@dataclass(frozen=True)
class FrameEpisodes:
    """Episodes of frames: frames (E, T + 1, S, S) uint8, true states (E, T + 1, 4), actions (E, T) and the env's
    terminated signal (E, T + 1) at every step; ``episodes`` (E,) the source episodes' ids."""

    frames: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    terminated: np.ndarray
    episodes: np.ndarray

    @property
    def size(self) -> int:
        return int(self.frames.shape[-1])

    def __len__(self) -> int:
        return int(self.frames.shape[0])


def frame_episodes(states: np.ndarray, actions: np.ndarray, episodes: Sequence[int], size: int, workers: int = 1) -> FrameEpisodes:
    """Render (E, T + 1, 4) true trajectories under their (E, T) actions into ``FrameEpisodes``."""
    states = np.asarray(states, dtype=np.float64)
    e, t1 = states.shape[:2]
    frames = render_states(states.reshape(-1, 4), size, workers).reshape(e, t1, size, size)
    return FrameEpisodes(frames, states, np.asarray(actions, dtype=np.int64), np.asarray(acrobot.is_terminal(states), dtype=bool),
                         np.asarray(episodes, dtype=np.int64))


def to_table(data: FrameEpisodes) -> pa.Table:
    e, t1 = data.frames.shape[:2]
    actions = np.concatenate([data.actions, np.full((e, 1), -1, dtype=np.int64)], 1)
    cols = {"episode": pa.array(np.repeat(data.episodes, t1).astype(np.int32)), "t": pa.array(np.tile(np.arange(t1, dtype=np.int32), e))}
    for k, c in enumerate(STATE_COLUMNS):
        cols[c] = pa.array(data.states[..., k].ravel())
    cols["action"] = pa.array(actions.ravel().astype(np.int8))
    cols["terminated"] = pa.array(data.terminated.ravel())
    flat = data.frames.reshape(e * t1, -1)
    cols["frame"] = pa.FixedSizeBinaryArray.from_buffers(pa.binary(flat.shape[1]), len(flat), [None, pa.py_buffer(flat.tobytes())])
    return pa.table(cols, schema=frame_schema(data.size))


def write_frames(data: FrameEpisodes, path: str | Path) -> None:
    """Write ``data`` to Parquet atomically (byte-identical for identical frames)."""
    with atomic_path(path) as tmp:
        pq.write_table(to_table(data), tmp, compression="zstd")


def read_frames(path: str | Path) -> FrameEpisodes:
    """Read and validate a frames file written by ``write_frames``; raise ``DataError`` naming the file and the problem."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: frames file not found (render it: dvc repro stages/pixels/dvc.yaml)")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as err:
        raise DataError(f"{path}: not a readable Parquet file ({err})") from None
    meta = table.schema.metadata or {}
    try:
        size = int(meta[b"nodempc.frame_size"])
        _check_size(size)
    except (KeyError, ValueError):
        raise DataError(f"{path}: no valid frame size in its metadata (nodempc.frame_size): not a frames file of nodempc") from None
    expected = frame_schema(size)
    for field in expected:
        if field.name not in table.schema.names:
            raise DataError(f"{path}: missing column {field.name!r}")
        got = table.schema.field(field.name).type
        if got != field.type:
            raise DataError(f"{path}: column {field.name!r} has type {got}, expected {field.type} ({size}x{size} uint8 frames)")
    if table.num_rows == 0:
        raise DataError(f"{path}: holds no frames")
    ep, t = table["episode"].to_numpy(), table["t"].to_numpy()
    ids, counts = np.unique(ep, return_counts=True)
    if len(set(counts)) != 1:
        raise DataError(f"{path}: episodes of different lengths ({sorted(set(counts))[:4]} steps): a truncated file?")
    e, t1 = len(ids), int(counts[0])
    order = np.lexsort((t, ep))
    if not (np.array_equal(ep[order], np.repeat(ids, t1)) and np.array_equal(t[order], np.tile(np.arange(t1), e))):
        raise DataError(f"{path}: each episode's steps must be 0..{t1 - 1}, each once")
    states = np.stack([table[c].to_numpy()[order] for c in STATE_COLUMNS], -1).reshape(e, t1, 4)
    if not np.isfinite(states).all():
        raise DataError(f"{path}: the true states hold NaN or infinite values")
    actions = table["action"].to_numpy()[order].reshape(e, t1).astype(np.int64)
    if (actions[:, -1] != -1).any() or actions[:, :-1].min() < 0 or actions[:, :-1].max() >= acrobot.N_ACTIONS:
        raise DataError(f"{path}: column 'action' must be 0..{acrobot.N_ACTIONS - 1} before an episode's last frame and -1 at it")
    buf = table["frame"].combine_chunks()
    frames = np.frombuffer(buf.buffers()[1], dtype=np.uint8, count=len(buf) * size * size, offset=buf.offset * size * size)
    frames = frames.reshape(len(buf), size, size)[order].reshape(e, t1, size, size)
    terminated = table["terminated"].to_numpy(zero_copy_only=False)[order].reshape(e, t1)
    return FrameEpisodes(frames, states, actions[:, :-1], terminated.astype(bool), ids.astype(np.int64))
