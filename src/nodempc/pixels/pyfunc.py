"""A pixels model behind MLflow's pyfunc interface: frames and actions in, predicted frames out.

The bundle (one torch file, ``save_bundle``) holds the autoencoder, the latents' standardisation and one sequence
model. A query is a DataFrame, one row per history:

* ``frames``: the history's L frames, each ``size * size`` uint8 values (row-major, Acrobot-v1's render as
  ``nodempc.pixels.frames`` makes it), oldest first;
* ``actions``: the L - 1 actions between them (0, 1, 2: torque -1, 0, +1);
* ``future_actions``: the H actions to predict under.

The answer has one row per query: ``frames``, the H predicted frames (flattened, uint8 values).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import mlflow
import numpy as np
import pandas as pd
import torch

from nodempc.pixels.autoencoder import ConvAutoencoder
from nodempc.pixels.latent import LatentCodec, sequence_model
from nodempc.plants import acrobot


def save_bundle(path: str | Path, codec: LatentCodec, name: str, arch: dict[str, Any], model: torch.nn.Module) -> None:
    torch.save({"ae_arch": codec.autoencoder.arch, "ae": codec.autoencoder.state_dict(), "mean": codec.mean, "std": codec.std,
                "model": {"name": name, "arch": arch, "dim": codec.dim, "state_dict": model.state_dict()}}, path)


def load_bundle(path: str | Path) -> tuple[LatentCodec, Any]:
    blob = torch.load(path, map_location="cpu", weights_only=True)
    ae = ConvAutoencoder(**blob["ae_arch"])
    ae.load_state_dict(blob["ae"])
    m = blob["model"]
    model = sequence_model(m["name"], m["dim"], **m["arch"])
    model.load_state_dict(m["state_dict"])
    return LatentCodec(ae, blob["mean"], blob["std"]), model.eval()


def _fail(msg: str) -> None:
    raise ValueError(f"nodempc pixels model input: {msg}")


def predict_frames(codec: LatentCodec, model: Any, query: pd.DataFrame) -> pd.DataFrame:
    """The predicted frames of every row of ``query`` (module docstring); a clear ``ValueError`` for a wrong query."""
    if not isinstance(query, pd.DataFrame):
        _fail(f"expected a pandas DataFrame, got {type(query).__name__}")
    missing = [c for c in ("frames", "actions", "future_actions") if c not in query.columns]
    if missing:
        _fail(f"missing column(s) {missing}; expected frames, actions and future_actions")
    size = codec.autoencoder.size
    try:
        frames = np.stack([np.asarray([np.asarray(f) for f in row], dtype=np.int64) for row in query["frames"]])  # (B, L, S*S)
        actions = np.stack([np.asarray(list(a), dtype=np.int64).reshape(-1) for a in query["actions"]])
        future = np.stack([np.asarray(list(a), dtype=np.int64).reshape(-1) for a in query["future_actions"]])
    except ValueError:
        _fail("every row needs the same number of frames, of actions and of future actions")
    if frames.ndim != 3 or frames.shape[-1] != size * size:
        _fail(f"each frame must hold {size}x{size} = {size * size} values, got shape {frames.shape[1:]}")
    if frames.min() < 0 or frames.max() > 255:
        _fail("frame values must be uint8 (0..255)")
    if actions.shape[1] != frames.shape[1] - 1:
        _fail(f"{frames.shape[1]} frames need {frames.shape[1] - 1} actions between them, got {actions.shape[1]}")
    if future.shape[1] < 1:
        _fail("future_actions must hold at least one action")
    for a in (actions, future):
        if a.size and (a.min() < 0 or a.max() >= acrobot.N_ACTIONS):
            _fail(f"actions must be integers in 0..{acrobot.N_ACTIONS - 1} (torque -1, 0, +1)")
    b, length = frames.shape[:2]
    c = min(length, model.context)
    z = torch.as_tensor(codec.encode_frames(frames.reshape(b, length, size, size).astype(np.uint8)[:, -c:]))
    with torch.no_grad():
        belief = model.filter(z, torch.ones(b, c, dtype=torch.bool), torch.as_tensor(actions[:, actions.shape[1] - (c - 1):] if c > 1
                                                                                       else actions[:, :0]))
        pred = codec.decode(model.predict(belief, torch.as_tensor(future)))  # (B, H, S, S) uint8
    return pd.DataFrame({"frames": [[f.ravel().astype(np.int64).tolist() for f in row] for row in pred]}, index=query.index)


class FramePyfunc(mlflow.pyfunc.PythonModel):
    """A pixels bundle behind MLflow's pyfunc interface (module docstring)."""

    def load_context(self, context: Any) -> None:
        self.codec, self.model = load_bundle(context.artifacts["bundle"])

    def predict(self, context: Any, model_input: pd.DataFrame, params: dict[str, Any] | None = None) -> pd.DataFrame:  # noqa: ARG002
        return predict_frames(self.codec, self.model, model_input)


def example(size: int, length: int = 2) -> pd.DataFrame:
    """One valid query: ``length`` empty frames and a step of no torque, then two predicted steps."""
    return pd.DataFrame({"frames": [[[0] * (size * size)] * length], "actions": [[1] * (length - 1)], "future_actions": [[1, 1]]})
