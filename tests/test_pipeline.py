"""The real DVC pipeline on tiny params, in a temporary copy of the repo, with a real MLflow store."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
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
        assert 0 < train["test_mse"] < 10 and train["iterations"] == 60 and train["parameters"] > 0 and train["macs_per_step"] > 0
        assert json.loads((root / "metrics/timings" / f"train_{m}.json").read_text())["train_seconds"] > 0
        assert (root / "data/models" / m / "seed0.pt").is_file()
        assert (root / "metrics/train" / f"{m}_loss.csv").read_text().startswith("iteration,loss")
    horizon = json.loads((root / "metrics/horizon.json").read_text())
    for m in ("gru", "mlp", "node"):
        assert set(horizon[m]) == {"reset", "energy_bounded", "swing_up"}
        for metrics in horizon[m].values():
            assert 1 <= metrics["valid_horizon"] <= 20 and metrics["angle_err_1"] >= 0
    mpc = json.loads((root / "metrics/mpc.json").read_text())
    assert set(mpc) == {"oracle", "gru", "mlp", "node", "oracle_report", "random"}
    ms = json.loads((root / "metrics/timings/mpc.json").read_text())
    assert ms["oracle/ms_per_action"] > 10 * ms["random/ms_per_action"]  # planning takes time; random does not
    for s in mpc.values():
        assert s["episodes"] == 2 and 0 <= s["success_rate"] <= 1 and 1 <= s["mean_steps"] <= 30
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


def _partial_files(root: Path) -> list[Path]:
    """Temporary files or folders of an unfinished write (io.atomic_path, the train stage's model folder)."""
    return [p for d in ("data", "metrics", "report") for p in (root / d).rglob(".*") if ".tmp" in p.name]


@pytest.mark.slow
def test_force_rerun_reproduces_every_output(repo):
    root, env, _ = repo
    lock = (root / "dvc.lock").read_bytes()
    timings = (root / "metrics/timings/train_mlp.json").read_bytes()
    out = _run(["dvc", "repro", "--force"], root, env)
    assert out.stdout.count("Running stage") == 8  # every stage ran again ...
    assert (root / "metrics/timings/train_mlp.json").read_bytes() != timings  # ... and was timed again,
    assert (root / "dvc.lock").read_bytes() == lock  # yet every output hash is the same
    assert "up to date" in _run(["dvc", "status"], root, env).stdout


@pytest.mark.slow
def test_interrupted_repro_leaves_no_partial_output_and_recovers(repo, tmp_path):
    root, env, uri = repo
    lock = (root / "dvc.lock").read_bytes()
    params_path = root / "params.yaml"
    good = params_path.read_text()
    params = yaml.safe_load(good)
    params["train"]["common"]["iterations"] = 200_000  # long enough to be interrupted midway
    params_path.write_text(yaml.safe_dump(params, sort_keys=False))
    log = tmp_path / "repro.log"
    try:
        with log.open("w") as f:  # Ctrl-C in a terminal: SIGINT to dvc, the stage and its worker processes
            proc = subprocess.Popen(["dvc", "repro", "-s", "train@mlp"], cwd=root, env=env, stdout=f, stderr=subprocess.STDOUT,
                                    start_new_session=True)
            deadline = time.monotonic() + 120
            while "training mlp seed" not in log.read_text() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.2)
            time.sleep(2.0)
            os.killpg(proc.pid, signal.SIGINT)
            rc = proc.wait(timeout=120)
    finally:
        params_path.write_text(good)
    assert rc != 0, log.read_text()[-2000:]
    assert "interrupted; earlier outputs are left as they were" in log.read_text()
    assert _partial_files(root) == []
    runs = MlflowClient(uri).search_runs([MlflowClient(uri).get_experiment_by_name("nodempc").experiment_id],
                                         "attributes.run_name = 'train@mlp'", order_by=["attributes.start_time DESC"], max_results=1)
    assert runs[0].info.status == "KILLED"
    # DVC removed the stage's outputs before running it; the next repro puts back the same ones.
    _run(["dvc", "repro"], root, env)
    assert (root / "dvc.lock").read_bytes() == lock
    assert "up to date" in _run(["dvc", "status"], root, env).stdout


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
def test_two_queue_workers_share_one_store(repo):
    """Two `dvc exp run --queue` experiments run by two workers at once: every run lands, none fails on a lock."""
    root, env, uri = repo
    names = ["q-one", "q-two"]
    for name, episodes in zip(names, (1, 3), strict=True):
        _run(["dvc", "exp", "run", "--queue", "-n", name, "-S", f"mpc.episodes={episodes}", "-S", "mpc.seed=7"], root, env)
    _run(["dvc", "queue", "start", "-j", "2"], root, env)
    deadline = time.monotonic() + 400
    while time.monotonic() < deadline:
        status = _run(["dvc", "queue", "status"], root, env).stdout
        if not any(word in status for word in ("Queued", "Running")):
            break
        time.sleep(2)
    _run(["dvc", "queue", "stop", "--kill"], root, env, check=False)
    assert status.count("Success") == 2, status
    logs = "".join(_run(["dvc", "queue", "logs", n], root, env).stdout for n in names)
    assert "locked" not in logs.lower() and "Running stage 'mpc'" in logs
    assert "Running stage 'train" not in logs and "Running stage 'collect'" not in logs  # an mpc param reruns no training
    client = MlflowClient(uri)
    runs = client.search_runs([client.get_experiment_by_name("nodempc").experiment_id], max_results=500)
    for name in names:
        mine = [r for r in runs if r.data.tags.get("nodempc.pipeline", "").startswith(f"{name}-")]
        kinds = {"pipeline" if r.data.tags.get("nodempc.role") == "pipeline" else r.info.run_name: r.info.status for r in mine}
        assert {"pipeline", "mpc", "report"} <= set(kinds) and set(kinds.values()) == {"FINISHED"}, (name, kinds)
    episodes = {r.data.tags["nodempc.pipeline"].split("-")[1]: r.data.metrics["mpc/oracle/episodes"] for r in runs
                if r.info.run_name == "mpc" and r.data.tags.get("nodempc.pipeline", "").startswith("q-")}
    assert episodes == {"one": 1, "two": 3}
