"""MLP transition model: predicts the standardised state change over one control step."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from nodempc.data.codec import Codec
from nodempc.models.base import Hidden, Step, TransitionModel, mlp


class MLPModel(TransitionModel):
    """(state features, action) -> standardised target, by a feed-forward network.

    Args:
        codec: input/target encoding with its normalisation statistics.
        hidden: widths of the hidden layers.
        activation: ``relu``, ``elu``, ``tanh`` or ``silu``.
    """

    def __init__(self, codec: Codec, hidden: Sequence[int] = (192, 192, 192), activation: str = "silu") -> None:
        super().__init__(codec)
        self.net = mlp(codec.input_dim, hidden, codec.state_dim, activation)

    def forward_norm(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden, dt: Step = None) -> tuple[torch.Tensor, Hidden]:
        self.check_dt(dt)
        return self.net(self.codec.encode(states, actions, self.dt_column(dt, states))), None
