"""A small conv autoencoder of single frames: the encoder takes a frame to a latent vector, the decoder back.

World Models' first stage (Ha & Schmidhuber 2018), deterministic: the sequence models (``nodempc.pixels.latent``)
are trained afterwards on the frozen encoder's latents, as World Models trains its stages one after the other.
A stack of stride-2 4x4 convolutions (``channels``, each halving the frame: 64 -> 32 -> 16 -> 8 with three), a
linear layer to ``latent``; the decoder mirrors it with transposed convolutions and a sigmoid. Inputs are the
frames' bytes over ``INTENSITY`` (the links near 0.9, the background 0), and the loss is the mean squared error of
the pixels.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from nodempc.models.training import DivergenceError

BLANK_LOGIT = -4.0  # the decoder's initial output bias: sigmoid(-4) = 0.018, near the empty background
INTENSITY = 128.0  # a frame's byte over this is its input (the links' 112 -> 0.875; clipped at 1)


def to_input(frames: np.ndarray | torch.Tensor) -> torch.Tensor:
    """(..., S, S) uint8 frames -> (..., 1, S, S) float32 inputs in [0, 1]."""
    x = torch.as_tensor(np.asarray(frames) if not isinstance(frames, torch.Tensor) else frames)
    return (x.float() / INTENSITY).clamp_max(1.0).unsqueeze(-3)


def to_frames(x: torch.Tensor) -> np.ndarray:
    """(..., 1, S, S) decoded inputs -> (..., S, S) uint8 frames (for figures and GIFs)."""
    return (x.squeeze(-3).clamp(0, 1) * INTENSITY).round().to(torch.uint8).cpu().numpy()


class ConvAutoencoder(nn.Module):
    """Frame (1, S, S) <-> latent (``latent``,) with ``len(channels)`` stride-2 stages (module docstring)."""

    def __init__(self, size: int = 64, latent: int = 16, channels: Sequence[int] = (16, 32, 64)) -> None:
        super().__init__()
        k = len(channels)
        if size % (2**k) or size // (2**k) < 1:
            raise ValueError(f"autoencoder: a {size}x{size} frame cannot be halved {k} times (channels {list(channels)})")
        self.size, self.latent, self.channels = size, latent, tuple(channels)
        self._side = size // 2**k
        enc: list[nn.Module] = []
        for a, b in zip((1, *channels[:-1]), channels, strict=True):
            enc += [nn.Conv2d(a, b, 4, stride=2, padding=1), nn.SiLU()]
        self.encoder = nn.Sequential(*enc, nn.Flatten(), nn.Linear(channels[-1] * self._side**2, latent))
        dec: list[nn.Module] = []
        rev = list(channels[::-1])
        for a, b in zip(rev, [*rev[1:], 1], strict=True):
            dec += [nn.ConvTranspose2d(a, b, 4, stride=2, padding=1), nn.SiLU() if b != 1 else nn.Sigmoid()]
        self.decoder_in = nn.Linear(latent, channels[-1] * self._side**2)
        self.decoder = nn.Sequential(*dec)
        nn.init.constant_(dec[-2].bias, BLANK_LOGIT)  # start from an almost empty frame, as most of every frame is

    @property
    def arch(self) -> dict:
        return {"size": self.size, "latent": self.latent, "channels": list(self.channels)}

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 1, S, S) inputs -> (B, latent)."""
        return self.encoder(x)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """(B, latent) -> (B, 1, S, S) in [0, 1]."""
        h = self.decoder_in(z).view(-1, self.channels[-1], self._side, self._side)
        return self.decoder(h)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decode(self.encode(x))

    @torch.no_grad()
    def encode_frames(self, frames: np.ndarray, chunk: int = 4096) -> np.ndarray:
        """(..., S, S) uint8 frames -> (..., latent) float32 latents, in chunks."""
        shape = frames.shape[:-2]
        flat = frames.reshape(-1, self.size, self.size)
        out = [self.encode(to_input(flat[i : i + chunk])).numpy() for i in range(0, len(flat), chunk)]
        return np.concatenate(out).reshape(*shape, self.latent).astype(np.float32)


@dataclass(frozen=True)
class AutoencoderConfig:
    iterations: int = 3000
    batch: int = 64
    lr: float = 1e-3
    eval_every: int = 250


@dataclass
class AutoencoderResult:
    model: ConvAutoencoder
    best_iteration: int
    best_val_loss: float
    seconds: float
    curve: list[tuple[int, float]] = field(default_factory=list)
    val_curve: list[tuple[int, float]] = field(default_factory=list)


def reconstruction_loss(model: ConvAutoencoder, x: torch.Tensor) -> torch.Tensor:
    return ((model(x) - x) ** 2).mean()


def train_autoencoder(model: ConvAutoencoder, train: np.ndarray, val: np.ndarray, cfg: AutoencoderConfig, generator: torch.Generator,
                      on_log: Callable[[int, dict[str, float]], None] | None = None) -> AutoencoderResult:
    """Train on (N, S, S) uint8 ``train`` frames; keep the weights of the lowest loss on the ``val`` frames."""
    x, vx = to_input(train), to_input(val)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.iterations, eta_min=cfg.lr * 0.01)
    result = AutoencoderResult(model, 0, math.inf, 0.0)
    best, tic, running = copy.deepcopy(model.state_dict()), time.perf_counter(), []
    for it in range(1, cfg.iterations + 1):
        model.train()
        idx = torch.randint(0, x.shape[0], (cfg.batch,), generator=generator)
        loss = reconstruction_loss(model, x[idx])
        if not torch.isfinite(loss):
            raise DivergenceError(f"autoencoder diverged at iteration {it}: loss is {float(loss)}")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        running.append(loss.item())
        if it % cfg.eval_every == 0 or it == cfg.iterations:
            result.curve.append((it, float(np.mean(running))))
            running = []
            model.eval()
            with torch.no_grad():
                val_loss = float(np.mean([reconstruction_loss(model, vx[i : i + 2048]).item() for i in range(0, len(vx), 2048)]))
            result.val_curve.append((it, val_loss))
            if on_log:
                on_log(it, {"pixels/ae_train_loss": result.curve[-1][1], "pixels/ae_val_loss": val_loss})
            if val_loss < result.best_val_loss:
                result.best_val_loss, result.best_iteration, best = val_loss, it, copy.deepcopy(model.state_dict())
    model.load_state_dict(best)
    model.eval()
    result.seconds = time.perf_counter() - tic
    return result
