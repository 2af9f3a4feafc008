"""Beyond one machine: a tracking server (sqlite and PostgreSQL backends), the DVC remote, and clones standing in
for machines that share a bare git remote, the DVC remote and the server.

Everything here is the real thing, started by the test: `make server` (MLflow's server with --serve-artifacts),
PostgreSQL (initdb and pg_ctl, as the user ``postgres`` when the tests run as root, which PostgreSQL refuses),
`dvc push` / `dvc pull` / `dvc exp push` / `dvc exp pull` and `git clone`.
"""

import glob
import os
import pwd
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import ROOT, Repo, copy_repo, free_port
from mlflow.tracking import MlflowClient
from test_tracking import start_writers, writers_landed

from nodempc import tracking

BIN = Path(sys.executable).parent
STAMP = BIN.parent / ".installed"


def _pg_bin(name: str) -> str | None:
    return shutil.which(name) or next(iter(sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"), reverse=True)), None)


@pytest.fixture(scope="module")
def postgres() -> Iterator[str]:
    """A PostgreSQL server of its own on 127.0.0.1 (trust auth, database ``mlflow``); yields its URI."""
    initdb, pg_ctl = _pg_bin("initdb"), _pg_bin("pg_ctl")
    if not (initdb and pg_ctl):
        pytest.skip("PostgreSQL is not installed (.ci/run installs it)")
    root = Path(tempfile.mkdtemp(prefix="nodempc-pg-"))  # not under pytest's 0700 tmp: the server's user must reach it
    as_user: list[str] = []
    if os.geteuid() == 0:
        pg = pwd.getpwnam("postgres")
        os.chown(root, pg.pw_uid, pg.pw_gid)
        as_user = ["runuser", "-u", "postgres", "--"]
    port = free_port()
    data = root / "data"

    def run(*cmd: str) -> None:
        out = subprocess.run([*as_user, *cmd], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, f"{cmd}: {out.stdout[-1500:]}{out.stderr[-1500:]}"

    run(initdb, "-D", str(data), "-U", "mlflow", "--auth=trust", "-E", "UTF8")
    run(pg_ctl, "-D", str(data), "-l", str(root / "log"), "-w", "-o", f"-p {port} -k {root} -c listen_addresses=127.0.0.1", "start")
    try:
        run(str(Path(pg_ctl).with_name("createdb")) if Path(pg_ctl).with_name("createdb").exists() else "createdb",
            "-h", "127.0.0.1", "-p", str(port), "-U", "mlflow", "mlflow")
        yield f"postgresql://mlflow@127.0.0.1:{port}/mlflow"
    finally:
        subprocess.run([*as_user, pg_ctl, "-D", str(data), "-m", "fast", "-w", "stop"], capture_output=True, timeout=120)
        shutil.rmtree(root, ignore_errors=True)


def start_server(backend: str, artifacts: Path) -> tuple[subprocess.Popen, str]:
    """`make server` (the README's) on a free port with ``backend``; returns the process and its URI once it answers."""
    port = free_port()
    cmd = ["make", "-o", str(STAMP), "server", f"SERVER_PORT={port}", f"SERVER_BACKEND={backend}", f"SERVER_ARTIFACTS={artifacts}"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    uri = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 180
    while True:
        try:
            with urllib.request.urlopen(f"{uri}/health", timeout=5) as r:
                if r.status == 200:
                    return proc, uri
        except OSError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            stop_server(proc)
            raise AssertionError(f"make server did not start: {proc.stderr.read()[-3000:] if proc.stderr else ''}")
        time.sleep(1)


def stop_server(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, 15)
    proc.wait(timeout=60)


@pytest.fixture(params=["sqlite", "postgresql"])
def server(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    backend = f"sqlite:///{tmp_path / 'server.db'}" if request.param == "sqlite" else request.getfixturevalue("postgres")
    proc, uri = start_server(backend, tmp_path / "artifacts")
    try:
        yield uri
    finally:
        stop_server(proc)


@pytest.mark.slow
@pytest.mark.integration
def test_the_pipeline_logs_to_the_server_and_two_writers_lose_nothing(server, pipeline_repo, tmp_path):
    """Stages of the tiny pipeline and two concurrent writers, all against one tracking server; then a registered
    model loads from the server in a fresh process."""
    repo = copy_repo(pipeline_repo, tmp_path, Path(pipeline_repo.uri.removeprefix("sqlite:///")))
    env = {**repo.env, "MLFLOW_TRACKING_URI": server}
    served = Repo(repo.root, env, server)
    writers = start_writers(tmp_path, env)
    served.run(["dvc", "repro", "-f", "-s", "collect"])  # beside the writers
    served.run(["dvc", "repro", "-f", "-s", "train@mlp"])
    writers_landed(writers, server)
    client = MlflowClient(server)
    exp = client.get_experiment_by_name(tracking.EXPERIMENT)
    stages = {r.info.run_name: r for r in client.search_runs([exp.experiment_id], "tags.`nodempc.stage` != 'bench'", max_results=100)}
    assert {"collect", "train@mlp"} <= set(stages) and stages["collect"].inputs.dataset_inputs
    artifacts = {a.path for a in client.list_artifacts(stages["train@mlp"].info.run_id, "model")}
    assert "model/seed0.pt" in artifacts  # proxied through the server (--serve-artifacts)
    load = ("import mlflow; from nodempc import registry; m = mlflow.pyfunc.load_model('models:/nodempc-mlp@champion'); "
            "print(m.predict(registry.example(False, 0)).shape)")
    out = served.run([sys.executable, "-c", load])
    assert "(2, 4)" in out.stdout


def run_queue(repo: Repo, experiments: dict[str, int], jobs: int) -> dict[str, str]:
    """Queue one experiment per (name, mpc.episodes), run them with ``jobs`` workers at once; their logs, once all succeeded."""
    for name, episodes in experiments.items():
        repo.run(["dvc", "exp", "run", "--queue", "-n", name, "-S", f"mpc.episodes={episodes}", "-S", "mpc.seed=7", "-S", "mpc.max_steps=10"])
    repo.run(["dvc", "queue", "start", "-j", str(jobs)])
    try:
        deadline = time.monotonic() + 180
        while "Queued" in repo.run(["dvc", "queue", "status"]).stdout and time.monotonic() < deadline:
            time.sleep(1)
        # `logs --follow` returns when its task ends (it fails on a task still queued).
        logs = {n: repo.run(["dvc", "queue", "logs", "--follow", n]).stdout for n in experiments}
        status = repo.run(["dvc", "queue", "status"]).stdout
    finally:
        repo.run(["dvc", "queue", "stop", "--kill"], check=False)
    assert status.count("Success") == len(experiments), status
    for log in logs.values():
        assert "locked" not in log.lower() and "Running stage 'mpc'" in log and "Running stage 'report'" in log
        assert "Running stage 'train" not in log and "Running stage 'collect'" not in log  # an mpc param reruns no training
    return logs


def experiment_runs(uri: str, name: str, episodes: int) -> None:
    """The store at ``uri`` holds the experiment's runs, FINISHED, in a group of their own, with its number of episodes."""
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(tracking.EXPERIMENT)
    runs = client.search_runs([exp.experiment_id], f"tags.`nodempc.dvc_experiment` = '{name}'", max_results=50)
    kinds = {"pipeline" if r.data.tags.get("nodempc.role") == "pipeline" else r.info.run_name: r.info.status for r in runs}
    assert {"pipeline", "mpc", "report"} <= set(kinds) and set(kinds.values()) == {"FINISHED"}, (name, kinds)
    mpc = [r for r in runs if r.info.run_name == "mpc"]
    assert len(mpc) == 1 and mpc[0].data.metrics["mpc/oracle/episodes"] == episodes


@pytest.mark.slow
@pytest.mark.integration
def test_clones_share_git_the_dvc_remote_and_the_server_and_queue_workers_log_to_either(pipeline_repo, tmp_path):
    """Machine A pushes data and models; B, C and D clone and pull (nothing to rerun). B runs two queued experiments
    with two workers at once, both logging to the tracking server; C runs one queued experiment logging to its own
    sqlite store (the worker, in a temporary copy, finds it through DVC_ROOT); both push them, D pulls both and
    `dvc exp show` lists both."""
    proc, uri = start_server(f"sqlite:///{tmp_path / 'server.db'}", tmp_path / "artifacts")
    try:
        a = copy_repo(pipeline_repo, tmp_path / "a", Path(pipeline_repo.uri.removeprefix("sqlite:///")))
        remote = tmp_path / "dvc-remote"
        env = {**a.env, "MLFLOW_TRACKING_URI": uri}
        a = Repo(a.root, env, uri)
        a.run(["dvc", "remote", "modify", "--local", "shared", "url", str(remote)])
        a.run(["dvc", "push"])
        subprocess.run(["git", "clone", "-q", "--bare", str(a.root), str(tmp_path / "origin.git")], check=True, env=env)
        clones = {}
        for name in ("b", "c", "d"):
            subprocess.run(["git", "clone", "-q", str(tmp_path / "origin.git"), str(tmp_path / name)], check=True, env=env)
            clones[name] = Repo(tmp_path / name, env, uri)
            clones[name].run(["dvc", "remote", "modify", "--local", "shared", "url", str(remote)])
            clones[name].run(["dvc", "pull"])
        b, d = clones["b"], clones["d"]
        local = {k: v for k, v in env.items() if k != "MLFLOW_TRACKING_URI"}  # C: the default store, <repo>/mlflow.db
        c = Repo(clones["c"].root, local, f"sqlite:///{clones['c'].root / 'mlflow.db'}")
        assert "Running stage" not in b.run(["dvc", "repro"]).stdout  # pulled: nothing to rerun, no training
        forced = b.run(["dvc", "repro", "-f", "-s", "mpc"]).stdout
        assert "Running stage 'mpc'" in forced and "Running stage 'train" not in forced  # plans with the pulled models
        b.run(["git", "checkout", "--", "."])
        run_queue(b, {"exp-b": 1, "exp-b2": 2}, jobs=2)
        run_queue(c, {"exp-c": 3}, jobs=1)
        for repo, name in ((b, "exp-b"), (c, "exp-c")):
            repo.run(["dvc", "exp", "push", "origin", name])
            d.run(["dvc", "exp", "pull", "origin", name])
        shown = d.run(["dvc", "exp", "show", "--csv"]).stdout
        assert "exp-b" in shown and "exp-c" in shown
        for name, episodes in (("exp-b", 1), ("exp-b2", 2)):
            experiment_runs(uri, name, episodes)  # on the server
        experiment_runs(c.uri, "exp-c", 3)  # in C's own store, not the server's
        client = MlflowClient(uri)
        assert not client.search_runs([client.get_experiment_by_name(tracking.EXPERIMENT).experiment_id],
                                      "tags.`nodempc.dvc_experiment` = 'exp-c'")
    finally:
        stop_server(proc)
