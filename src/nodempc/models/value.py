"""A learned terminal value: the steps still to go to the line, from transitions and the env's termination alone.

``V(s)`` is the optimal undiscounted steps-to-go of Acrobot-v1's reward (-1 per step until the tip passes the
line), ``V(s) = min_a Q(s, a)``, learned by fitted Q iteration (Ernst et al. 2005; DQN's target without its
online data) on a fixed set of transitions:

    Q(s, a) <- 1 + alive(s'_a) * min_a' Q_target(s'_a, a'),    alive(s') = the tip below the line at s'

with a target network copied every ``target_every`` steps, double-Q action choice (the online network picks
``a'``, the target network scores it) and targets capped at ``cap`` steps. Each transition says for which
actions a successor is known (``mask``): a dataset's transition knows the one action taken (model-free); a
model's predictions can supply all three (model-based value iteration). Nothing here knows masses or g: the
successors come from data or from a learned model, and ``terminal`` is the env's own test on the angles.

A transition whose start is already above the line is no sample of the value (its episode ended there) and
is dropped by ``transitions_from_table``; every other transition is a sample of the Markov plant, whatever came
before it in its episode.
"""

from __future__ import annotations

import copy
import math
import pickle
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import torch
from torch import nn

from nodempc.data.table import NEXT_COLUMNS, STATE_COLUMNS
from nodempc.models.training import CheckpointError, DivergenceError
from nodempc.plants import acrobot

Terminal = Callable[[torch.Tensor], torch.Tensor]  # (..., D) states -> (...) bool
VALUE_FILE = "value.pt"


class ValueDivergenceError(DivergenceError):
    """Fitted Q iteration produced a non-finite loss or value."""


def acrobot_features(states: torch.Tensor) -> torch.Tensor:
    """(..., 4) Acrobot states -> (..., 6): cos and sin of both angles, velocities over their bounds."""
    th1, th2 = states[..., 0], states[..., 1]
    return torch.stack([th1.cos(), th1.sin(), th2.cos(), th2.sin(),
                        states[..., 2] / acrobot.MAX_VEL_1, states[..., 3] / acrobot.MAX_VEL_2], -1)


class QNetwork(nn.Module):
    """Q(s, .) in steps: an MLP over features of the state, one output per action, scaled by ``scale`` steps."""

    def __init__(self, features: str = "acrobot", state_dim: int = 4, n_actions: int = acrobot.N_ACTIONS,
                 hidden: tuple[int, ...] = (256, 256), scale: float = 100.0) -> None:
        super().__init__()
        self.features, self.scale = features, float(scale)
        dims = [6 if features == "acrobot" else state_dim, *hidden]
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:], strict=True):
            layers += [nn.Linear(a, b), nn.SiLU()]
        self.net = nn.Sequential(*layers, nn.Linear(dims[-1], n_actions))
        self.config = {"features": features, "state_dim": state_dim, "n_actions": n_actions, "hidden": list(hidden), "scale": scale}

    def encode(self, states: torch.Tensor) -> torch.Tensor:
        """(..., D) states -> the network's input features."""
        return acrobot_features(states) if self.features == "acrobot" else states

    def head(self, x: torch.Tensor) -> torch.Tensor:
        """Q from encoded features (``encode``) [steps]."""
        return self.scale * self.net(x)

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        return self.head(self.encode(states))


class ValueFunction:
    """V(s) = min_a Q(s, a) [steps], evaluated without gradients on any batch shape (..., D) of any float dtype."""

    def __init__(self, q: QNetwork, meta: dict[str, Any] | None = None) -> None:
        self.q, self.meta = q.eval(), dict(meta or {})

    @torch.inference_mode()
    def __call__(self, states: torch.Tensor) -> torch.Tensor:
        dtype = states.dtype
        return self.q(states.to(torch.float32)).amin(-1).clamp_min(0.0).to(dtype)

    def save(self, path: str | Path) -> None:
        torch.save({"config": self.q.config, "state_dict": self.q.state_dict(), "meta": self.meta}, path)

    @classmethod
    def load(cls, path: str | Path) -> ValueFunction:
        path = Path(path)
        if not path.is_file():
            raise CheckpointError(f"{path}: no learned value; run stage value (dvc repro value)")
        try:
            blob = torch.load(path, map_location="cpu", weights_only=True)
            cfg = blob["config"]
            q = QNetwork(cfg["features"], cfg["state_dim"], cfg["n_actions"], tuple(cfg["hidden"]), cfg["scale"])
            q.load_state_dict(blob["state_dict"])
        except (KeyError, RuntimeError, TypeError, ValueError, EOFError, OSError, pickle.UnpicklingError) as err:
            raise CheckpointError(f"{path}: not a value checkpoint ({type(err).__name__}: {err})") from None
        return cls(q, blob.get("meta"))


@dataclass(frozen=True)
class Transitions:
    """Fitted Q iteration's data: starts (N, D), successors (N, A, D) and which of them are known (N, A) bool."""

    states: torch.Tensor
    successors: torch.Tensor
    mask: torch.Tensor

    def __len__(self) -> int:
        return self.states.shape[0]


def transitions_from_table(table: pa.Table, terminal: Terminal = acrobot.is_terminal) -> Transitions:
    """The observed transitions of a dataset (one known action each), without those that start above the line."""
    s = torch.tensor(np.column_stack([table[c].to_numpy() for c in STATE_COLUMNS]), dtype=torch.float32)
    s2 = torch.tensor(np.column_stack([table[c].to_numpy() for c in NEXT_COLUMNS]), dtype=torch.float32)
    a = torch.as_tensor(table["action"].to_numpy().astype(np.int64))
    keep = ~terminal(s.double())
    s, s2, a = s[keep], s2[keep], a[keep]
    succ = s[:, None].repeat(1, acrobot.N_ACTIONS, 1)
    succ[torch.arange(len(a)), a] = s2
    mask = torch.nn.functional.one_hot(a, acrobot.N_ACTIONS).bool()
    return Transitions(s, succ, mask)


@dataclass(frozen=True)
class ValueConfig:
    iterations: int = 30_000
    batch_size: int = 512
    lr: float = 1e-3
    target_every: int = 250  # [iterations] between copies of the online network into the target
    cap: float = 500.0  # [steps] targets never exceed this (Acrobot-v1's episode cap)
    hidden: tuple[int, ...] = (128, 128)
    scale: float = 100.0  # [steps] of one network output unit
    grad_clip: float = 10.0
    eval_every: int = 1000
    log_every: int = 50
    seed: int = 0
    features: str = "acrobot"


@dataclass
class ValueResult:
    value: ValueFunction
    curve: list[tuple[int, float]] = field(default_factory=list)  # (iteration, training TD loss)
    val_curve: list[tuple[int, float]] = field(default_factory=list)  # (iteration, held-out TD error [steps], RMS)
    seconds: float = 0.0


@dataclass(frozen=True)
class _Pairs:
    """The known (s, a, s') of some transitions, flattened, with features and the successors' alive flags computed once."""

    x: torch.Tensor  # (P, F) features of s
    a: torch.Tensor  # (P,) int64
    x2: torch.Tensor  # (P, F) features of s'
    alive: torch.Tensor  # (P,) 1.0 where s' is below the line

    @classmethod
    def of(cls, data: Transitions, q: QNetwork, terminal: Terminal) -> _Pairs:
        rows, acts = data.mask.nonzero(as_tuple=True)
        succ = data.successors[rows, acts]
        return cls(q.encode(data.states[rows]), acts, q.encode(succ), (~terminal(succ.double())).to(torch.float32))

    def __len__(self) -> int:
        return self.a.shape[0]


def _targets(q: QNetwork, target: QNetwork, x2: torch.Tensor, alive: torch.Tensor, cap: float) -> torch.Tensor:
    """1 + alive(s') Q_target(s', argmin_a' Q(s', a')) for successor features (B, F) -> (B,)."""
    with torch.no_grad():
        pick = q.head(x2).argmin(-1, keepdim=True)
        nxt = target.head(x2).gather(-1, pick)[:, 0].clamp(0.0, cap)
        return (1.0 + alive * nxt).clamp_max(cap)


def td_error(q: QNetwork, target: QNetwork, pairs: _Pairs, cap: float, chunk: int = 16384) -> float:
    """RMS of Q(s, a) minus its target over ``pairs`` [steps]."""
    total = 0.0
    with torch.no_grad():
        for i in range(0, len(pairs), chunk):
            sl = slice(i, i + chunk)
            pred = q.head(pairs.x[sl]).gather(-1, pairs.a[sl, None])[:, 0]
            total += float(((pred - _targets(q, target, pairs.x2[sl], pairs.alive[sl], cap)) ** 2).sum())
    return math.sqrt(total / max(len(pairs), 1))


def fit_value(train: Transitions, cfg: ValueConfig, val: Transitions | None = None, terminal: Terminal = acrobot.is_terminal,
              log: Callable[[str], None] | None = None, init: ValueFunction | None = None) -> ValueResult:
    """Fitted Q iteration on ``train`` (module docstring); ``val``'s TD error every ``eval_every`` iterations.
    ``init``: a value to start from (its network's weights, e.g. the last round's in the model-based loop)."""
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    q = QNetwork(cfg.features, train.states.shape[1], train.mask.shape[1], cfg.hidden, cfg.scale)
    if init is not None:
        q.load_state_dict(init.q.state_dict())
    target = copy.deepcopy(q).eval()
    pairs = _Pairs.of(train, q, terminal)
    val_pairs = None if val is None else _Pairs.of(val, q, terminal)
    opt = torch.optim.Adam(q.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.iterations)
    result = ValueResult(ValueFunction(q))
    tic, running = time.perf_counter(), []
    for it in range(1, cfg.iterations + 1):
        idx = torch.randint(len(pairs), (cfg.batch_size,), generator=gen)
        y = _targets(q, target, pairs.x2[idx], pairs.alive[idx], cfg.cap)
        err = (q.head(pairs.x[idx]).gather(-1, pairs.a[idx, None])[:, 0] - y) / cfg.scale
        loss = torch.nn.functional.smooth_l1_loss(err, torch.zeros_like(err), beta=0.05)
        if not torch.isfinite(loss):
            raise ValueDivergenceError(f"value: the TD loss became {float(loss)} at iteration {it}; lower value.lr")
        opt.zero_grad()
        loss.backward()
        if cfg.grad_clip:
            nn.utils.clip_grad_norm_(q.parameters(), cfg.grad_clip)
        opt.step()
        sched.step()
        running.append(loss.item())
        if it % cfg.log_every == 0:
            result.curve.append((it, float(np.mean(running))))
            running = []
        if it % cfg.target_every == 0:
            target.load_state_dict(q.state_dict())
        if val_pairs is not None and (it % cfg.eval_every == 0 or it == cfg.iterations):
            rms = td_error(q, target, val_pairs, cfg.cap)
            if not math.isfinite(rms):
                raise ValueDivergenceError(f"value: the held-out TD error became {rms} at iteration {it}; lower value.lr")
            result.val_curve.append((it, rms))
            if log:
                log(f"value: iteration {it}: TD loss {result.curve[-1][1]:.4f}, held-out TD error {rms:.2f} steps")
    result.value = ValueFunction(q.eval())
    result.seconds = time.perf_counter() - tic
    return result


def transitions_from_model(states: torch.Tensor, step: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
                           terminal: Terminal = acrobot.is_terminal, chunk: int = 8192) -> Transitions:
    """Every action's successor of each (N, D) start below the line, from ``step`` ((K, D) states, (K,) actions ->
    (K, D) next states): a learned model's predictions make fitted Q iteration model-based value iteration."""
    states = states[~terminal(states.double())]
    n_actions = acrobot.N_ACTIONS
    succ = []
    with torch.no_grad():
        for i in range(0, len(states), chunk):
            s = states[i : i + chunk]
            rows = s.repeat_interleave(n_actions, 0)
            acts = torch.arange(n_actions).repeat(len(s))
            succ.append(step(rows, acts).to(torch.float32).reshape(len(s), n_actions, -1))
    return Transitions(states.to(torch.float32), torch.cat(succ), torch.ones(len(states), n_actions, dtype=torch.bool))
