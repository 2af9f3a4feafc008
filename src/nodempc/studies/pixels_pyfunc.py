"""The pixels study's registered model: a frames model behind MLflow's pyfunc interface, frames and actions in,
predicted frames out.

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

from nodempc.pixels.latent import LatentCodec, sequence_model
from nodempc.tracking.pyfuncs import predict_history


def save_bundle(path: str | Path, codec: LatentCodec, name: str, arch: dict[str, Any], model: torch.nn.Module) -> None:
    torch.save({**codec.state(), "model": {"name": name, "arch": arch, "dim": codec.dim, "state_dict": model.state_dict()}}, path)


def load_bundle(path: str | Path) -> tuple[LatentCodec, Any]:
    blob = torch.load(path, map_location="cpu", weights_only=True)
    m = blob["model"]
    model = sequence_model(m["name"], m["dim"], **m["arch"])
    model.load_state_dict(m["state_dict"])
    return LatentCodec.from_state(blob), model.eval()


def _fail(msg: str) -> None:
    raise ValueError(f"nodempc pixels model input: {msg}")


def predict_frames(codec: LatentCodec, model: Any, query: pd.DataFrame) -> pd.DataFrame:
    """The predicted frames of every row of ``query`` (module docstring); a clear ``ValueError`` for a wrong query. The
    frames are encoded, then the history and the actions are checked and predicted as an observation-history model's
    (``tracking.pyfuncs.predict_history``), and the predicted latents decoded."""
    if not isinstance(query, pd.DataFrame):
        _fail(f"expected a pandas DataFrame, got {type(query).__name__}")
    missing = [c for c in ("frames", "actions", "future_actions") if c not in query.columns]
    if missing:
        _fail(f"missing column(s) {missing}; expected frames, actions and future_actions")
    size = codec.autoencoder.size
    try:
        frames = np.stack([np.asarray([np.asarray(f) for f in row], dtype=np.int64) for row in query["frames"]])  # (B, L, S*S)
    except ValueError:
        _fail("every row needs the same number of frames")
    if frames.ndim != 3 or frames.shape[-1] != size * size:
        _fail(f"each frame must hold {size}x{size} = {size * size} values, got shape {frames.shape[1:]}")
    if frames.min() < 0 or frames.max() > 255:
        _fail("frame values must be uint8 (0..255)")
    b, length = frames.shape[:2]
    z = codec.encode_frames(frames.reshape(b, length, size, size).astype(np.uint8))
    latents = predict_history(model, pd.DataFrame({"observations": [row.tolist() for row in z], "actions": list(query["actions"]),
                                                   "future_actions": list(query["future_actions"])}, index=query.index))
    pred = codec.decode(torch.as_tensor(np.stack([np.asarray(r) for r in latents["observations"]]), dtype=torch.float32))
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
