"""Timings live beside the metrics, outside DVC's outputs, in one table; each stage also records its wall time."""

import argparse
import json
import sys

import pytest
import yaml

from nodempc import cli
from nodempc.config import Params
from nodempc.tracking import timings


@pytest.fixture
def new_process(monkeypatch: pytest.MonkeyPatch):
    """Forget which timing files this process wrote, as a new stage process would."""

    def restart() -> None:
        monkeypatch.setattr(timings, "_WRITTEN", set())

    restart()
    return restart


def test_record_writes_a_file_per_stage_and_one_table(tmp_path, new_process):
    timings.record("train@mlp", {"train_seconds": 12.5, "train_seconds_per_seed": [6.0, 6.5]}, root=tmp_path)
    timings.record("mpc", {"oracle/ms_per_action": 17.81}, root=tmp_path)
    assert json.loads((tmp_path / "train_mlp.json").read_text())["train_seconds"] == 12.5
    table = (tmp_path / "README.md").read_text()
    assert "| train_mlp | train_seconds | 12.5 |" in table and "| train_mlp | train_seconds_per_seed | 6, 6.5 |" in table
    assert "| mpc | oracle/ms_per_action | 17.8 |" in table
    new_process()
    timings.record("mpc", {"gru/ms_per_action": 20.0}, root=tmp_path)  # a rerun replaces its own numbers only
    table = (tmp_path / "README.md").read_text()
    assert "| mpc | gru/ms_per_action | 20 |" in table and "17.8" not in table and "train_mlp" in table


@pytest.mark.parametrize("stage_first", [True, False])
def test_a_run_merges_the_stage_numbers_and_its_wall_time_in_either_order(tmp_path, new_process, stage_first):
    timings.record("mpc", {"oracle/ms_per_action": 1.0, "stale_key": 9.0}, root=tmp_path)  # the previous run
    new_process()
    writes = [{"oracle/ms_per_action": 17.81}, {timings.STAGE_SECONDS: 384.2}]
    for values in writes if stage_first else writes[::-1]:
        timings.record("mpc", values, root=tmp_path)
    assert json.loads((tmp_path / "mpc.json").read_text()) in (
        {"oracle/ms_per_action": 17.81, timings.STAGE_SECONDS: 384.2}, {timings.STAGE_SECONDS: 384.2, "oracle/ms_per_action": 17.81})
    table = (tmp_path / "README.md").read_text()
    assert "| mpc | 384 |" in table  # the wall-time table
    assert f"| mpc | {timings.STAGE_SECONDS} |" not in table and "| mpc | oracle/ms_per_action | 17.8 |" in table
    assert "stale_key" not in table  # nothing of the previous run survives


@pytest.mark.usefixtures("new_process")
def test_run_stage_records_the_wall_time_of_a_dvc_stage(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(Params().model_dump()))
    monkeypatch.setenv("DVC_STAGE", "train@mlp")
    monkeypatch.setattr(sys, "argv", ["train.py", "--model", "mlp"])
    parser = argparse.ArgumentParser()
    parser.add_argument("--model")

    def main(_params, _args):
        timings.record("train@mlp", {"train_seconds": 3.0})

    cli.run_stage("train", main, parser)
    values = json.loads((tmp_path / "metrics/timings/train_mlp.json").read_text())
    assert values["train_seconds"] == 3.0 and values[timings.STAGE_SECONDS] > 0
    assert not (tmp_path / "metrics/timings/train.json").exists()


@pytest.mark.usefixtures("new_process")
def test_run_stage_records_nothing_for_a_failed_stage(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DVC_STAGE", raising=False)
    monkeypatch.setattr(sys, "argv", ["collect.py"])

    def main(_params, _args):
        raise cli.DataError("no such file")

    with pytest.raises(SystemExit) as exc:
        cli.run_stage("collect", main, argparse.ArgumentParser())
    assert exc.value.code == 2 and not (tmp_path / "metrics/timings").exists()


def test_stage_name_outside_dvc_fills_placeholders(monkeypatch):
    monkeypatch.delenv("DVC_STAGE", raising=False)
    assert cli.stage_name("train@{model}", argparse.Namespace(model="node")) == "train@node"
    monkeypatch.setenv("DVC_STAGE", "sub/dvc.yaml:train@gru")
    assert cli.stage_name("train@{model}", argparse.Namespace(model="node")) == "train@gru"
