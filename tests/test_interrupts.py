"""Interrupted and killed stages: no half-written outputs, MLflow runs ended, and the next run completes."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from conftest import ROOT, tiny_params
from mlflow.tracking import MlflowClient

from nodempc import tracking
from nodempc.data import collect, split_by_episode, write_table


@pytest.fixture
def workdir(tmp_path):
    """A folder with tiny params, split data and a slow training config, ready for stages/train.py."""
    params = tiny_params(yaml.safe_load((ROOT / "params.yaml").read_text()))
    params["train"]["common"].update(iterations=100000, seeds=1, workers=2, eval_every=1000)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    table = collect(2000, 50, "mixture", {"reset": 0.5, "energy_bounded": 0.5}, 20.0, seed=0)
    train, test = split_by_episode(table, 0.2, seed=0)
    write_table(train, tmp_path / "train.parquet")
    write_table(test, tmp_path / "test.parquet")
    (tmp_path / "models" / "mlp").mkdir(parents=True)
    (tmp_path / "models" / "mlp" / "seed0.pt").write_bytes(b"previous model")
    (tmp_path / "mlp.json").write_text('{"previous": true}')
    return tmp_path


def default_sigint() -> None:
    """In the child before exec: SIGINT to its default, as in a terminal (a shell's background job inherits it ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_training(workdir: Path, env: dict) -> tuple[subprocess.Popen, str]:
    """Start stages/train.py and wait until training is under way; returns the process and its log so far."""
    cmd = [sys.executable, str(ROOT / "stages/train.py"), "--model", "mlp", "--train", "train.parquet", "--test", "test.parquet",
           "--out", "models/mlp", "--metrics", "mlp.json", "--curve", "mlp_loss.csv"]
    proc = subprocess.Popen(cmd, cwd=workdir, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=default_sigint)
    deadline, head = time.time() + 120, ""
    for line in proc.stdout:
        head += line
        if "training mlp seed" in line or "worker processes" in line or time.time() > deadline:
            break
    time.sleep(1.0)
    return proc, head


def _runs(uri: str):
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("nodempc")
    return client, client.search_runs([exp.experiment_id], "tags.`nodempc.stage` = 'train'")


# Ctrl-C to the stage alone, and `kill` to a stage whose seeds train in worker processes, which must stop
# the workers itself. (Ctrl-C to the stage and its workers at once: the interrupted `dvc repro` in test_pipeline.py.)
@pytest.mark.parametrize(("sig", "seeds"), [(signal.SIGINT, 1), (signal.SIGTERM, 2)])
def test_interrupted_stage_keeps_outputs_and_ends_its_run_killed(workdir, existing_store, sig, seeds):
    params = yaml.safe_load((workdir / "params.yaml").read_text())
    params["train"]["common"]["seeds"] = seeds
    (workdir / "params.yaml").write_text(yaml.safe_dump(params))
    proc, head = _start_training(workdir, dict(os.environ))
    proc.send_signal(sig)
    proc.wait(timeout=60)
    assert proc.returncode == 130
    assert ("in 2 worker processes" in head) == (seeds == 2)
    assert (workdir / "models/mlp/seed0.pt").read_bytes() == b"previous model"
    assert (workdir / "mlp.json").read_text() == '{"previous": true}'
    assert not list(workdir.glob("**/.*tmp*")) and not (workdir / "mlp_loss.csv").exists()
    _, runs = _runs(existing_store)
    assert [r.info.status for r in runs] == ["KILLED"]


def test_sigkilled_stage_run_is_marked_killed_by_the_next_stage(workdir, existing_store):
    proc, _ = _start_training(workdir, dict(os.environ))
    proc.kill()
    proc.wait(timeout=30)
    assert (workdir / "models/mlp/seed0.pt").read_bytes() == b"previous model"
    client, runs = _runs(existing_store)
    assert [r.info.status for r in runs] == ["RUNNING"]  # nothing could end it from inside
    exp = client.get_experiment_by_name("nodempc")
    assert tracking.reap_orphans(client, exp.experiment_id) == 1
    assert client.get_run(runs[0].info.run_id).info.status == "KILLED"
