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
    assert text.count("| mlp |") == 4 and text.count("| node |") == 4 and text.count("| gru |") == 5 and "20 iterations" in text


def test_the_planner_grid_picks_the_cheapest_setting_every_controller_keeps():
    # The NODE-only grid called 100 x 3 "the cheapest setting that keeps the success" beside a 50 x 2 row that kept it.
    spec = importlib.util.spec_from_file_location("planner_grid", ROOT / "benchmarks/planner_grid.py")
    grid = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(grid)

    def row(c, s, i, success, steps):
        return {"controller": c, "samples": s, "iterations": i, "success_rate": success, "mean_steps": steps, "ms_per_action": 1.0}

    rows = [row("oracle", 50, 2, 1.0, 70.0), row("node", 50, 2, 1.0, 69.0), row("gru", 50, 2, 0.95, 80.0),
            row("oracle", 100, 2, 1.0, 68.0), row("node", 100, 2, 1.0, 69.5), row("gru", 100, 2, 1.0, 69.0),
            row("oracle", 100, 3, 1.0, 67.0), row("node", 100, 3, 1.0, 68.0), row("gru", 100, 3, 1.0, 68.0),
            row("oracle", 50, 3, 1.0, 75.0), row("node", 50, 3, 1.0, 68.0), row("gru", 50, 3, 1.0, 68.0)]
    assert grid.pick(rows, 0.03) == (100, 2)  # 50 x 2: the GRU misses an episode; 50 x 3: the oracle 12% above its best
    assert grid.pick(rows, 0.01) == (100, 3) and grid.pick([r for r in rows if r["samples"] == 50], 0.0) is None
