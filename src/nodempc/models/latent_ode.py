"""The latent ODE with an ODE-RNN encoder (Rubanova, Chen & Duvenaud 2019, "Latent ODEs for irregularly-sampled
time series"), for control: filtering forwards in time, the action held over each step.

* Encoder (ODE-RNN): a hidden state h flows by dh/dt = f_enc(h, a) over every step and is updated by a GRU cell
  at each observed one; a dropped step is just more flow. The belief is z = W h.
* Latent dynamics: dz/dt = f(z, a), integrated by torchdiffeq with a fixed-step RK4 (adaptive solvers blow up in
  training, a known torchdiffeq trap), one step of ``substeps`` RK4 sub-steps per 0.2 s control step.
* Decoder: z -> the observation.

Deterministic, not a VAE: the controller plans from one belief and one predicted trajectory per action sequence,
and a sampled z0 (with its KL term) would only add noise to the training of that point prediction. The paper's
encoder runs backwards over the whole series to give z0 for interpolation; a controller needs the belief *now*,
so this one runs forwards over the history up to the present step.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torchdiffeq import odeint

from nodempc.models.base import mlp
from nodempc.models.belief import BeliefModel, one_hot
from nodempc.plants import acrobot


class _Field(nn.Module):
    """d/dt of a state under a held one-hot action: an MLP of [state, action]."""

    def __init__(self, dim: int, hidden: Sequence[int], activation: str) -> None:
        super().__init__()
        self.net = mlp(dim + acrobot.N_ACTIONS, hidden, dim, activation)
        self.action: torch.Tensor | None = None  # (B, 3), set before each integration

    def forward(self, _t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        assert self.action is not None
        return self.net(torch.cat([y, self.action], -1))


class LatentODE(BeliefModel):
    """ODE-RNN encoder -> z -> latent ODE under the actions -> decoder (see the module docstring).

    Args:
        obs_dim: observation channels (4 angles, or 6 with velocities).
        context: the longest history read [steps].
        latent: size of z; ``hidden``: size of the encoder's h.
        field: widths of both vector fields' hidden layers; ``decoder``: of the decoder's.
        substeps: RK4 sub-steps per control step.
    """

    def __init__(self, obs_dim: int, context: int = 16, latent: int = 32, hidden: int = 64, field: Sequence[int] = (128, 128),
                 decoder: Sequence[int] = (128,), activation: str = "silu", substeps: int = 1) -> None:
        super().__init__(obs_dim, context)
        self.substeps = substeps
        self.enc_field = _Field(hidden, field, activation)
        self.cell = nn.GRUCell(obs_dim, hidden)
        self.to_z = nn.Linear(hidden, latent)
        self.dyn_field = _Field(latent, field, activation)
        self.decoder = mlp(latent, decoder, obs_dim, activation)
        self.hidden_size = hidden

    def _flow(self, field: _Field, y: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        field.action = one_hot(action)
        t = torch.tensor([0.0, self.dt], device=y.device)
        out = odeint(field, y, t, method="rk4", options={"step_size": self.dt / self.substeps})[-1]
        field.action = None
        return out

    def filter(self, obs: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        b, length = mask.shape
        x = self._in(obs, mask)  # (B, L, D)
        h = x.new_zeros(b, self.hidden_size)
        for t in range(length):
            if t > 0:
                h = self._flow(self.enc_field, h, actions[:, t - 1])
            h = torch.where(mask[:, t, None], self.cell(x[:, t], h), h)
        return self.to_z(h)

    def predict(self, belief: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        z, outs = belief, []
        for t in range(actions.shape[1]):
            z = self._flow(self.dyn_field, z, actions[:, t])
            outs.append(self.decoder(z))
        return self._out(torch.stack(outs, 1))

    def reconstruct(self, belief: torch.Tensor) -> torch.Tensor:
        return self._out(self.decoder(belief))
