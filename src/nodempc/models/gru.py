"""GRU transition model: a recurrent state carries what one observation does not."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from nodempc.data.codec import Codec
from nodempc.models.base import Hidden, Step, TransitionModel, mlp


class GRUModel(TransitionModel):
    """h_t = GRU([features(s_t), a_t], h_{t-1});  out_t = head([h_t, features(s_t), a_t]).

    Trained on trajectory windows from a zero hidden state. Before a prediction (in control and in the
    horizon evaluation alike) it reads the ``context`` = window - 1 observed steps before the current
    state, then rolls out feeding its own predictions back as the next input.

    Args:
        codec: input/target encoding with its normalisation statistics.
        hidden_size: size of the GRU state.
        head: widths of the hidden layers of the output head.
        activation: activation of the head.
        window: training window length [steps] (used by the trainer, recorded with the model).
    """

    recurrent = True

    def __init__(
        self, codec: Codec, hidden_size: int = 128, head: Sequence[int] = (128,), activation: str = "silu", window: int = 16
    ) -> None:
        super().__init__(codec)
        self.hidden_size, self.window = hidden_size, window
        self.gru = nn.GRU(codec.input_dim, hidden_size, batch_first=True)
        self.head = mlp(hidden_size + codec.input_dim, head, codec.state_dim, activation)

    @property
    def context(self) -> int:
        """window - 1: a training window of L steps reads at most L - 1 steps before its last prediction."""
        return self.window - 1

    def initial_hidden(self, batch: int) -> Hidden:
        return torch.zeros(batch, self.hidden_size, device=self.codec.feat_mean.device)

    def forward_norm(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden, dt: Step = None) -> tuple[torch.Tensor, Hidden]:
        self.check_dt(dt)
        x = self.codec.encode(states, actions, self.dt_column(dt, states))  # (B, input_dim)
        if hidden is None:
            hidden = self.initial_hidden(states.shape[0])
        _, h = self.gru(x[:, None], hidden[None])  # h: (1, B, hidden_size)
        hidden = h[0]
        return self.head(torch.cat([hidden, x], -1)), hidden

    def sequence_norm(self, states: torch.Tensor, actions: torch.Tensor, dt: Step = None) -> torch.Tensor:
        self.check_dt(dt)
        b, length = actions.shape
        flat_states = states.reshape(b * length, -1)
        flat_dt = dt.reshape(-1) if isinstance(dt, torch.Tensor) and dt.ndim > 0 else dt
        x = self.codec.encode(flat_states, actions.reshape(-1), self.dt_column(flat_dt, flat_states)).reshape(b, length, -1)
        h, _ = self.gru(x)  # (B, L, hidden_size), one fused call over the window
        return self.head(torch.cat([h, x], -1))
