"""Transition models of the Acrobot: a registry from config names to classes."""

from __future__ import annotations

from typing import Any

from nodempc.data.codec import Codec
from nodempc.models.base import TransitionModel, macs_per_step
from nodempc.models.gru import GRUModel
from nodempc.models.mlp import MLPModel
from nodempc.models.node import NODEModel

MODELS: dict[str, type[TransitionModel]] = {"gru": GRUModel, "mlp": MLPModel, "node": NODEModel}


def build_model(name: str, codec: Codec, **arch: Any) -> TransitionModel:
    """Instantiate a registered model by name with its architecture keyword arguments."""
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; choose one of {sorted(MODELS)}")
    return MODELS[name](codec, **arch)


__all__ = ["MODELS", "GRUModel", "MLPModel", "NODEModel", "TransitionModel", "build_model", "macs_per_step"]
