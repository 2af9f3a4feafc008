"""Models that infer the state from a history of observations: the contract, the GRU and the stacked MLP.

When the plant's state is not given (``nodempc.observation``: the angles alone, noisy or with dropped
steps), a model's prediction starts from a *belief*: what it makes of the observations so far. Contract
(tensors float32 on the model's device; observations as ``ObservationModel`` gives them):

  * ``filter(obs (B, L, D), mask (B, L), actions (B, L - 1))`` -> belief (B, Z): after reading L steps, step
    ``t`` observed where ``mask[:, t]`` (its row of ``obs`` is ignored, NaN or not, where it is not), with
    ``actions[:, t]`` applied between steps t and t + 1;
  * ``predict(belief (B, Z), actions (B, H))`` -> (B, H, D): the observations expected after each action,
    noise-free, open loop;
  * ``reconstruct(belief (B, Z))`` -> (B, D): the current observation as the belief has it (denoised, or filled in
    where the step was dropped).

A model never sees the plant's true state: training (``nodempc.models.belief_training``) and control
(``nodempc.planning.belief_mpc``) hand it observations, masks and actions only. ``context`` is the longest
history it reads, the same in training and in control.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from nodempc.models.base import mlp
from nodempc.plants import acrobot

VELOCITY_SCALE = 5.0  # [rad/s] observed velocities are divided by this before a network reads them
MAX_GAP = 6.0  # [s] the GRU's time-since-last-observation input saturates here


def obs_scale(dim: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """(D,) divisor of each observation channel: 1 for cos/sin, ``VELOCITY_SCALE`` for velocities."""
    scale = torch.ones(dim, device=device)
    scale[4:] = VELOCITY_SCALE
    return scale


def filled(obs: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Observations with their unobserved rows set to 0 (no NaN reaches a network): (B, L, D)."""
    return torch.where(mask[..., None], torch.nan_to_num(obs), torch.zeros((), dtype=obs.dtype, device=obs.device))


def one_hot(actions: torch.Tensor) -> torch.Tensor:
    return nn.functional.one_hot(actions.long(), acrobot.N_ACTIONS).float()


class BeliefModel(nn.Module):
    """Base of the observation-history models (see the module docstring for the contract)."""

    dt: float = acrobot.DT  # [s] one control step

    def __init__(self, obs_dim: int, context: int) -> None:
        super().__init__()
        self.obs_dim, self.context = obs_dim, context
        self.register_buffer("scale", obs_scale(obs_dim))

    def filter(self, obs: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def predict(self, belief: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def reconstruct(self, belief: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _in(self, obs: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return filled(obs, mask) / self.scale

    def _out(self, y: torch.Tensor) -> torch.Tensor:
        return y * self.scale


class GRUBelief(BeliefModel):
    """A GRU over the (observation, action) history; its hidden state is the belief (an RNN with a dt input, GRU-D style).

    Step t reads [observation (0 where dropped), its mask, the time since the last observation before t [s],
    one-hot a_{t-1} (zeros at t = 0)]. A prediction runs the same GRU on steps with nothing observed, so a gap
    in the data and the planning horizon are the same computation. The head decodes the current observation.
    The belief is [h, time since the last observation].
    """

    def __init__(self, obs_dim: int, context: int = 16, hidden_size: int = 128, head: Sequence[int] = (128,), activation: str = "silu") -> None:
        super().__init__(obs_dim, context)
        self.hidden_size = hidden_size
        self.gru = nn.GRU(obs_dim + 2 + acrobot.N_ACTIONS, hidden_size, batch_first=True)
        self.head = mlp(hidden_size, head, obs_dim, activation)

    def _inputs(self, obs: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, L, input) GRU inputs and the (B,) time since the last observation after step L - 1."""
        b, length = mask.shape
        prev = torch.cat([torch.zeros(b, 1, acrobot.N_ACTIONS, device=mask.device), one_hot(actions)], 1)  # (B, L, 3)
        gaps, gap = [], torch.zeros(b, device=mask.device)
        for t in range(length):
            gaps.append(gap)
            gap = torch.where(mask[:, t], torch.zeros_like(gap), gap + self.dt)
        since = torch.stack(gaps, 1).clamp_max(MAX_GAP)[..., None]  # (B, L, 1) before each step's observation
        x = torch.cat([self._in(obs, mask), mask[..., None].float(), since, prev], -1)
        return x, gap

    def filter(self, obs: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x, gap = self._inputs(obs, mask, actions)
        _, h = self.gru(x)  # h: (1, B, hidden)
        return torch.cat([h[0], gap[:, None]], -1)

    def predict(self, belief: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        h, gap = belief[:, :-1].contiguous(), belief[:, -1]
        zeros = torch.zeros(h.shape[0], self.obs_dim + 1, device=h.device)
        outs = []
        for t in range(actions.shape[1]):
            gap = gap + self.dt
            x = torch.cat([zeros, gap.clamp_max(MAX_GAP)[:, None], one_hot(actions[:, t])], -1)
            _, hh = self.gru(x[:, None], h[None])
            h = hh[0]
            outs.append(self.head(h))
        return self._out(torch.stack(outs, 1))

    def reconstruct(self, belief: torch.Tensor) -> torch.Tensor:
        return self._out(self.head(belief[:, :-1]))


class MLPStack(BeliefModel):
    """An MLP on a stack of the last k observations (with their masks) and the k - 1 actions between them (DQN's frame
    stack); it predicts the next observation from the stack and the next action, and the prediction joins the
    stack as an observed step. The belief is the flattened stack; a history shorter than k is padded as unobserved.
    """

    def __init__(self, obs_dim: int, context: int = 4, hidden: Sequence[int] = (256, 256), activation: str = "silu") -> None:
        super().__init__(obs_dim, context)
        self.k = context
        self.net = mlp(self._width + acrobot.N_ACTIONS, hidden, obs_dim, activation)

    @property
    def _width(self) -> int:
        return self.k * (self.obs_dim + 1) + (self.k - 1) * acrobot.N_ACTIONS

    def _pack(self, x: torch.Tensor, m: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return torch.cat([x.flatten(1), m.float(), a.flatten(1)], -1)

    def _unpack(self, belief: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        b, d, k = belief.shape[0], self.obs_dim, self.k
        x = belief[:, : k * d].reshape(b, k, d)
        m = belief[:, k * d : k * (d + 1)]
        a = belief[:, k * (d + 1) :].reshape(b, k - 1, acrobot.N_ACTIONS)
        return x, m, a

    def filter(self, obs: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        b, length = mask.shape
        x, m, a = self._in(obs, mask)[:, -self.k :], mask[:, -self.k :].float(), one_hot(actions)[:, -(self.k - 1) :] if self.k > 1 else None
        pad = self.k - x.shape[1]
        if pad > 0:
            x = torch.cat([x.new_zeros(b, pad, self.obs_dim), x], 1)
            m = torch.cat([m.new_zeros(b, pad), m], 1)
        if self.k > 1:
            a = a if a is not None and a.shape[1] else x.new_zeros(b, 0, acrobot.N_ACTIONS)
            a = torch.cat([x.new_zeros(b, self.k - 1 - a.shape[1], acrobot.N_ACTIONS), a], 1)
        else:
            a = x.new_zeros(b, 0, acrobot.N_ACTIONS)
        return self._pack(x, m, a)

    def predict(self, belief: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x, m, a = self._unpack(belief)
        outs = []
        for t in range(actions.shape[1]):
            u = one_hot(actions[:, t])
            y = self.net(torch.cat([self._pack(x, m, a), u], -1))  # (B, D) next observation, scaled
            outs.append(y)
            x = torch.cat([x[:, 1:], y[:, None]], 1)
            m = torch.cat([m[:, 1:], m.new_ones(m.shape[0], 1)], 1)
            a = torch.cat([a[:, 1:], u[:, None]], 1) if self.k > 1 else a
        return self._out(torch.stack(outs, 1))

    def reconstruct(self, belief: torch.Tensor) -> torch.Tensor:
        """The last step of the stack where it was observed; a dropped last step is predicted from the stack before it."""
        x, m, a = self._unpack(belief)
        if self.k == 1:
            return self._out(x[:, -1])
        prev = self._pack(torch.cat([x.new_zeros(x.shape[0], 1, self.obs_dim), x[:, :-1]], 1),
                          torch.cat([m.new_zeros(m.shape[0], 1), m[:, :-1]], 1),
                          torch.cat([a.new_zeros(a.shape[0], 1, acrobot.N_ACTIONS), a[:, :-1]], 1))
        guess = self.net(torch.cat([prev, a[:, -1]], -1))
        return self._out(torch.where(m[:, -1:] > 0, x[:, -1], guess))
