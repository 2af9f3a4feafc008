"""Training the observation-history models (``nodempc.models.belief``) on multi-step prediction of observations.

The data are the pipeline's random-action episodes passed through an ``ObservationModel``; the true states stop
there. Each episode is observed ``copies`` times, each copy with its own drop probability (uniform in
[0, ``drop_max``]) and angle-noise std (uniform in [0, ``noise_max``] for half the copies, none for the others), so
that one trained model serves every drop and noise level it is evaluated at rather than one model per condition.

A training example is a window of ``context + horizon`` steps: the model filters a history of L steps (L uniform in
1 .. context, so it also learns to start an episode), then reconstructs the last observed step and predicts the
``horizon`` after it under the executed actions. The loss is the MSE of the scaled observation channels over the
targets that were observed (a dropped target is no target); the checkpoint with the lowest validation loss (held
out episodes, the full context) is kept.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import torch

from nodempc.data.table import NEXT_COLUMNS, STATE_COLUMNS
from nodempc.io import atomic_path
from nodempc.models.belief import BeliefModel, GRUBelief, MLPStack
from nodempc.models.estimator import Estimator
from nodempc.models.latent_ode import LatentODE
from nodempc.models.training import DivergenceError
from nodempc.observation import DIMS, ObservationModel

BELIEF_MODELS: dict[str, type[BeliefModel]] = {"gru": GRUBelief, "latent_ode": LatentODE, "mlp_stack": MLPStack}
REFERENCE = "estimator"  # the true dynamics with the least-squares estimate: not trained


def build_belief_model(name: str, obs_dim: int, **arch: Any) -> BeliefModel:
    """A registered observation-history model (or the ``estimator`` reference) by name."""
    if name == REFERENCE:
        return Estimator(obs_dim, **arch)
    if name not in BELIEF_MODELS:
        raise ValueError(f"unknown observation model {name!r}; choose one of {sorted([*BELIEF_MODELS, REFERENCE])}")
    return BELIEF_MODELS[name](obs_dim, **arch)


def trajectories(table: pa.Table) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (T + 1, 4) true states and (T,) actions of every episode of a transitions table, in episode order."""
    ep, t = table["episode"].to_numpy(), table["t"].to_numpy()
    s = np.stack([table[c].to_numpy() for c in STATE_COLUMNS], -1)
    s_next = np.stack([table[c].to_numpy() for c in NEXT_COLUMNS], -1)
    a = table["action"].to_numpy().astype(np.int64)
    out = []
    for e in np.unique(ep):
        rows = np.flatnonzero(ep == e)
        rows = rows[np.argsort(t[rows])]
        if np.any(np.diff(t[rows]) != 1):
            raise ValueError(f"episode {e}: its steps are not consecutive")
        out.append((np.concatenate([s[rows], s_next[rows[-1:]]]), a[rows]))
    return out


@dataclass(frozen=True)
class Observed:
    """Observed episodes as the models see them: no true state. obs (N, T + 1, D) (NaN where dropped), mask (N, T + 1), actions (N, T)."""

    obs: np.ndarray
    mask: np.ndarray
    actions: np.ndarray


def observe_episodes(episodes: Sequence[tuple[np.ndarray, np.ndarray]], kind: str, copies: int, drop_max: float, noise_max: float,
                     seed: int, length: int) -> Observed:
    """``copies`` observed versions of every episode's first ``length`` steps (episodes shorter are left out), each copy its
    own drop probability and noise std (module docstring), drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    obs, mask, actions = [], [], []
    for i, (states, acts) in enumerate(episodes):
        if len(acts) < length:
            continue
        for c in range(copies):
            drop = float(rng.uniform(0.0, drop_max))
            std = float(rng.uniform(0.0, noise_max)) if c % 2 else 0.0
            model = ObservationModel(kind, (std, std, 0.0, 0.0), drop, seed)
            o, m = model.observe(states[: length + 1], model.rng(i * copies + c))
            obs.append(o)
            mask.append(m)
            actions.append(acts[:length])
    if not obs:
        raise ValueError(f"no episode has {length} steps")
    return Observed(np.stack(obs).astype(np.float32), np.stack(mask), np.stack(actions))


@dataclass(frozen=True)
class BeliefTrainConfig:
    """Optimisation and data settings of ``train_belief``."""

    iterations: int = 4000
    batch: int = 32  # windows per step
    lr: float = 1e-3
    grad_clip: float = 1.0
    horizon: int = 15  # [steps] predicted after the history, the planner's horizon
    copies: int = 4  # observed versions of each episode
    drop_max: float = 0.0
    noise_max: float = 0.0
    val_fraction: float = 0.1  # of the episodes
    eval_every: int = 250


@dataclass
class BeliefTrainResult:
    model: BeliefModel
    best_iteration: int
    best_val_loss: float
    seconds: float
    curve: list[tuple[int, float]] = field(default_factory=list)
    val_curve: list[tuple[int, float]] = field(default_factory=list)


def windows(data: Observed, length: int, stride: int = 1) -> Observed:
    """Every window of ``length`` observed steps (``length - 1`` actions) of every episode: obs (W, length, D)."""
    t_max = data.obs.shape[1]
    starts = np.arange(0, t_max - length + 1, stride)
    idx = starts[:, None] + np.arange(length)  # (S, length)
    obs = data.obs[:, idx].reshape(-1, length, data.obs.shape[-1])
    mask = data.mask[:, idx].reshape(-1, length)
    actions = data.actions[:, idx[:, :-1]].reshape(-1, length - 1)
    return Observed(obs, mask, actions)


def prediction_loss(model: BeliefModel, obs: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor, history: int) -> torch.Tensor:
    """Masked MSE (scaled channels) of the reconstruction at the history's last step and the predictions after it.

    obs (B, C + H, D), mask, actions (B, C + H - 1) with C = ``model.context``: the history is steps C - history .. C - 1.
    """
    c = model.context
    belief = model.filter(obs[:, c - history : c], mask[:, c - history : c], actions[:, c - history : c - 1])
    pred = torch.cat([model.reconstruct(belief)[:, None], model.predict(belief, actions[:, c - 1 :])], 1)  # (B, H + 1, D)
    target, seen = obs[:, c - 1 :], mask[:, c - 1 :]
    err = ((pred - torch.nan_to_num(target)) / model.scale) ** 2
    seen_f = seen[..., None].float().expand_as(err)
    return (err * seen_f).sum() / seen_f.sum().clamp_min(1.0)


def train_belief(name: str, model: BeliefModel, train: Observed, val: Observed, cfg: BeliefTrainConfig, generator: torch.Generator,
                 on_log: Callable[[int, dict[str, float]], None] | None = None) -> BeliefTrainResult:
    """Train ``model`` on windows of ``train`` (``windows`` of ``context + horizon`` steps), keep the best on ``val``."""
    length = model.context + cfg.horizon
    tr, va = windows(train, length), windows(val, length, stride=length)
    tensors = lambda d: (torch.as_tensor(d.obs), torch.as_tensor(d.mask), torch.as_tensor(d.actions))  # noqa: E731
    (o, m, a), (vo, vm, va_) = tensors(tr), tensors(va)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.iterations, eta_min=cfg.lr * 0.01)
    result = BeliefTrainResult(model, 0, math.inf, 0.0)
    best_state, start, running = copy.deepcopy(model.state_dict()), time.perf_counter(), []
    for it in range(1, cfg.iterations + 1):
        model.train()
        idx = torch.randint(0, o.shape[0], (cfg.batch,), generator=generator)
        history = int(torch.randint(1, model.context + 1, (1,), generator=generator))
        loss = prediction_loss(model, o[idx], m[idx], a[idx], history)
        if not torch.isfinite(loss):
            raise DivergenceError(f"observation model {name!r} diverged at iteration {it}: loss is {float(loss)}")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        sched.step()
        running.append(loss.item())
        if it % cfg.eval_every == 0 or it == cfg.iterations:
            result.curve.append((it, float(np.mean(running))))
            running = []
            model.eval()
            with torch.no_grad():
                val_loss = float(np.mean([prediction_loss(model, vo[i : i + 1024], vm[i : i + 1024], va_[i : i + 1024], model.context).item()
                                          for i in range(0, vo.shape[0], 1024)]))
            if not math.isfinite(val_loss):
                raise DivergenceError(f"observation model {name!r} diverged at iteration {it}: validation loss is {val_loss}")
            result.val_curve.append((it, val_loss))
            if on_log:
                on_log(it, {"observe/train_loss": result.curve[-1][1], "observe/val_loss": val_loss})
            if val_loss < result.best_val_loss:
                result.best_val_loss, result.best_iteration = val_loss, it
                best_state = copy.deepcopy(model.state_dict())
    model.load_state_dict(best_state)
    model.eval()
    result.seconds = time.perf_counter() - start
    return result


def save_belief(path: str | Path, name: str, kind: str, model: BeliefModel, arch: dict[str, Any], meta: dict[str, Any]) -> None:
    payload = {"name": name, "kind": kind, "arch": arch, "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()}, "meta": meta}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_belief(path: str | Path) -> tuple[BeliefModel, dict[str, Any]]:
    """A model saved by ``save_belief``, in eval mode, and its payload."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: observation model file not found (run: python -m nodempc.studies.observe run)")
    payload = torch.load(path, map_location="cpu", weights_only=True)
    model = build_belief_model(payload["name"], DIMS[payload["kind"]], **payload["arch"])
    model.load_state_dict(payload["state_dict"])
    return model.eval(), payload


def config_dict(cfg: BeliefTrainConfig) -> dict[str, Any]:
    return asdict(cfg)
