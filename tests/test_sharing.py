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
from conftest import ROOT, Repo, copy_repo, free_port, scenario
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
    served.run(["dvc", "repro", "-f", "-s", "train@mlp"])  # beside the writers
    writers_landed(writers, server)
    client = MlflowClient(server)
    exp = client.get_experiment_by_name(tracking.EXPERIMENT)
    stages = {r.info.run_name: r for r in client.search_runs([exp.experiment_id], "tags.`nodempc.stage` != 'bench'", max_results=100)}
    assert "train@mlp" in stages and len(stages["train@mlp"].inputs.dataset_inputs) == 2  # its training and evaluation splits
    artifacts = {a.path for a in client.list_artifacts(stages["train@mlp"].info.run_id, "model")}
    assert "model/seed0.pt" in artifacts  # proxied through the server (--serve-artifacts)
    load = ("import mlflow; from nodempc import registry; m = mlflow.pyfunc.load_model('models:/nodempc-mlp@champion'); "
            "print(m.predict(registry.example(False, 0)).shape)")
    out = served.run([sys.executable, "-c", load])
    assert "(2, 4)" in out.stdout


def queue(repo: Repo, experiments: dict[str, int]) -> None:
    """Queue one experiment per (name, mpc.episodes): a param of the mpc stage only."""
    for name, episodes in experiments.items():
        repo.run(["dvc", "exp", "run", "--queue", "-n", name, "-S", f"mpc.episodes={episodes}"])


def finish_queue(repo: Repo, experiments: dict[str, int]) -> tuple[str, dict[str, str]]:
    """Wait for a started queue: its status and its tasks' logs."""
    try:
        deadline = time.monotonic() + 300
        while "Queued" in repo.run(["dvc", "queue", "status"]).stdout and time.monotonic() < deadline:
            time.sleep(1)
        # `logs --follow` returns when its task ends (it fails on a task still queued).
        logs = {n: repo.run(["dvc", "queue", "logs", "--follow", n]).stdout for n in experiments}
        return repo.run(["dvc", "queue", "status"]).stdout, logs
    finally:
        repo.run(["dvc", "queue", "stop", "--kill"], check=False)


def experiment_runs(uri: str, name: str) -> tuple[dict[str, str], list[float]]:
    """The runs of a DVC experiment in the store at ``uri``: {stage run or "pipeline": status}, and its mpc runs' episodes."""
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(tracking.EXPERIMENT)
    runs = client.search_runs([exp.experiment_id], f"tags.`nodempc.dvc_experiment` = '{name}'", max_results=50)
    kinds = {"pipeline" if r.data.tags.get("nodempc.role") == "pipeline" else r.info.run_name: r.info.status for r in runs}
    return kinds, [r.data.metrics["mpc/oracle/episodes"] for r in runs if r.info.run_name == "mpc"]


@scenario
def published_remote(pipeline_repo: Repo, tmp_path: Path) -> dict:
    """A project publishes its outputs on a read-only HTTP remote (a static file server over a pushed DVC remote, here
    Python's own on 127.0.0.1); a newcomer's fresh clone runs the README's `make repro` with ``REMOTE`` naming it. Returns
    the outputs of both `make repro`s (the second with the server gone) and whether the clone's lock and models are the
    publisher's."""
    a = copy_repo(pipeline_repo, tmp_path / "a", Path(pipeline_repo.uri.removeprefix("sqlite:///")))
    files = tmp_path / "published"
    a.run(["git", "add", "-A"])
    a.run(["git", "commit", "-qm", "the pipeline's results", "--allow-empty"])  # dvc.lock and metrics/: what a clone gets
    a.run(["dvc", "remote", "add", "--local", "publish", str(files)])
    a.run(["dvc", "push", "--remote", "publish"])
    port = free_port()
    server = subprocess.Popen([sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1", "--directory", str(files)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        subprocess.run(["git", "clone", "-q", str(a.root), str(tmp_path / "new")], check=True, env=a.env)
        new = Repo(tmp_path / "new", a.env, a.uri)
        shutil.copy(ROOT / "Makefile", new.root / "Makefile")
        (new.root / ".venv").symlink_to(BIN.parent)
        new.run(["dvc", "remote", "add", "--local", "published", f"http://127.0.0.1:{port}"])
        make = ["make", "-o", ".venv/.installed", "repro", "REMOTE=published"]
        out = {"first": new.run(make).stdout, "status": new.run(["dvc", "status"]).stdout}
        out["lock_equal"] = (new.root / "dvc.lock").read_bytes() == (a.root / "dvc.lock").read_bytes()
        out["models_equal"] = all((new.root / f).read_bytes() == (a.root / f).read_bytes()
                                  for f in (str(p.relative_to(a.root)) for p in (a.root / "data/models").rglob("*.pt")))
        server.terminate()
        server.wait(timeout=30)
        gone = subprocess.run(make, cwd=new.root, env=new.env, capture_output=True, text=True, timeout=600)
        out["unreachable"] = (gone.returncode, gone.stdout + gone.stderr)
        return out
    finally:
        if server.poll() is None:
            server.terminate()


@pytest.mark.integration
def test_a_newcomers_make_repro_pulls_what_a_read_only_http_remote_publishes(published_remote):
    out = published_remote
    assert "Running stage" not in out["first"], out["first"][-2000:]  # pulled: no stage ran, no model was trained here
    assert "up to date" in out["status"].lower() and out["lock_equal"] and out["models_equal"]
    rc, text = out["unreachable"]  # the remote gone: what is here is enough, and nothing runs
    assert rc == 0 and "Running stage" not in text, text[-2000:]


QUEUED = {"b": {"exp-b": 1, "exp-b2": 3}, "c": {"exp-c": 4}}  # the tiny params run 2 episodes: each changes mpc.episodes


@scenario
def clones_share(pipeline_repo: Repo, tmp_path: Path) -> dict:
    """Machine A pushes data and models; B, C and D clone and pull. B runs two queued experiments with two workers at
    once, logging to the tracking server; C runs one queued experiment logging to its own sqlite store (the worker, in a
    temporary copy, finds it through DVC_ROOT); both push them and D pulls both. Runs in the background
    (conftest.SCENARIOS); returns what the test asserts on."""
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
        local = {k: v for k, v in env.items() if k != "MLFLOW_TRACKING_URI"}  # C: the default store, <repo>/mlflow.db
        clones["c"] = Repo(clones["c"].root, local, f"sqlite:///{clones['c'].root / 'mlflow.db'}")
        b, d = clones["b"], clones["d"]
        out = {"pulled_repro": b.run(["dvc", "repro"]).stdout, "forced_mpc": b.run(["dvc", "repro", "-f", "-s", "mpc"]).stdout}
        b.run(["git", "checkout", "--", "."])
        for name, experiments in QUEUED.items():
            queue(clones[name], experiments)
        for name, experiments in QUEUED.items():  # B's two workers and C's one run at once, each clone's queue its own
            clones[name].run(["dvc", "queue", "start", "-j", str(len(experiments))])
        out["queues"] = {name: finish_queue(clones[name], experiments) for name, experiments in QUEUED.items()}
        for name in ("b", "c"):
            exp = next(iter(QUEUED[name]))
            clones[name].run(["dvc", "exp", "push", "origin", exp])
            d.run(["dvc", "exp", "pull", "origin", exp])
        out["shown"] = d.run(["dvc", "exp", "show", "--csv"]).stdout
        out["server"] = {exp: experiment_runs(uri, exp) for exps in QUEUED.values() for exp in exps}
        out["c_store"] = {exp: experiment_runs(clones["c"].uri, exp) for exp in QUEUED["c"]}
        return out
    finally:
        stop_server(proc)


@pytest.mark.slow
@pytest.mark.integration
def test_clones_share_git_the_dvc_remote_and_the_server_and_queue_workers_log_to_either(clones_share):
    out = clones_share
    assert "Running stage" not in out["pulled_repro"]  # pulled: nothing to rerun, no training
    assert "Running stage 'mpc'" in out["forced_mpc"] and "Running stage 'train" not in out["forced_mpc"]  # plans with the pulled models
    for name, (status, logs) in out["queues"].items():
        assert status.count("Success") == len(QUEUED[name]), status
        for log in logs.values():
            assert "locked" not in log.lower() and "Running stage 'mpc'" in log and "Running stage 'report'" in log
            assert "Running stage 'train" not in log and "Running stage 'collect'" not in log  # an mpc param reruns no training
    assert "exp-b" in out["shown"] and "exp-c" in out["shown"]  # D sees both machines' experiments
    for store, names in ((out["server"], QUEUED["b"]), (out["c_store"], QUEUED["c"])):
        for name, episodes in names.items():
            kinds, mpc = store[name]
            assert {"pipeline", "mpc", "report"} <= set(kinds) and set(kinds.values()) == {"FINISHED"}, (name, kinds)
            assert mpc == [episodes]  # one mpc run, grouped under its experiment's own pipeline run
    kinds, mpc = out["server"]["exp-c"]
    assert not kinds and not mpc  # C logged to its own store, not the server
