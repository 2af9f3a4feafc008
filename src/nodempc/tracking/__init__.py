"""Tracking: MLflow runs per stage under a pipeline parent (``runs``), the model registry and its pyfunc
(``registry``, ``pyfunc_model``) and the stages' wall-clock timings (``timings``)."""

from nodempc.tracking.runs import (
    EXPERIMENT,
    EXPERIMENT_TAGS,
    PIPELINE_TAG,
    STAGE_TAG,
    StageRun,
    artifact_root,
    git_commit,
    git_dirty,
    parquet_dataset,
    pipeline_key,
    reap_orphans,
    repo_root,
    stage_run,
    store_lock,
    tracking_uri,
)

__all__ = [
    "EXPERIMENT", "EXPERIMENT_TAGS", "PIPELINE_TAG", "STAGE_TAG", "StageRun", "artifact_root", "git_commit", "git_dirty", "parquet_dataset",
    "pipeline_key", "reap_orphans", "repo_root", "stage_run", "store_lock", "tracking_uri",
]
