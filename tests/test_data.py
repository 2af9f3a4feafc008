"""Collection, the Parquet layout and its validation, the split and the windows."""

import hashlib

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from nodempc.data import (
    SCHEMA,
    DataError,
    collect,
    episodes_per_start,
    read_table,
    sample_starts,
    split_by_episode,
    to_windows,
    write_table,
)
from nodempc.plants import acrobot


def _collect(seed=0, **kw):
    args = {"samples": 1000, "episode_length": 50, "start": "mixture", "mixture": {"reset": 0.5, "energy_bounded": 0.5}, "max_energy": 20.0}
    args.update(kw)
    return collect(seed=seed, **args)


def test_collect_layout_and_consistency():
    table = _collect()
    assert table.schema.equals(SCHEMA) and table.num_rows == 1000
    s = np.stack([table[c].to_numpy() for c in ("th1", "th2", "dth1", "dth2")], -1)
    nxt = np.stack([table[f"next_{c}"].to_numpy() for c in ("th1", "th2", "dth1", "dth2")], -1)
    np.testing.assert_allclose(acrobot.step(s, table["action"].to_numpy()), nxt, atol=1e-12)
    ep, t = table["episode"].to_numpy(), table["t"].to_numpy()
    same = ep[1:] == ep[:-1]  # consecutive rows of an episode chain: next state = following state
    np.testing.assert_array_equal(nxt[:-1][same], s[1:][same])
    assert set(np.unique(t)) == set(range(50))
    assert set(table["start"].to_pylist()) == {"reset", "energy_bounded"}


def test_same_seed_gives_byte_identical_parquet(tmp_path):
    digests = []
    for i in range(2):
        write_table(_collect(seed=3), tmp_path / f"{i}.parquet")
        digests.append(hashlib.sha256((tmp_path / f"{i}.parquet").read_bytes()).hexdigest())
    assert digests[0] == digests[1]
    write_table(_collect(seed=4), tmp_path / "other.parquet")
    assert hashlib.sha256((tmp_path / "other.parquet").read_bytes()).hexdigest() != digests[0]


def test_start_distributions():
    rng = np.random.default_rng(0)
    assert np.all(np.abs(sample_starts("reset", 100, rng)) <= 0.1)
    eb = sample_starts("energy_bounded", 500, rng, max_energy=0.0)
    assert eb.shape == (500, 4) and np.all(acrobot.energy(eb) < 0.0)
    box = sample_starts("box", 2000, rng)
    assert np.all(np.abs(box) <= acrobot.STATE_HIGH) and np.abs(box[:, 3]).max() > 20
    with pytest.raises(ValueError, match="unknown start"):
        sample_starts("uniform", 3, rng)
    assert episodes_per_start("mixture", {"reset": 0.3, "energy_bounded": 0.3, "box": 0.4}, 7) == {"reset": 2, "energy_bounded": 2, "box": 3}


def test_read_table_rejects_bad_files(tmp_path):
    good = _collect()
    with pytest.raises(DataError, match="file not found"):
        read_table(tmp_path / "missing.parquet")
    (tmp_path / "corrupt.parquet").write_bytes(b"PAR1 this is not parquet")
    with pytest.raises(DataError, match="corrupt.parquet: not a readable Parquet file"):
        read_table(tmp_path / "corrupt.parquet")
    write_table(good, tmp_path / "good.parquet")
    data = (tmp_path / "good.parquet").read_bytes()
    (tmp_path / "truncated.parquet").write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match="truncated.parquet: not a readable"):
        read_table(tmp_path / "truncated.parquet")
    pq.write_table(good.drop_columns(["next_th2"]), tmp_path / "missing_col.parquet")
    with pytest.raises(DataError, match=r"missing columns \['next_th2'\]"):
        read_table(tmp_path / "missing_col.parquet")
    pq.write_table(good.set_column(good.schema.get_field_index("action"), "action", good["action"].cast(pa.float32())), tmp_path / "dtype.parquet")
    with pytest.raises(DataError, match="column 'action' has type float"):
        read_table(tmp_path / "dtype.parquet")
    th1 = good["th1"].to_numpy().copy()
    th1[5] = np.nan
    pq.write_table(good.set_column(good.schema.get_field_index("th1"), SCHEMA.field("th1"), pa.array(th1)), tmp_path / "nan.parquet")
    with pytest.raises(DataError, match="'th1' holds 1 NaN"):
        read_table(tmp_path / "nan.parquet")
    pq.write_table(good.slice(0, 0), tmp_path / "empty.parquet")
    with pytest.raises(DataError, match="holds no rows"):
        read_table(tmp_path / "empty.parquet")
    assert read_table(tmp_path / "good.parquet").equals(good)


def test_split_by_episode():
    table = _collect(samples=2000)
    train, test = split_by_episode(table, 0.25, seed=0)
    tr, te = set(train["episode"].to_pylist()), set(test["episode"].to_pylist())
    assert not tr & te and len(te) == 10 and len(tr) == 30
    again = split_by_episode(table, 0.25, seed=0)[1]
    assert again.equals(test)
    with pytest.raises(DataError, match="empty side"):
        split_by_episode(_collect(samples=100), 0.2, seed=0)


def test_windows_stay_within_episodes():
    table = _collect(samples=200, episode_length=20)
    states, actions, dts = to_windows(table, 5)
    assert states.shape == (10 * 16, 6, 4) and actions.shape == (160, 5)
    np.testing.assert_allclose(acrobot.step(states[:, 2], actions[:, 2]), states[:, 3], atol=1e-12)
