"""The latent space of the frames: the frozen encoder's standardised latents, the sequence models over them, the
termination head and the diagnostic probe.

After the autoencoder (``nodempc.pixels.autoencoder``) is trained, every frame is encoded once and the latents are
standardised by the training frames' mean and std (``LatentCodec``). The observation-history models of the hidden-state
study (``nodempc.models.belief``: the latent ODE, the GRU, the MLP on a stack) then run unchanged over these
latents as their observations, every step observed: ``sequence_model`` builds one with unit channel scales (the
latents are already standardised; ``BeliefModel``'s velocity scaling of channels 4.. belongs to angle observations).

What the planner may read comes from what an agent sees:

* ``TerminationHead``: P(terminated) of a frame's latent, trained on the env's own ``terminated`` signal (with
  random actions the positive examples come from the simulator-set ``energy_bounded`` starts only: from Acrobot-v1's
  reset, random torques almost never reach the line);
* ``AngleProbe``: the true angles from a latent, a *diagnostic*: it scores the decoded horizon on the true angles
  and gives the labelled ``privileged`` cost variant; never the headline planner's cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from nodempc.models.base import mlp
from nodempc.models.belief import BeliefModel
from nodempc.models.belief_training import build_belief_model
from nodempc.pixels.autoencoder import ConvAutoencoder, to_frames


class LatentCodec(nn.Module):
    """The frozen encoder and the standardisation of its latents: frames <-> standardised latents."""

    def __init__(self, autoencoder: ConvAutoencoder, mean: torch.Tensor, std: torch.Tensor) -> None:
        super().__init__()
        self.autoencoder = autoencoder.eval().requires_grad_(False)
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))

    @classmethod
    def fit(cls, autoencoder: ConvAutoencoder, frames: np.ndarray) -> LatentCodec:
        """The codec whose standardisation is that of ``frames``' latents (the training frames)."""
        z = torch.as_tensor(autoencoder.encode_frames(frames)).reshape(-1, autoencoder.latent)
        return cls(autoencoder, z.mean(0), z.std(0).clamp_min(1e-6))

    def state(self) -> dict[str, Any]:
        """What rebuilds this codec (``from_state``): the autoencoder's arch and weights, the latents' mean and std."""
        return {"ae_arch": self.autoencoder.arch, "ae": self.autoencoder.state_dict(), "mean": self.mean, "std": self.std}

    @classmethod
    def from_state(cls, blob: dict[str, Any]) -> LatentCodec:
        """The codec ``state`` saved (any dict holding its keys: a checkpoint may carry more)."""
        ae = ConvAutoencoder(**blob["ae_arch"])
        ae.load_state_dict(blob["ae"])
        return cls(ae, blob["mean"], blob["std"])

    @property
    def dim(self) -> int:
        return self.autoencoder.latent

    def encode_frames(self, frames: np.ndarray) -> np.ndarray:
        """(..., S, S) uint8 -> (..., dim) float32 standardised latents."""
        z = torch.as_tensor(self.autoencoder.encode_frames(frames))
        return ((z - self.mean) / self.std).numpy()

    @torch.no_grad()
    def decode(self, z: torch.Tensor) -> np.ndarray:
        """(..., dim) standardised latents -> (..., S, S) uint8 frames."""
        shape = z.shape[:-1]
        x = self.autoencoder.decode((z.reshape(-1, self.dim).float() * self.std) + self.mean)
        return to_frames(x).reshape(*shape, self.autoencoder.size, self.autoencoder.size)


def sequence_model(name: str, latent_dim: int, **arch) -> BeliefModel:
    """An observation-history model (``gru``, ``latent_ode``, ``mlp_stack``) over standardised latents: unit scales."""
    model = build_belief_model(name, latent_dim, **arch)
    model.scale.fill_(1.0)
    return model


class TerminationHead(nn.Module):
    """logit P(the env's ``terminated``) of a standardised frame latent (..., dim) -> (...)."""

    def __init__(self, dim: int, hidden: tuple[int, ...] = (64, 64)) -> None:
        super().__init__()
        self.net = mlp(dim, hidden, 1, "silu")

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)[..., 0]


class AngleProbe(nn.Module):
    """cos/sin of both angles from a standardised frame latent: a diagnostic, never the headline planner's input."""

    def __init__(self, dim: int, hidden: tuple[int, ...] = (128, 128)) -> None:
        super().__init__()
        self.net = mlp(dim, hidden, 4, "silu")

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)

    def angles(self, z: torch.Tensor) -> torch.Tensor:
        """(..., dim) -> (..., 2) [th1, th2] in [-pi, pi]."""
        y = self(z)
        return torch.stack([torch.atan2(y[..., 1], y[..., 0]), torch.atan2(y[..., 3], y[..., 2])], -1)


@dataclass(frozen=True)
class HeadConfig:
    iterations: int = 2000
    batch: int = 256
    lr: float = 1e-3


def train_termination(head: TerminationHead, z: np.ndarray, terminated: np.ndarray, cfg: HeadConfig, generator: torch.Generator) -> dict:
    """Binary cross-entropy on (N, dim) latents and their (N,) env signal, the rare positives weighted up by the
    negatives' count over theirs; returns the training's figures (the positive fraction, the final loss)."""
    x, y = torch.as_tensor(z, dtype=torch.float32), torch.as_tensor(terminated, dtype=torch.float32)
    pos = float(y.sum())
    if pos == 0:
        raise ValueError("termination head: no frame of the training data is terminated (the tip never passed the line): "
                         "collect from simulator-set starts (collect.mixture's energy_bounded)")
    weight = torch.tensor((len(y) - pos) / pos)
    opt = torch.optim.Adam(head.parameters(), lr=cfg.lr)
    loss = torch.tensor(math.nan)
    for _ in range(cfg.iterations):
        idx = torch.randint(0, len(x), (cfg.batch,), generator=generator)
        loss = nn.functional.binary_cross_entropy_with_logits(head(x[idx]), y[idx], pos_weight=weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    head.eval()
    return {"positive_fraction": pos / len(y), "final_loss": float(loss.detach())}


def train_probe(probe: AngleProbe, z: np.ndarray, angles: np.ndarray, cfg: HeadConfig, generator: torch.Generator) -> dict:
    """MSE of cos/sin of the (N, 2) true angles from (N, dim) latents (a diagnostic: ``AngleProbe``)."""
    x = torch.as_tensor(z, dtype=torch.float32)
    a = torch.as_tensor(angles, dtype=torch.float32)
    y = torch.stack([a[:, 0].cos(), a[:, 0].sin(), a[:, 1].cos(), a[:, 1].sin()], -1)
    opt = torch.optim.Adam(probe.parameters(), lr=cfg.lr)
    loss = torch.tensor(math.nan)
    for _ in range(cfg.iterations):
        idx = torch.randint(0, len(x), (cfg.batch,), generator=generator)
        loss = ((probe(x[idx]) - y[idx]) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    probe.eval()
    return {"final_loss": float(loss.detach())}
