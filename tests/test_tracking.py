"""MLflow tracking: concurrent writers to one sqlite store, pipeline grouping, failed runs."""

import subprocess
import sys
import textwrap

import pytest
from mlflow.tracking import MlflowClient

from nodempc import tracking

WRITER = textwrap.dedent(
    """
    import sys
    from nodempc import tracking
    worker = sys.argv[1]
    for i in range(4):
        with tracking.stage_run("bench", {"worker": worker}, run_name=f"{worker}-{i}") as run:
            run.log_params({"i": i})
            for step in range(300):
                run.log_metrics({"loss": 1.0 / (step + 1)}, step=step)
    """
)


def start_writers(tmp_path, env=None) -> list[subprocess.Popen]:
    """Two WRITER processes, "a" and "b", logging at once to the store ``env`` (default: this process's) names."""
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    return [subprocess.Popen([sys.executable, str(script), w], env=env, stderr=subprocess.PIPE, text=True) for w in ("a", "b")]


def writers_landed(procs: list[subprocess.Popen], uri: str) -> list:
    """Wait for the writers; assert that every run ended FINISHED with all 300 points of its metric; return the runs."""
    errors = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errors
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(tracking.EXPERIMENT)
    runs = client.search_runs([exp.experiment_id], "tags.`nodempc.stage` = 'bench'", max_results=100)
    assert sorted(r.info.run_name for r in runs) == sorted(f"{w}-{i}" for w in "ab" for i in range(4))
    for r in runs:
        assert r.info.status == "FINISHED" and len(client.get_metric_history(r.info.run_id, "loss")) == 300
    return runs


def test_two_concurrent_writers_lose_no_run(tmp_path, mlflow_store):
    runs = writers_landed(start_writers(tmp_path), mlflow_store)
    client = MlflowClient(mlflow_store)
    exp = client.get_experiment_by_name(tracking.EXPERIMENT)
    parents = client.search_runs([exp.experiment_id], "tags.`nodempc.role` = 'pipeline'")
    assert len({r.data.tags["nodempc.pipeline"] for r in runs}) == 2 and len(parents) == 2  # one group per params


def test_failed_stage_run_ends_failed_and_experiments_group_apart(existing_store, monkeypatch):
    with pytest.raises(ValueError, match="boom"), tracking.stage_run("x", {"a": 1}):
        raise ValueError("boom")
    monkeypatch.setenv("DVC_EXP_NAME", "my-exp")
    with tracking.stage_run("x", {"a": 1}) as run:
        run_id = run.run_id
    client = MlflowClient(existing_store)
    exp = client.get_experiment_by_name(tracking.EXPERIMENT)
    statuses = {r.info.run_id: r.info.status for r in client.search_runs([exp.experiment_id], "tags.`nodempc.stage` = 'x'")}
    assert sorted(statuses.values()) == ["FAILED", "FINISHED"]
    tags = client.get_run(run_id).data.tags
    assert tags["nodempc.pipeline"].startswith("my-exp-") and tags["nodempc.dvc_experiment"] == "my-exp"
    assert tracking.artifact_root("sqlite:////tmp/x/mlflow.db") == "file:///tmp/x/mlartifacts"


def test_the_pipeline_run_fails_while_a_stage_run_under_it_failed(existing_store):
    client = MlflowClient(existing_store)

    def parent() -> str:
        exp = client.get_experiment_by_name(tracking.EXPERIMENT)
        found = client.search_runs([exp.experiment_id], "tags.`nodempc.role` = 'pipeline' and tags.`nodempc.pipeline` LIKE '%'",
                                   order_by=["attributes.start_time DESC"], max_results=1)
        return found[0].info.status

    params = {"parent-status": 1}
    with tracking.stage_run("first", params):
        pass
    assert parent() == "FINISHED"
    with pytest.raises(ValueError, match="boom"), tracking.stage_run("second", params):
        raise ValueError("boom")
    assert parent() == "FAILED"
    with tracking.stage_run("first", params):  # another stage succeeding does not hide the failure
        pass
    assert parent() == "FAILED"
    with tracking.stage_run("second", params):  # its rerun succeeding does
        pass
    assert parent() == "FINISHED"


def test_child_runs_nest_under_their_run_with_its_tags(existing_store):
    with tracking.stage_run("loop", {"a": 1}, tags={"nodempc.model": "node"}) as run:
        for r in range(2):
            with run.child(f"round {r}", {"nodempc.round": str(r)}) as child:
                child.log_metrics({"x": float(r)})
    client = MlflowClient(existing_store)
    exp = client.get_experiment_by_name(tracking.EXPERIMENT)
    children = client.search_runs([exp.experiment_id], f"tags.`mlflow.parentRunId` = '{run.run_id}'")
    assert sorted(c.info.run_name for c in children) == ["round 0", "round 1"]
    for c in children:
        assert c.info.status == "FINISHED" and c.data.tags["nodempc.model"] == "node"
        assert c.data.metrics["x"] == float(c.data.tags["nodempc.round"])
