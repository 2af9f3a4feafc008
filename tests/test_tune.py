"""benchmarks/tune.py ranks the training variants on the validation episodes; the test split never takes part."""

import importlib.util
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pytest
import yaml
from conftest import ROOT, tiny_params

from nodempc.config import Params, parse_params
from nodempc.data import collect, split_by_episode, write_table

_spec = importlib.util.spec_from_file_location("tune", ROOT / "benchmarks/tune.py")
tune = sys.modules["tune"] = importlib.util.module_from_spec(_spec)  # a script, not a package: load it by path
_spec.loader.exec_module(tune)

VARIANTS = [("mlp", {"hidden": [16]}, {}), ("mlp", {"hidden": [32, 32]}, {"lr": 3e-3})]


@pytest.fixture(scope="module")
def tiny():
    params = parse_params(tiny_params(Params().model_dump()), "tiny")
    table = collect(1500, 50, "mixture", {"reset": 0.5, "energy_bounded": 0.5}, 20.0, seed=0)
    train, test = split_by_episode(table, 0.2, seed=1)
    return params, train, test


def test_variants_are_ranked_on_validation_and_the_test_split_does_not_choose(tiny):
    params, train, test = tiny
    results = tune.evaluate_variants(params, train, test, VARIANTS, iterations=20)
    assert sorted(r.rank for r in results) == [1, 2]
    best, other = sorted(results, key=lambda r: r.rank)
    assert best.val_loss <= other.val_loss
    assert set(best.val_mse) == {"reset", "energy_bounded"} and all(v > 0 for v in best.val_mse.values())
    # Another test split (the first half of its episodes) changes the test column only.
    episodes = test["episode"].to_numpy()
    half = test.filter(pa.array(episodes < np.median(np.unique(episodes))))
    again = tune.evaluate_variants(params, train, half, VARIANTS, iterations=20)
    assert [(r.rank, r.val_loss, r.val_mse) for r in again] == [(r.rank, r.val_loss, r.val_mse) for r in results]
    assert [r.test_mse for r in again] != [r.test_mse for r in results]
    text = tune.render(results, 20, params.seed, "tune.py")
    assert "| validation MSE, energy_bounded starts | validation MSE, reset starts | train [s] | test MSE (not used to choose) |" in text
    assert f"| mlp | 1 | {best.changed} |" in text and f"Lowest validation loss: mlp: {best.changed}." in text


def test_the_script_runs_on_a_tiny_split(tiny, tmp_path):
    params, train, test = tiny
    write_table(train, tmp_path / "train.parquet")
    write_table(test, tmp_path / "test.parquet")
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params.model_dump()))
    cmd = [sys.executable, str(ROOT / "benchmarks/tune.py"), "--params", "params.yaml", "--iterations", "20",
           "--train", "train.parquet", "--test", "test.parquet", "--out", "tuning.md"]
    subprocess.run(cmd, cwd=tmp_path, check=True, capture_output=True, timeout=300)
    text = (tmp_path / "tuning.md").read_text()
    assert text.count("| mlp |") == 4 and text.count("| node |") == 4 and "20 iterations" in text
