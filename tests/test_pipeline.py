"""The real DVC pipeline on tiny params, in a temporary copy of the repo, with a real MLflow store."""

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import ROOT, tiny_params
from mlflow.tracking import MlflowClient

BIN = Path(sys.executable).parent
TRACKED = ["dvc.yaml", "params.yaml", "stages", "src", "presets", ".dvc/config", ".dvcignore", ".gitignore", "pyproject.toml"]


def _run(cmd, cwd, env, check=True):
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    if check and out.returncode != 0:
        raise AssertionError(f"{cmd} failed ({out.returncode}):\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}")
    return out


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    """A git repo holding the project's pipeline files and tiny params, after one full `dvc repro`."""
    root = tmp_path_factory.mktemp("repo")
    for name in TRACKED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, root / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        elif src.exists():
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src, root / name)
    params = tiny_params(yaml.safe_load((root / "params.yaml").read_text()))
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    store = tmp_path_factory.mktemp("store") / "mlflow.db"
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", "MLFLOW_TRACKING_URI": f"sqlite:///{store}",
           "DVC_NO_ANALYTICS": "1", "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t"}
    env.pop("DVC_ROOT", None)
    _run(["git", "init", "-q"], root, env)
    _run(["git", "add", "-A"], root, env)
    _run(["git", "commit", "-qm", "tiny"], root, env)
    _run(["dvc", "repro"], root, env)
    return root, env, f"sqlite:///{store}"


@pytest.mark.slow
def test_pipeline_outputs_are_sane(repo):
    root, _, _ = repo
    for m in ("gru", "mlp", "node"):
        train = json.loads((root / "metrics/train" / f"{m}.json").read_text())
        assert 0 < train["test_mse"] < 10 and train["iterations"] == 60 and train["parameters"] > 0 and train["train_seconds"] > 0
        assert (root / "data/models" / m / "seed0.pt").is_file()
        assert (root / "metrics/train" / f"{m}_loss.csv").read_text().startswith("iteration,loss")
    horizon = json.loads((root / "metrics/horizon.json").read_text())
    for m in ("gru", "mlp", "node"):
        assert set(horizon[m]) == {"reset", "energy_bounded", "swing_up"}
        for metrics in horizon[m].values():
            assert 1 <= metrics["valid_horizon"] <= 20 and metrics["angle_err_1"] >= 0
    mpc = json.loads((root / "metrics/mpc.json").read_text())
    assert set(mpc) == {"oracle", "gru", "mlp", "node", "oracle_report", "random"}
    assert mpc["oracle"]["ms_per_action"] > 10 * mpc["random"]["ms_per_action"]  # planning takes time; random does not
    for s in mpc.values():
        assert s["episodes"] == 2 and 0 <= s["success_rate"] <= 1 and 1 <= s["mean_steps"] <= 30 and s["ms_per_action"] >= 0
    report = (root / "report/README.md").read_text()
    for fig in ["horizon/error.png", "horizon/traj_reset.png", "mpc/tip_height.png", "mpc/summary.png", "mpc/oracle.gif"]:
        assert f"../metrics/figures/{fig}" in report and (root / "metrics/figures" / fig).stat().st_size > 1000
    assert "figures/learning_curves.png" in report and (root / "report/figures/learning_curves.png").is_file()


@pytest.mark.slow
def test_mlflow_store_holds_the_runs(repo):
    _, _, uri = repo
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("nodempc")
    runs = client.search_runs([exp.experiment_id], max_results=100)
    by_name = {r.info.run_name: r for r in runs}
    expected = {"collect", "split", "train@gru", "train@mlp", "train@node", "horizon", "mpc", "report"}
    assert expected <= set(by_name)
    parents = [r for r in runs if r.data.tags.get("nodempc.role") == "pipeline"]
    assert len(parents) == 1
    for name in expected:
        run = by_name[name]
        assert run.info.status == "FINISHED"
        assert run.data.tags["mlflow.parentRunId"] == parents[0].info.run_id
        assert run.data.tags["nodempc.pipeline"] == parents[0].data.tags["nodempc.pipeline"]
    train = by_name["train@mlp"]
    history = client.get_metric_history(train.info.run_id, "seed0/train/loss")
    assert len(history) == 6 and [m.step for m in history] == [10, 20, 30, 40, 50, 60]
    assert train.data.params["train.common.iterations"] == "60"
    artifacts = {a.path for a in client.list_artifacts(train.info.run_id)} | {a.path for a in client.list_artifacts(train.info.run_id, "model")}
    assert "model/seed0.pt" in artifacts and "mlp.json" in artifacts
    mpc_art = {a.path for a in client.list_artifacts(by_name["mpc"].info.run_id, "figures")}
    assert {"figures/tip_height.png", "figures/oracle.gif"} <= mpc_art
    assert by_name["mpc"].data.metrics["mpc/oracle/episodes"] == 2


@pytest.mark.slow
def test_nothing_to_do_then_only_mpc_and_report_rerun(repo):
    root, env, _ = repo
    again = _run(["dvc", "repro"], root, env)
    assert "Running stage" not in again.stdout
    good = (root / "params.yaml").read_text()
    params = yaml.safe_load(good)
    params["mpc"]["episodes"] = 3
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    status = _run(["dvc", "status", "--json"], root, env)
    assert set(json.loads(status.stdout)) == {"mpc", "report"}
    (root / "params.yaml").write_text(good)
    exp = _run(["dvc", "exp", "run", "-S", "mpc.episodes=3"], root, env)
    ran = [line.split("'")[1] for line in exp.stdout.splitlines() if line.startswith("Running stage")]
    assert ran == ["mpc", "report"]
    assert json.loads((root / "metrics/mpc.json").read_text())["oracle"]["episodes"] == 3


@pytest.mark.slow
def test_bad_params_stop_a_stage_and_keep_outputs(repo):
    root, env, _ = repo
    before = (root / "metrics/collect.json").read_bytes()
    params_path = root / "params.yaml"
    good = params_path.read_text()
    try:
        params = yaml.safe_load(good)
        params["collect"]["samples"] = -3
        params_path.write_text(yaml.safe_dump(params, sort_keys=False))
        out = _run([sys.executable, "stages/collect.py"], root, env, check=False)
    finally:
        params_path.write_text(good)
    assert out.returncode == 2
    errors = [line for line in out.stderr.splitlines() if "ERROR" in line]
    assert len(errors) == 1 and "collect.samples: Input should be greater than 0" in errors[0]
    assert (root / "metrics/collect.json").read_bytes() == before


@pytest.mark.slow
def test_stages_run_twice_give_identical_files(repo, tmp_path):
    root, env, _ = repo
    digests = []
    for i in range(2):
        out = tmp_path / str(i)
        _run([sys.executable, "stages/collect.py", "--out", str(out / "t.parquet"), "--metrics", str(out / "c.json")], root, env)
        _run([sys.executable, "stages/split.py", "--input", str(out / "t.parquet"), "--train", str(out / "train.parquet"),
              "--test", str(out / "test.parquet"), "--metrics", str(out / "s.json")], root, env)
        digests.append([hashlib.sha256((out / f).read_bytes()).hexdigest() for f in ("t.parquet", "train.parquet", "test.parquet")])
    assert digests[0] == digests[1]
    assert digests[0][0] == hashlib.sha256((root / "data/raw/transitions.parquet").read_bytes()).hexdigest()
