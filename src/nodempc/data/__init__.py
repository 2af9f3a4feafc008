"""Data: random-action transitions of the plant (``collect``), their Parquet layout, validated io, the split and
windows (``table``), the codec between states and the models' features (``codec``), and another plant's episodes and
their layout (``plant_data``)."""

from nodempc.data import plant_data
from nodempc.data.collect import collect, episodes_per_start, rollout_true, sample_starts
from nodempc.data.table import (
    NEXT_COLUMNS,
    SCHEMA,
    START_KINDS,
    STATE_COLUMNS,
    DataError,
    observation_dim,
    observed_trajectories,
    read_table,
    split_by_episode,
    to_windows,
    with_observations,
    write_table,
)

__all__ = [
    "NEXT_COLUMNS", "SCHEMA", "START_KINDS", "STATE_COLUMNS", "DataError", "collect", "episodes_per_start", "observation_dim",
    "observed_trajectories", "plant_data", "read_table", "rollout_true", "sample_starts", "split_by_episode", "to_windows",
    "with_observations", "write_table",
]
