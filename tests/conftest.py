"""Shared fixtures: a private MLflow store per test, the repo root, tiny params, one tiny pipeline run per session."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml
from mlflow.tracking import MlflowClient

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DVC_NO_ANALYTICS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
# One intra-op thread for the tests and every process they start (stages, DVC, queue workers): their
# tensors are tiny, and on 2 shared cores a second thread per process mostly waits for the other one
# (the horizon stage on tiny params: 14 s with two threads, 3 s with one; same outputs).
os.environ.setdefault("OMP_NUM_THREADS", "1")

# What a pipeline run needs of the project; copied into a temporary git repo.
PIPELINE_FILES = ["dvc.yaml", "params.yaml", "stages", "src", "presets", ".dvc/config", ".dvcignore", ".gitignore", "pyproject.toml"]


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
    p["horizon"].update(steps=20, starts=8, swing_up_episodes=1, report_steps=[1, 10, 20])
    p["mpc"].update(episodes=2, max_steps=30)
    p["mpc"]["planner"].update(horizon=5, samples=30, iterations=2)
    return p


@dataclass(frozen=True)
class Repo:
    """A temporary git repo holding the pipeline, the environment its commands run in, and its MLflow store."""

    root: Path
    env: dict[str, str]
    uri: str  # MLflow tracking URI

    def run(self, cmd: list[str], check: bool = True) -> subprocess.CompletedProcess:
        """Run a command in the repo; with ``check``, a failure raises with the end of its output."""
        out = subprocess.run(cmd, cwd=self.root, env=self.env, capture_output=True, text=True, timeout=600)
        if check and out.returncode != 0:
            raise AssertionError(f"{cmd} failed ({out.returncode}):\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}")
        return out

    def params(self) -> dict:
        return yaml.safe_load((self.root / "params.yaml").read_text())


def _env(store: Path) -> dict[str, str]:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", "MLFLOW_TRACKING_URI": f"sqlite:///{store}",
           "DVC_NO_ANALYTICS": "1", "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t"}
    env.pop("DVC_ROOT", None)
    return env


@pytest.fixture(scope="session")
def pipeline_repo(tmp_path_factory: pytest.TempPathFactory) -> Repo:
    """The project's pipeline on tiny params in a git repo, after one full `dvc repro`, with its MLflow store.

    Shared by the whole session: tests only read it. A test that runs anything in it takes ``repo_copy``.
    """
    root = tmp_path_factory.mktemp("pipeline") / "repo"
    for name in PIPELINE_FILES:
        src, dst = ROOT / name, root / name
        if src.is_dir():
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        elif src.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src, dst)
    params = tiny_params(yaml.safe_load((root / "params.yaml").read_text()))
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    repo = Repo(root, _env(root.parent / "mlflow.db"), f"sqlite:///{root.parent / 'mlflow.db'}")
    repo.run(["git", "init", "-q"])
    repo.run(["git", "add", "-A"])
    repo.run(["git", "commit", "-qm", "tiny"])
    repo.run(["dvc", "repro"])  # its first stage creates the MLflow store
    # As in the project: dvc.lock, metrics/ and report/ in git, data/ in DVC's cache.
    repo.run(["git", "add", "-A"])
    repo.run(["git", "commit", "-qm", "repro"])
    return repo


@pytest.fixture(scope="session")
def blank_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A new MLflow sqlite store with its schema migrated and no runs (creating one takes seconds)."""
    db = tmp_path_factory.mktemp("blank") / "mlflow.db"
    MlflowClient(f"sqlite:///{db}").search_experiments()
    return db


def copy_repo(repo: Repo, dest: Path, store: Path) -> Repo:
    """A copy of ``repo`` (workspace, git history, DVC cache and run-cache) with a copy of ``store`` as its MLflow store.

    A copy, not `git clone`: a clone lacks data/ and the DVC cache (git-ignored) and the run-cache.
    """
    shutil.copytree(repo.root, dest / "repo", symlinks=True)
    shutil.copy(store, dest / "mlflow.db")  # artifacts go beside the store: dest / "mlartifacts"
    return Repo(dest / "repo", _env(dest / "mlflow.db"), f"sqlite:///{dest / 'mlflow.db'}")


@pytest.fixture
def repo_copy(pipeline_repo: Repo, blank_store: Path, tmp_path: Path) -> Repo:
    """A private copy of the session's pipeline repo with an empty MLflow store, for a test that runs DVC or stages in it."""
    return copy_repo(pipeline_repo, tmp_path, blank_store)
