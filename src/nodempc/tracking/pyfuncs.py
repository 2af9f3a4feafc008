"""Registered models of the studies: the observation-history models behind MLflow's pyfunc interface, and the
registration of any such pyfunc (the pixels study's frame models use it too: ``nodempc.studies.pixels_pyfunc``).

An observation-history model (``nodempc.models.belief``, saved by ``belief_training.save_belief``) answers a DataFrame,
one row per history:

* ``observations``: the history's L observations (D values each: 4 for ``angles``, 6 for ``state``; NaN values for a
  dropped step), oldest first;
* ``actions``: the L - 1 actions between them (0, 1, 2: torque -1, 0, +1);
* ``future_actions``: the H actions to predict under.

The answer has one row per query: ``observations``, the H predicted observations (noise-free).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
import pandas as pd
import torch

from nodempc.plants import acrobot

HISTORY_CODE = Path(__file__).resolve().with_name("history_model.py")  # "models from code": what MLflow stores


def _fail(msg: str) -> None:
    raise ValueError(f"nodempc observation-history model input: {msg}")


def _stack(query: pd.DataFrame, column: str, dtype: type, what: str) -> np.ndarray:
    """(B, ...) the rows of ``column``: every row the same shape, or a clear error."""
    try:
        return np.stack([np.asarray([np.asarray(v, dtype=dtype) for v in row], dtype=dtype) for row in query[column]])
    except ValueError:
        _fail(f"every row needs the same number of {what}")
    raise AssertionError  # unreachable: _fail raises


def predict_history(model: Any, query: pd.DataFrame) -> pd.DataFrame:
    """The predicted observations of every row of ``query`` (module docstring); a clear ``ValueError`` for a wrong query."""
    if not isinstance(query, pd.DataFrame):
        _fail(f"expected a pandas DataFrame, got {type(query).__name__}")
    missing = [c for c in ("observations", "actions", "future_actions") if c not in query.columns]
    if missing:
        _fail(f"missing column(s) {missing}; expected observations, actions and future_actions")
    obs = _stack(query, "observations", np.float64, "observations")
    actions, future = _stack(query, "actions", np.int64, "actions"), _stack(query, "future_actions", np.int64, "future actions")
    if obs.ndim != 3 or obs.shape[-1] != model.obs_dim:
        _fail(f"each observation must hold {model.obs_dim} values, got shape {obs.shape[1:]}")
    mask = ~np.isnan(obs).any(-1)
    if np.isinf(obs).any():
        _fail("observations must be finite, or NaN where a step was dropped")
    if actions.shape[1] != obs.shape[1] - 1:
        _fail(f"{obs.shape[1]} observations need {obs.shape[1] - 1} actions between them, got {actions.shape[1]}")
    if future.shape[1] < 1:
        _fail("future_actions must hold at least one action")
    for a in (actions, future):
        if a.size and (a.min() < 0 or a.max() >= acrobot.N_ACTIONS):
            _fail(f"actions must be integers in 0..{acrobot.N_ACTIONS - 1} (torque -1, 0, +1)")
    c = min(obs.shape[1], model.context)
    with torch.no_grad():
        belief = model.filter(torch.as_tensor(obs[:, -c:], dtype=torch.float32), torch.as_tensor(mask[:, -c:]),
                              torch.as_tensor(actions[:, actions.shape[1] - (c - 1):] if c > 1 else actions[:, :0]))
        pred = model.predict(belief, torch.as_tensor(future)).double().numpy()
    return pd.DataFrame({"observations": [p.tolist() for p in pred]}, index=query.index)


class HistoryPyfunc(mlflow.pyfunc.PythonModel):
    """An observation-history checkpoint behind MLflow's pyfunc interface (module docstring)."""

    def load_context(self, context: Any) -> None:
        from nodempc.models.belief_training import load_belief

        self.model, _ = load_belief(context.artifacts["checkpoint"])

    def predict(self, context: Any, model_input: pd.DataFrame, params: dict[str, Any] | None = None) -> pd.DataFrame:  # noqa: ARG002
        return predict_history(self.model, model_input)


def history_example(dim: int) -> pd.DataFrame:
    """One valid query: two observations of the hanging rest (velocities 0 where observed), then two steps."""
    rest = [1.0, 0.0, 1.0, 0.0, 0.0, 0.0][:dim]
    return pd.DataFrame({"observations": [[rest, rest]], "actions": [[1]], "future_actions": [[1, 1]]})


@dataclass(frozen=True)
class Entry:
    """One model to register: its registered name, its logged name, the code file MLflow stores, its artifacts and tags."""

    registered: str
    name: str
    code: Path
    artifacts: dict[str, str]
    example: pd.DataFrame
    tags: dict[str, str]


def register(run_id: str, entries: Sequence[Entry]) -> list[str]:
    """Log each entry as a pyfunc model of run ``run_id`` and register it (one version each); returns the versions."""
    from mlflow import MlflowClient

    from nodempc.tracking import store_lock, tracking_uri
    from nodempc.tracking.registry import PACKAGE, _requirements

    uri = tracking_uri()
    mlflow.set_tracking_uri(uri)
    mlflow.set_registry_uri(uri)
    versions = []
    with store_lock(uri), mlflow.start_run(run_id=run_id):
        client = MlflowClient(uri)
        for e in entries:
            info = mlflow.pyfunc.log_model(name=e.name, python_model=str(e.code), artifacts=e.artifacts, input_example=e.example,
                                           code_paths=[str(PACKAGE)], pip_requirements=_requirements(), registered_model_name=e.registered,
                                           await_registration_for=0, tags=e.tags)
            version = str(info.registered_model_version)
            for k, v in e.tags.items():
                client.set_model_version_tag(e.registered, version, k, v)
            versions.append(version)
    return versions
