"""MLflow tracking: one run per stage (and per trained model), grouped under a pipeline run.

The store defaults to ``sqlite:///<repo>/mlflow.db`` with artifacts in ``<repo>/mlartifacts``, both
absolute, where ``<repo>`` is ``DVC_ROOT`` when DVC sets it (a ``dvc exp run --queue`` worker runs in
a temporary copy but DVC points ``DVC_ROOT`` at the parent repository), so every worker logs to one
store. ``MLFLOW_TRACKING_URI`` overrides it.

Runs of one pipeline execution share the tag ``nodempc.pipeline`` = <git commit>-<params digest>
(and the DVC experiment name when there is one); each is nested under a parent run of that name, so
the MLflow UI shows them together.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DO_NOT_TRACK", "1")

import mlflow  # noqa: E402
from mlflow.entities import Metric, RunStatus  # noqa: E402
from mlflow.tracking import MlflowClient  # noqa: E402

from nodempc.observation import ObservationModel

log = logging.getLogger(__name__)

EXPERIMENT = "nodempc"
PIPELINE_TAG = "nodempc.pipeline"
STAGE_TAG = "nodempc.stage"
# The experiment's kind: without it MLflow's UI guesses and may open on its GenAI (traces) onboarding page.
EXPERIMENT_TAGS = {
    "mlflow.experimentKind": "custom_model_development",
    "mlflow.note.content": "nodempc: one parent run per pipeline execution (`pipeline <key>`, tag nodempc.pipeline), its stage "
    "runs nested beneath; runs of a DVC experiment carry nodempc.dvc_experiment. Registered models: nodempc-<model>.",
}
_BATCH = 1000  # MLflow's limit of metrics per log_batch call
_RETRIES = 8  # sqlite allows one writer at a time: concurrent queue workers retry a locked database


@contextlib.contextmanager
def _uninterrupted() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back (main thread) while a store write runs; they arrive as soon as it has finished.

    A KeyboardInterrupt raised inside a sqlite write leaves its transaction open, holding the database's write lock,
    and the stage's own closing writes (ending its run KILLED) then wait on that lock until they give up.
    """
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _retry(fn: Any, *args: Any, **kwargs: Any) -> Any:
    """Call an MLflow client method, retrying with backoff while the sqlite store is locked (each call uninterrupted)."""
    for attempt in range(_RETRIES):
        try:
            with _uninterrupted():
                return fn(*args, **kwargs)
        except mlflow.exceptions.MlflowException as err:
            if "locked" not in str(err).lower() or attempt == _RETRIES - 1:
                raise
            time.sleep(0.1 * 2**attempt)
    raise AssertionError("unreachable")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def reap_orphans(client: MlflowClient, experiment_id: str) -> int:
    """End as KILLED the RUNNING runs of this host whose process is gone (a stage killed by SIGKILL).

    Returns the number of runs it ended.
    """
    host, n = socket.gethostname(), 0
    for run in client.search_runs([experiment_id], "attributes.status = 'RUNNING'", max_results=200):
        tags = run.data.tags
        if tags.get("nodempc.host") == host and tags.get("nodempc.pid", "").isdigit() and not _pid_alive(int(tags["nodempc.pid"])):
            _retry(client.set_terminated, run.info.run_id, "KILLED")
            log.warning("MLflow run %s (%s) was left RUNNING by a killed process; marked KILLED", run.info.run_name, run.info.run_id[:8])
            n += 1
    return n


def repo_root() -> Path:
    """The project root: DVC's parent repo for queued experiments, else the working directory."""
    return Path(os.environ.get("DVC_ROOT") or os.getcwd()).resolve()


def tracking_uri() -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{repo_root() / 'mlflow.db'}"


def git_commit(cwd: Path | None = None) -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, check=True, timeout=10)
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


# The pipeline's own git-tracked outputs: rewriting them is what a run does, not a code change.
_OUTPUTS = (":!dvc.lock", ":!metrics", ":!report", ":!presets/results")


def git_dirty(cwd: Path | None = None) -> bool:
    """Whether tracked files other than the pipeline's outputs differ from the commit."""
    try:
        cmd = ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", *_OUTPUTS]
        out = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=10)
        return bool(out.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return False


def pipeline_key(params: dict[str, Any]) -> str:
    """Name shared by the runs of one pipeline execution: experiment or commit, plus a params digest."""
    digest = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:8]
    exp = os.environ.get("DVC_EXP_NAME")
    return f"{exp}-{digest}" if exp else f"{git_commit()[:8]}-{digest}"


def _sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI, None for other stores."""
    return Path(uri.removeprefix("sqlite:///")) if uri.startswith("sqlite:///") else None


def artifact_root(uri: str) -> str | None:
    """Artifacts live beside a sqlite store (``<db folder>/mlartifacts``); other stores keep their default."""
    db = _sqlite_path(uri)
    return None if db is None else (db.parent / "mlartifacts").resolve().as_uri()


@contextlib.contextmanager
def store_lock(uri: str) -> Iterator[None]:
    """Hold an exclusive lock beside a sqlite store while it may be created or migrated (or while a model registers).

    Two processes opening a new store at once both run MLflow's schema migrations and one fails
    (alembic: "expected to match one row"); queued DVC experiments start exactly like that.
    """
    db = _sqlite_path(uri)
    if db is None:
        yield
        return
    import fcntl

    lock = db.with_suffix(".lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    with lock.open("w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _experiment_id(client: MlflowClient) -> str:
    exp = client.get_experiment_by_name(EXPERIMENT)
    if exp is None:
        artifacts = artifact_root(client.tracking_uri)
        try:
            client.create_experiment(EXPERIMENT, artifact_location=artifacts, tags=EXPERIMENT_TAGS)
        except mlflow.exceptions.MlflowException:  # created meanwhile by a concurrent worker
            pass
        exp = client.get_experiment_by_name(EXPERIMENT)
    for k, v in EXPERIMENT_TAGS.items():  # (stores made before the tags existed get them too)
        if exp.tags.get(k) != v:
            client.set_experiment_tag(exp.experiment_id, k, v)
    return exp.experiment_id


def _parent_run(client: MlflowClient, experiment_id: str, key: str, tags: dict[str, str]) -> str:
    found = client.search_runs([experiment_id], f"tags.`{PIPELINE_TAG}` = '{key}' and tags.`nodempc.role` = 'pipeline'", max_results=1)
    if found:
        return found[0].info.run_id
    note = (f"One execution of the DVC pipeline (params digest and DVC experiment: {key}). It spans its stage runs, nested "
            "beneath: each stage run extends its end, and its status is that of its stages' latest runs (FAILED while one "
            "of them failed, KILLED while one was interrupted). A stage DVC skipped (its inputs unchanged) logs no run here; its "
            "last run is under the pipeline run that ran it (`dvc repro -f -s <stage>` reruns one).")
    run = client.create_run(experiment_id, run_name=f"pipeline {key}", tags={**tags, "nodempc.role": "pipeline", "mlflow.note.content": note})
    client.set_terminated(run.info.run_id, "FINISHED")
    return run.info.run_id


def pipeline_status(client: MlflowClient, parent: str) -> str:
    """The pipeline run's status from the latest run of each of its stages: FAILED if one of them failed, else KILLED
    if one was interrupted, else FINISHED (a stage rerun that succeeds clears its earlier failure)."""
    runs = client.search_runs([client.get_run(parent).info.experiment_id], f"tags.`mlflow.parentRunId` = '{parent}'", max_results=5000)
    latest: dict[str, Any] = {}
    for r in sorted(runs, key=lambda r: r.info.start_time):
        latest[r.info.run_name] = r
    statuses = {r.info.status for r in latest.values()}
    for status in (RunStatus.FAILED, RunStatus.KILLED):
        if RunStatus.to_string(status) in statuses:
            return RunStatus.to_string(status)
    return RunStatus.to_string(RunStatus.FINISHED)


def _end_parent(client: MlflowClient, parent: str, moved: bool) -> None:
    """Give the pipeline run its status (``pipeline_status``) and, when ``moved``, move its end to now: it spans every
    stage run logged under it (an interrupted stage does not move it)."""
    end = int(time.time() * 1000) if moved else client.get_run(parent).info.end_time
    client.set_terminated(parent, pipeline_status(client, parent), end_time=end)


def parquet_dataset(path: str | Path, name: str | None = None) -> Any:
    """An MLflow dataset for a Parquet file: its path as the source, the file's md5 (DVC's digest of it) and its schema."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from mlflow.data.dataset_source_registry import get_registered_sources
    from mlflow.data.meta_dataset import MetaDataset
    from mlflow.types import ColSpec, DataType, Schema

    path = Path(path).resolve()
    digest = hashlib.md5(path.read_bytes()).hexdigest()
    def kind(t: Any) -> DataType:
        if pa.types.is_integer(t):
            return DataType.long if t.bit_width == 64 else DataType.integer
        return DataType.double if pa.types.is_float64(t) else DataType.float if pa.types.is_floating(t) else DataType.string

    schema = Schema([ColSpec(kind(f.type), f.name) for f in pq.read_schema(path)])
    rel = os.path.relpath(path, repo_root()) if path.is_relative_to(repo_root()) else str(path)
    local = next(c for c in get_registered_sources() if c.__name__ == "LocalArtifactDatasetSource")  # (MLflow makes the class at import)
    return MetaDataset(local(str(path)), name=name or rel, digest=digest, schema=schema)


class StageRun:
    """A live MLflow run of one stage: params, batched metrics, figures and files."""

    def __init__(self, client: MlflowClient, run_id: str) -> None:
        self.client, self.run_id = client, run_id
        self._pending: list[Metric] = []

    def log_params(self, params: dict[str, Any]) -> None:
        items = [mlflow.entities.Param(k, str(v)[:6000]) for k, v in params.items()]
        for i in range(0, len(items), 100):
            _retry(self.client.log_batch, self.run_id, params=items[i : i + 100])

    def log_metrics(self, metrics: dict[str, float], step: int = 0) -> None:
        """Queue metrics; they are written in batches (one sqlite call per 1000 points)."""
        now = int(time.time() * 1000)
        self._pending += [Metric(k, float(v), now, step) for k, v in metrics.items() if v is not None]
        if len(self._pending) >= _BATCH:
            self.flush()

    def flush(self) -> None:
        for i in range(0, len(self._pending), _BATCH):
            _retry(self.client.log_batch, self.run_id, metrics=self._pending[i : i + _BATCH])
        self._pending = []

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        _retry(self.client.log_artifact, self.run_id, str(path), artifact_path)

    def set_tags(self, tags: dict[str, str]) -> None:
        for k, v in tags.items():
            _retry(self.client.set_tag, self.run_id, k, v)

    def log_datasets(self, paths: dict[str, str | Path]) -> None:
        """Log Parquet files as the run's dataset inputs: {path: context}, the context ``read``, ``training``,
        ``evaluation`` or ``written`` (MLflow has dataset inputs only, so a stage's outputs are inputs tagged ``written``)."""
        from mlflow.entities import DatasetInput, InputTag
        from mlflow.utils.mlflow_tags import MLFLOW_DATASET_CONTEXT

        inputs = [DatasetInput(parquet_dataset(p)._to_mlflow_entity(), tags=[InputTag(MLFLOW_DATASET_CONTEXT, ctx)]) for p, ctx in paths.items()]
        _retry(self.client.log_inputs, self.run_id, datasets=inputs)

    @contextlib.contextmanager
    def child(self, run_name: str, tags: dict[str, str] | None = None) -> Iterator[StageRun]:
        """A run nested under this one (e.g. one round of a loop), with this run's tags; ends FINISHED or FAILED."""
        parent = _retry(self.client.get_run, self.run_id)
        inherited = {k: v for k, v in parent.data.tags.items() if k.startswith("nodempc.")}
        run = _retry(self.client.create_run, parent.info.experiment_id, run_name=run_name,
                     tags={**inherited, "mlflow.parentRunId": self.run_id, **(tags or {})})
        live = StageRun(self.client, run.info.run_id)
        status = RunStatus.to_string(RunStatus.FAILED)
        try:
            yield live
            status = RunStatus.to_string(RunStatus.FINISHED)
        finally:
            live.flush()
            _retry(self.client.set_terminated, live.run_id, status)


@contextlib.contextmanager
def stage_run(stage: str, params: dict[str, Any], run_name: str | None = None, tags: dict[str, str] | None = None) -> Iterator[StageRun]:
    """Open an MLflow run for a stage, nested under this pipeline execution's parent run.

    The run ends FINISHED on success, KILLED on KeyboardInterrupt/SystemExit from a signal, and
    FAILED on any other exception (which is re-raised).
    """
    uri = tracking_uri()
    with store_lock(uri):
        client = MlflowClient(uri)
        experiment_id = _experiment_id(client)  # the first query creates and migrates a new store
    key = pipeline_key(params)
    common = {PIPELINE_TAG: key, "nodempc.git_commit": git_commit(), "nodempc.git_dirty": str(git_dirty())}
    if os.environ.get("DVC_EXP_NAME"):
        common["nodempc.dvc_experiment"] = os.environ["DVC_EXP_NAME"]
    if isinstance(params.get("plant"), str):  # runs of different plants never mix
        common["nodempc.plant"] = params["plant"]
    if isinstance(params.get("observe"), dict):  # what the models saw: runs of different observations never mix
        o = params["observe"]
        common["nodempc.observe"] = ObservationModel(o["kind"], tuple(o["noise"]), o["drop"], o["seed"]).name
    reap_orphans(client, experiment_id)
    parent = _retry(_parent_run, client, experiment_id, key, common)
    run_tags = {**common, STAGE_TAG: stage, "mlflow.parentRunId": parent, "nodempc.host": socket.gethostname(),
                "nodempc.pid": str(os.getpid()), **(tags or {})}
    run = _retry(client.create_run, experiment_id, run_name=run_name or stage, tags=run_tags)
    live = StageRun(client, run.info.run_id)
    status = RunStatus.to_string(RunStatus.FAILED)
    try:
        yield live
        live.flush()
        status = RunStatus.to_string(RunStatus.FINISHED)
    except KeyboardInterrupt:
        status = RunStatus.to_string(RunStatus.KILLED)
        raise
    finally:
        try:  # never let bookkeeping replace the stage's own error
            live.flush()
            _retry(client.set_terminated, live.run_id, status)
            _retry(_end_parent, client, parent, status != RunStatus.to_string(RunStatus.KILLED))
        except Exception as err:  # noqa: BLE001
            log.warning("could not finish MLflow run %s: %s", live.run_id[:8], err)
        log.info("MLflow run %s (%s) ended %s in %s", run_name or stage, live.run_id[:8], status, tracking_uri())
