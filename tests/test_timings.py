"""Timings live beside the metrics, outside DVC's outputs, in one table."""

import json

from nodempc import timings


def test_record_writes_a_file_per_stage_and_one_table(tmp_path):
    timings.record("train@mlp", {"train_seconds": 12.5, "train_seconds_per_seed": [6.0, 6.5]}, root=tmp_path)
    timings.record("mpc", {"oracle/ms_per_action": 17.81}, root=tmp_path)
    assert json.loads((tmp_path / "train_mlp.json").read_text())["train_seconds"] == 12.5
    table = (tmp_path / "README.md").read_text()
    assert "| train_mlp | train_seconds | 12.5 |" in table and "| train_mlp | train_seconds_per_seed | 6, 6.5 |" in table
    assert "| mpc | oracle/ms_per_action | 17.8 |" in table
    timings.record("mpc", {"oracle/ms_per_action": 20.0}, root=tmp_path)  # a rerun replaces its own numbers only
    table = (tmp_path / "README.md").read_text()
    assert "| mpc | oracle/ms_per_action | 20 |" in table and "17.8" not in table and "train_mlp" in table
