"""Trained models as MLflow Models a user loads by name: ``models:/nodempc-<model>@champion``.

Each checkpoint of a train stage run is logged as an MLflow pyfunc model (``TransitionPyfunc``: the checkpoint
file as an artifact, nodempc's code beside it; ``mlflow.pytorch`` cannot save the NODE's solver closure) with an
input signature, and registered as a version of ``nodempc-<model>``, tagged with its seed, validation loss,
params digest and DVC experiment. The alias ``champion`` goes to the best validation seed of the latest train
run outside a DVC experiment (``dvc repro`` in the workspace); experiments and the MBRL loop never move it.

    import mlflow, pandas as pd
    model = mlflow.pyfunc.load_model("models:/nodempc-node@champion")
    model.predict(pd.DataFrame({"th1": [0.1], "th2": [0.0], "dth1": [0.0], "dth2": [0.0], "action": [2]}))
    # -> one row of next_th1, next_th2, next_dth1, next_dth2 (one Acrobot-v1 step later, 0.2 s by default)

The GRU reads history: its rows also carry ``context_states`` (the observed states before the row's state,
oldest first, as a list of [th1, th2, dth1, dth2]) and ``context_actions`` (the actions taken from them);
up to the model's context (window - 1) steps are read, all rows the same length.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
import pandas as pd
import torch
from mlflow.models.signature import ModelSignature
from mlflow.tracking import MlflowClient
from mlflow.types import DataType
from mlflow.types.schema import Array, ColSpec, Schema

from nodempc.data import NEXT_COLUMNS, STATE_COLUMNS
from nodempc.plants import acrobot

log = logging.getLogger("nodempc.registry")
CHAMPION = "champion"
PACKAGE = Path(__file__).resolve().parents[1]  # the nodempc package: stored beside each model (code_paths)
PYFUNC_CODE = Path(__file__).resolve().with_name("pyfunc_model.py")
REQUIREMENTS = ("torch", "torchdiffeq", "numpy", "pandas", "pyarrow", "pydantic", "pyyaml", "mlflow")


def registered_name(model: str) -> str:
    return f"nodempc-{model}"


def signature(recurrent: bool) -> ModelSignature:
    """Inputs: the state and action of each row (``dt`` [s], optional except for a model with a dt input; a GRU's rows add
    their history); outputs: the next state."""
    cols = [ColSpec(DataType.double, c) for c in STATE_COLUMNS] + [ColSpec(DataType.long, "action"), ColSpec(DataType.double, "dt", required=False)]
    if recurrent:
        cols += [ColSpec(Array(Array(DataType.double)), "context_states"), ColSpec(Array(DataType.long), "context_actions")]
    return ModelSignature(inputs=Schema(cols), outputs=Schema([ColSpec(DataType.double, c) for c in NEXT_COLUMNS]))


class TransitionPyfunc(mlflow.pyfunc.PythonModel):
    """A nodempc checkpoint behind MLflow's pyfunc interface: a DataFrame of states and actions -> next states."""

    def load_context(self, context: Any) -> None:
        from nodempc.models.training import load_checkpoint

        self.model, _ = load_checkpoint(context.artifacts["checkpoint"])

    def predict(self, context: Any, model_input: pd.DataFrame, params: dict[str, Any] | None = None) -> pd.DataFrame:  # noqa: ARG002
        return predict_frame(self.model, model_input)


def _fail(msg: str) -> None:
    raise ValueError(f"nodempc model input: {msg}")


def predict_frame(model: Any, frame: pd.DataFrame) -> pd.DataFrame:
    """One step of ``model`` from each row of ``frame`` (see the module doc); a clear ``ValueError`` for a wrong frame."""
    if not isinstance(frame, pd.DataFrame):
        _fail(f"expected a pandas DataFrame, got {type(frame).__name__}")
    need = [*STATE_COLUMNS, "action", *(["context_states", "context_actions"] if model.recurrent else [])]
    missing = [c for c in need if c not in frame.columns]
    if missing:
        _fail(f"missing column(s) {missing}; expected {need} (and optionally dt)")
    states = np.array(frame[list(STATE_COLUMNS)].to_numpy(np.float64))  # a copy: torch wants a writable array
    actions = frame["action"].to_numpy()
    if not np.isfinite(states).all():
        _fail("states must be finite")
    if not np.isin(actions, np.arange(acrobot.N_ACTIONS)).all():
        _fail(f"action must be an integer in 0..{acrobot.N_ACTIONS - 1} (torque -1, 0, +1), got {sorted(set(actions.tolist()))[:5]}")
    dt = None
    if "dt" in frame.columns and frame["dt"].notna().any():
        steps = frame["dt"].to_numpy(np.float64)
        if not (np.isfinite(steps) & (steps > 0)).all():
            _fail("dt must be a positive number [s] on every row (or the column left out)")
        dt = float(steps[0]) if (steps == steps[0]).all() else torch.as_tensor(steps, dtype=torch.float32)
    elif model.codec.dt_input:  # trained on irregular steps: its default 0.2 s would be a silent guess
        _fail("this model takes the step as an input (trained on irregular steps): give a dt column [s] on every row")
    x = torch.as_tensor(states, dtype=torch.float32)
    a = torch.as_tensor(actions.astype(np.int64))
    hidden = None
    if model.recurrent:
        hidden = _history(model, frame, dt)
    try:
        with torch.no_grad():
            nxt, _ = model.step(x, a, hidden, dt)
    except ValueError as err:  # e.g. a fixed-step model asked for another dt
        _fail(str(err))
    return pd.DataFrame(nxt.double().numpy(), columns=list(NEXT_COLUMNS), index=frame.index)


def _history(model: Any, frame: pd.DataFrame, dt: Any) -> Any:
    ctx_s = [np.asarray(list(v), dtype=np.float64).reshape(-1, 4) if len(v) else np.zeros((0, 4)) for v in frame["context_states"]]
    ctx_a = [np.asarray(list(v), dtype=np.int64) for v in frame["context_actions"]]
    lengths = {len(s) for s in ctx_s}
    if len(lengths) != 1 or any(len(s) != len(a) for s, a in zip(ctx_s, ctx_a, strict=True)):
        _fail("context_states and context_actions must have one length, the same on every row")
    length = lengths.pop()
    if length > model.context:
        ctx_s, ctx_a, length = [s[-model.context :] for s in ctx_s], [a[-model.context :] for a in ctx_a], model.context
    if length == 0:
        return None
    s = torch.as_tensor(np.stack(ctx_s), dtype=torch.float32)
    a = torch.as_tensor(np.stack(ctx_a))
    with torch.no_grad():
        return model.filter(s, a, dt if not isinstance(dt, torch.Tensor) else dt[:, None].expand(-1, length))


def example(recurrent: bool, context: int) -> pd.DataFrame:
    """Two rows of a valid input (states from Acrobot-v1's reset range)."""
    frame = pd.DataFrame({"th1": [0.05, -0.1], "th2": [0.0, 0.08], "dth1": [0.02, 0.0], "dth2": [-0.03, 0.1], "action": [0, 2]})
    if recurrent:
        frame["context_states"] = [[[0.04, 0.0, 0.01, -0.02]] * context, [[-0.1, 0.07, 0.0, 0.1]] * context]
        frame["context_actions"] = [[1] * context, [2] * context]
    return frame


def _requirements() -> list[str]:
    out = []
    for dist in REQUIREMENTS:
        try:
            version = metadata.version(dist).split("+")[0]
        except metadata.PackageNotFoundError:
            continue
        out.append(f"{dist}=={version}")
    return out


def log_and_register(run_id: str, model: str, checkpoints: Sequence[Path], seeds: Sequence[int], val_losses: Sequence[float],
                     tags: dict[str, str], champion: bool | None = None) -> list[str]:
    """Log each checkpoint of a train run as a pyfunc model and register it; returns the versions.

    ``champion`` (default: outside a DVC experiment) points the alias at the best validation seed's version.
    """
    from nodempc.tracking import store_lock, tracking_uri

    uri = tracking_uri()
    mlflow.set_tracking_uri(uri)
    mlflow.set_registry_uri(uri)
    if champion is None:
        champion = not os.environ.get("DVC_EXP_NAME")
    # One registration at a time per store: queued experiments train side by side and would race for version numbers.
    with store_lock(uri):
        return _register(MlflowClient(uri), run_id, model, checkpoints, seeds, val_losses, tags, champion)


def _register(client: MlflowClient, run_id: str, model: str, checkpoints: Sequence[Path], seeds: Sequence[int], val_losses: Sequence[float],
              tags: dict[str, str], champion: bool) -> list[str]:
    from nodempc.models.training import load_checkpoint

    name = registered_name(model)
    if not client.search_registered_models(f"name = '{name}'"):
        client.create_registered_model(name, description=f"nodempc {model} transition models of Acrobot-v1 (one version per trained seed)")
    versions = []
    with mlflow.start_run(run_id=run_id):
        for path, seed, loss in zip(checkpoints, seeds, val_losses, strict=True):
            loaded, _ = load_checkpoint(path)
            info = mlflow.pyfunc.log_model(
                name=f"{model}-seed{seed}", python_model=str(PYFUNC_CODE), artifacts={"checkpoint": str(path)},
                input_example=example(loaded.recurrent, loaded.context),
                signature=signature(loaded.recurrent), code_paths=[str(PACKAGE)], pip_requirements=_requirements(),
                registered_model_name=name, await_registration_for=0,
                tags={"nodempc.seed": str(seed), "nodempc.model": model}, metadata={"seed": seed},
            )
            version = str(info.registered_model_version)
            for k, v in {"nodempc.seed": str(seed), "nodempc.val_loss": f"{loss:.6g}", **tags}.items():
                client.set_model_version_tag(name, version, k, v)
            versions.append(version)
    if champion and versions:
        best = versions[int(np.argmin(val_losses))]
        client.set_registered_model_alias(name, CHAMPION, best)
        log.info("%s: versions %s registered; %s -> version %s", name, ", ".join(versions), CHAMPION, best)
    return versions
