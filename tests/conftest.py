"""Shared fixtures: a private MLflow store per test, the repo root, tiny params, and the session's pipelines.

The pipelines (one `dvc repro` on tiny params in a temporary git repo, and `dvc repro --force` in a copy
of it) start in a thread of their own before the first test, and the tests that use them run last.
Tests that only read the pipeline's outputs share ``pipeline_repo``; a test that runs DVC or a stage
takes a copy of its own (``repo_copy``).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
# A pipeline command that runs longer than this hangs: the tiny pipeline takes about 3.5 minutes alone on 2 cores, and
# `dvc repro --force` beside the long scenarios took 10 minutes (the test suite's own time is measured, not asserted).
HANG_S = 1500
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DVC_NO_ANALYTICS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
# One intra-op thread for the tests and every process they start (stages, DVC, queue workers): their
# tensors are tiny, and on 2 shared cores a second thread per process mostly waits for the other one
# (the horizon stage on tiny params: 14 s with two threads, 3 s with one; same outputs).
os.environ.setdefault("OMP_NUM_THREADS", "1")

# The environment of the commands the tests run in temporary repos, taken before any test changes it (and
# read from the thread that runs the session's pipelines).
_BASE_ENV = dict(os.environ)

PIXELS_PIPELINE = "stages/pixels/dvc.yaml"  # the frames stage, left out of the root pipeline's `dvc repro`

# What a pipeline run needs of the project; copied into a temporary git repo.
PIPELINE_FILES = ["dvc.yaml", "params.yaml", "stages", "src", "presets", ".dvc/config", ".dvcignore", ".gitignore", "pyproject.toml",
                  "metrics/mbrl.json", "benchmarks/dqn.json",  # results of runs outside the pipeline that the report reads
                  "benchmarks/dqn.py", "benchmarks/pixels_latency.json", "benchmarks/pixels_latency.py",
                 "benchmarks/pixels_horizon.json", "benchmarks/pixels_horizon.py"]  # and code it judges them by


@pytest.fixture(autouse=True)
def mlflow_store(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> str:
    """Point MLflow at a temporary sqlite store so no test touches the project's mlflow.db."""
    uri = f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    return uri


def tiny_params(p: dict) -> dict:
    """Shrink default params to a pipeline that runs in well under a minute on 2 cores.

    Two seeds, so that every per-seed list has more than one entry, trained one after the other: a
    worker process costs an interpreter start, and worker training is tested where it matters
    (test_models.py, test_interrupts.py and the interrupted `dvc repro` in test_pipeline.py).
    """
    p["collect"].update(samples=2000, episode_length=50)
    p["train"]["common"].update(iterations=60, eval_every=30, batch_size=32, seeds=2, workers=1)
    p["train"]["mlp"]["hidden"] = [32, 32]
    p["train"]["node"]["hidden"] = [32]
    p["train"]["gru"].update(hidden_size=16, head=[16], window=4)
    p["value"].update(iterations=200, eval_every=100, target_every=20, hidden=[16])
    p["horizon"].update(steps=20, starts=8, swing_up_episodes=1, report_steps=[1, 10, 20], seconds=2.0, dts=[0.1, 0.2, 0.4])
    p["mpc"].update(episodes=2, max_steps=30, threads=1)
    p["mpc"]["planner"].update(horizon=5, samples=30, iterations=2)
    p["tasks"].update(episodes=2, model_seeds=1)  # swing_up then runs the mpc stage's episodes: the same numbers (test_pipeline.py);
    # every seed is the default (tests/test_tasks.py compares over seeds), one keeps the tiny pipeline quick
    for task in ("tip_height", "reach", "stay_up", "low_effort", "rest"):
        p["tasks"][task].update(max_steps=30)
    p["tasks"]["reach"]["horizon"] = 5
    return p


# plants.<plant> on tiny settings: a few seconds a model
PLANT_TINY = {"episodes": 16, "episode_length": 24, "iterations": 30, "predict_steps": 15, "predict_episodes": 2,
              "planner": {"samples": 16, "iterations": 2, "horizon": 8}, "arch": {"gru": {"hidden_size": 16, "head": [16]},
                                                                          "mlp": {"hidden": [32, 32]}, "node": {"hidden": [32]}}}


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) and v else {f"{prefix}{k}": v})
    return out


def write_in_project_layout(root: Path, sets: dict) -> None:
    """``root``/params.yaml as the project's own params.yaml (its layout and comments) with tiny params and ``sets``
    applied through DVC's own -S path, as a user's `dvc exp run -S` would write it; a ``+key`` adds a key."""
    from dvc.utils.hydra import apply_overrides

    base = yaml.safe_load((ROOT / "params.yaml").read_text())
    tiny = {k: v for k, v in _flat(tiny_params(yaml.safe_load((ROOT / "params.yaml").read_text()))).items() if _flat(base).get(k) != v}
    (root / "params.yaml").write_text((ROOT / "params.yaml").read_text())
    apply_overrides(str(root / "params.yaml"), [f"{k}={json.dumps(v)}" for k, v in {**tiny, **sets}.items()])


@dataclass(frozen=True)
class Repo:
    """A temporary git repo holding the pipeline, the environment its commands run in, and its MLflow store."""

    root: Path
    env: dict[str, str]
    uri: str  # MLflow tracking URI

    def run(self, cmd: list[str], check: bool = True) -> subprocess.CompletedProcess:
        """Run a command in the repo; with ``check``, a failure raises with the end of its output."""
        out = subprocess.run(cmd, cwd=self.root, env=self.env, capture_output=True, text=True, timeout=HANG_S)
        if check and out.returncode != 0:
            raise AssertionError(f"{cmd} failed ({out.returncode}):\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}")
        return out

    def params(self) -> dict:
        return yaml.safe_load((self.root / "params.yaml").read_text())


def _env(store: Path, root: Path) -> dict[str, str]:
    """The environment of a temporary repo's commands: its own MLflow store, and its own copy of the library first on
    the path (``PYTHONPATH``), so that its stages run the code its ``dvc.lock`` hashes, whatever the project's
    working tree holds meanwhile."""
    env = {**_BASE_ENV, "PATH": f"{BIN}{os.pathsep}{_BASE_ENV['PATH']}", "MLFLOW_TRACKING_URI": f"sqlite:///{store}",
           "PYTHONPATH": os.pathsep.join([str(root / "src"), *filter(None, [_BASE_ENV.get("PYTHONPATH")])]),
           "DVC_NO_ANALYTICS": "1", "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t"}
    env.pop("DVC_ROOT", None)
    return env


def _new_pipeline_repo(root: Path) -> Repo:
    """The project's pipeline files and tiny params in a new git repo at ``root``, its MLflow store beside it."""
    for name in PIPELINE_FILES:
        src, dst = ROOT / name, root / name
        if src.is_dir():
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        elif src.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src, dst)
    params = tiny_params(yaml.safe_load((root / "params.yaml").read_text()))
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    studies = yaml.safe_load((root / "presets/studies.yaml").read_text())
    studies["pixels"]["study"].update(size=16, train_episodes=2, test_episodes=1)  # the frames stage: tiny frames of 3 episodes
    (root / "presets/studies.yaml").write_text(yaml.safe_dump(studies, sort_keys=False))
    repo = Repo(root, _env(root.parent / "mlflow.db", root), f"sqlite:///{root.parent / 'mlflow.db'}")
    repo.run(["git", "init", "-q"])
    repo.run(["git", "add", "-A"])
    repo.run(["git", "commit", "-qm", "tiny"])
    return repo


def _new_store(db: Path) -> Path:
    """A new MLflow sqlite store at ``db``: schema migrated, no runs (creating one takes seconds).

    In a process of its own: MLflow migrates with alembic, whose context is global to a process.
    """
    code = "import sys; from mlflow import MlflowClient; MlflowClient(sys.argv[1]).search_experiments()"
    out = subprocess.run([sys.executable, "-c", code, f"sqlite:///{db}"], cwd=db.parent, env=_BASE_ENV, capture_output=True, text=True, timeout=300)
    if out.returncode != 0:
        raise AssertionError(f"creating {db} failed:\n{out.stderr[-3000:]}")
    return db


def copy_repo(repo: Repo, dest: Path, store: Path) -> Repo:
    """A copy of ``repo`` (workspace, git history, DVC cache and run-cache) with a copy of ``store`` as its MLflow store.

    A copy, not `git clone`: a clone lacks data/ and the DVC cache (git-ignored) and the run-cache.
    """
    shutil.copytree(repo.root, dest / "repo", symlinks=True)
    shutil.copy(store, dest / "mlflow.db")  # artifacts go beside the store: dest / "mlartifacts"
    return Repo(dest / "repo", _env(dest / "mlflow.db", dest / "repo"), f"sqlite:///{dest / 'mlflow.db'}")


_PIPELINE_FIXTURES = ("pipeline_repo", "forced_rerun")
# Long scenarios on copies of the session's pipeline, each run in a thread of its own as soon as the pipeline is done
# (so that the slowest integration tests run beside each other and the rest, not one after another): {name: function of
# (pipeline repo, a temporary folder) -> what its test asserts on}. A test takes the result through the fixture of the
# same name (``scenario_fixture``); a scenario starts only when a selected test asks for it.
SCENARIOS: dict[str, Callable[[Repo, Path], Any]] = {}


def scenario(fn: Callable[[Repo, Path], Any]) -> Any:
    """Register ``fn`` as a background scenario and return the fixture (named after it) that waits for its result."""
    SCENARIOS[fn.__name__] = fn

    def result(_session_pipelines: _SessionPipelines) -> Any:
        return _session_pipelines.scenarios[fn.__name__].result()

    result.__name__ = fn.__name__
    return pytest.fixture(name=fn.__name__, scope="session")(result)


class _SessionPipelines:
    """The session's full pipeline runs, in a thread of their own from the first test on.

    In order: a blank MLflow store (``blank_store``), `dvc repro` in a new repo (``pipeline_repo``) and,
    if a selected test needs it, `dvc repro --force` in a copy of that repo (``forced_rerun``). Their
    stages run one at a time, so on 2 cores they take the core that the unit tests (run first:
    ``pytest_collection_modifyitems``) leave, instead of minutes after them.
    """

    def __init__(self, tmp_path_factory: pytest.TempPathFactory, force: bool, scenarios: Sequence[str] = ()) -> None:
        blank, root, forced = (tmp_path_factory.mktemp(name) for name in ("blank", "pipeline", "forced"))
        self._procs: list[subprocess.Popen] = []
        self._pool = ThreadPoolExecutor(max_workers=1)  # one job after the other, in order
        self.blank_store = self._pool.submit(_new_store, blank / "mlflow.db")
        self.repo = self._pool.submit(self._repro, root / "repo")
        self.forced = self._pool.submit(self._force, forced) if force else None
        self._side = ThreadPoolExecutor(max_workers=max(1, len(scenarios)))  # the scenarios, side by side
        self.scenarios = {name: self._side.submit(self._scenario, name, tmp_path_factory.mktemp(name)) for name in scenarios}

    def _scenario(self, name: str, tmp: Path) -> Any:
        return SCENARIOS[name](self.repo.result(), tmp)

    def _run(self, cmd: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self._procs.append(proc)
        out, err = proc.communicate(timeout=HANG_S)
        if proc.returncode != 0:
            raise AssertionError(f"{cmd} failed ({proc.returncode}):\n{out[-3000:]}\n{err[-3000:]}")
        return subprocess.CompletedProcess(cmd, proc.returncode, out, err)

    def _repro(self, root: Path) -> Repo:
        repo = _new_pipeline_repo(root)
        self._run(["dvc", "repro"], repo.root, repo.env)  # its first stage creates the MLflow store
        self._run(["dvc", "repro", PIXELS_PIPELINE], repo.root, repo.env)  # the pixels study's frames: a pipeline of its own
        # As in the project: dvc.lock, metrics/ and report/ in git, data/ in DVC's cache.
        repo.run(["git", "add", "-A"])
        repo.run(["git", "commit", "-qm", "repro"])
        return repo

    def _force(self, dest: Path) -> tuple[Repo, subprocess.CompletedProcess]:
        copy = copy_repo(self.repo.result(), dest, self.blank_store.result())
        return copy, self._run(["dvc", "repro", "--force"], copy.root, copy.env)

    def close(self) -> None:
        """Stop what still runs (the session ended before a test needed it)."""
        for future in (self.blank_store, self.repo, self.forced, *self.scenarios.values()):
            if future is not None:
                future.cancel()
        for proc in self._procs:
            if proc.poll() is None:
                proc.terminate()
        self._pool.shutdown(wait=True)
        self._side.shutdown(wait=True)


def _needs(items: list[pytest.Item], *fixtures: str) -> bool:
    return any(name in getattr(item, "fixturenames", ()) for item in items for name in fixtures)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Run the tests on the session's pipelines last, so that the pipelines run beside the other tests, and the test of
    the forced rerun after all of them, so that the rerun (started once the first pipeline is done) runs beside them too."""
    late = ("forced_rerun", *SCENARIOS)
    items.sort(key=lambda item: (_needs([item], *_PIPELINE_FIXTURES, *SCENARIOS), _needs([item], *late)))  # stable within each group


@pytest.fixture(scope="session", autouse=True)
def _session_pipelines(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[_SessionPipelines | None]:
    """Start the session's pipeline runs before the first test, if a selected test needs them."""
    items = request.session.items
    scenarios = [name for name in SCENARIOS if _needs(items, name)]
    needed = _needs(items, *_PIPELINE_FIXTURES) or scenarios
    pipelines = _SessionPipelines(tmp_path_factory, _needs(items, "forced_rerun"), scenarios) if needed else None
    yield pipelines
    if pipelines is not None:
        pipelines.close()


@pytest.fixture(scope="session")
def pipeline_repo(_session_pipelines: _SessionPipelines) -> Repo:
    """The project's pipeline on tiny params in a git repo after one full `dvc repro`, with its MLflow store.

    Its first stage created the store. Shared by the whole session: tests only read it; a test that
    runs anything in it takes ``repo_copy``.
    """
    return _session_pipelines.repo.result()


@pytest.fixture(scope="session")
def blank_store(_session_pipelines: _SessionPipelines | None, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A new MLflow sqlite store with its schema migrated and no runs, to copy."""
    if _session_pipelines is not None:
        return _session_pipelines.blank_store.result()
    return _new_store(tmp_path_factory.mktemp("blank") / "mlflow.db")


@pytest.fixture
def existing_store(mlflow_store: str, blank_store: Path) -> str:
    """``mlflow_store``, already created (a copy of ``blank_store``): for tests of the runs, not of a new store."""
    shutil.copy(blank_store, mlflow_store.removeprefix("sqlite:///"))
    return mlflow_store


@pytest.fixture(scope="session")
def forced_rerun(_session_pipelines: _SessionPipelines) -> tuple[Repo, subprocess.CompletedProcess]:
    """A copy of ``pipeline_repo`` (with a blank store) after `dvc repro --force`, and that command's output."""
    return _session_pipelines.forced.result()


@pytest.fixture
def repo_copy(pipeline_repo: Repo, blank_store: Path, tmp_path: Path) -> Repo:
    """A private copy of the session's pipeline repo with an empty MLflow store, for a test that runs DVC or stages in it."""
    return copy_repo(pipeline_repo, tmp_path, blank_store)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (for a server a test starts)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
