"""Training a transition model: sampling windows, the loss, checkpoints and divergence checks."""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from nodempc.data.codec import Codec
from nodempc.io import atomic_path
from nodempc.models import MODELS, TransitionModel, build_model

log = logging.getLogger(__name__)

CHECKPOINT_VERSION = 1


class DivergenceError(RuntimeError):
    """A model diverged: a NaN or infinite training loss (the message names the model and iteration), or an
    open-loop rollout that left the valid state box (model, seed, start and step)."""


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings; see ``CommonTrainParams`` in config.py for their meaning."""

    iterations: int = 10_000
    batch_size: int = 64  # transitions per step: windows of L steps count L each
    optimizer: str = "adam"
    lr: float = 1e-3
    lr_schedule: str = "cosine"
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    eval_every: int = 500
    log_every: int = 10
    rollout_steps: int = 1


@dataclass
class TrainResult:
    model: TransitionModel
    best_iteration: int
    best_val_loss: float
    seconds: float
    curve: list[tuple[int, float]] = field(default_factory=list)  # (iteration, training loss)
    val_curve: list[tuple[int, float]] = field(default_factory=list)  # (iteration, validation loss)


def sequence_loss(
    model: TransitionModel, states: torch.Tensor, actions: torch.Tensor, free_run: bool, dts: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean standardised-target MSE over a window.

    Args:
        states: (B, L + 1, 4) true states of the window.
        actions: (B, L) actions.
        free_run: feed the model's own predictions back (a multi-step rollout loss); otherwise each
            step starts from the true state (teacher forcing; for L = 1 the one-step loss).
        dts: (B, L) each transition's step [s] (irregular data); None: every step is the model's own.
    """
    if not free_run:
        out = model.sequence_norm(states[:, :-1], actions, dts)  # (B, L, 4)
        return torch.mean((out - model.codec.target_norm(states[:, :-1], states[:, 1:])) ** 2)
    hidden = model.initial_hidden(states.shape[0])
    current = states[:, 0]
    total = states.new_zeros(())
    for t in range(actions.shape[1]):
        out, hidden = model.forward_norm(current, actions[:, t], hidden, None if dts is None else dts[:, t])  # (B, 4)
        total = total + torch.mean((out - model.codec.target_norm(current, states[:, t + 1])) ** 2)
        current = model.codec.decode(current, out)
    return total / actions.shape[1]


def window_length(model_name: str, rollout_steps: int, gru_window: int) -> int:
    """Training window of a model: the GRU's window, else the rollout-loss length K."""
    return gru_window if MODELS[model_name].recurrent else rollout_steps


def _optimizer(cfg: TrainConfig, params: Any) -> torch.optim.Optimizer:
    kinds = {"adam": torch.optim.Adam, "adamw": torch.optim.AdamW, "rmsprop": torch.optim.RMSprop, "sgd": torch.optim.SGD}
    return kinds[cfg.optimizer](params, lr=cfg.lr, weight_decay=cfg.weight_decay)


Windows = tuple[np.ndarray, np.ndarray, np.ndarray | None]  # states (N, L + 1, 4), actions (N, L), steps (N, L) or None


def regular_steps(windows: tuple[np.ndarray, ...], dt: float) -> Windows:
    """(states, actions, steps) windows with the steps dropped (None) when every one is ``dt``: a model
    trained at its own fixed step computes exactly what it did before steps were recorded."""
    states, actions, *rest = windows
    dts = rest[0] if rest else None
    if dts is not None and np.all(dts == dt):
        dts = None
    return states, actions, dts


def _tensor_dts(dts: np.ndarray | None, device: torch.device | str = "cpu") -> torch.Tensor | None:
    return None if dts is None else torch.as_tensor(dts, dtype=torch.float32, device=device)


@torch.no_grad()
def evaluate_loss(
    model: TransitionModel, states: torch.Tensor, actions: torch.Tensor, free_run: bool, chunk: int = 8192, dts: torch.Tensor | None = None
) -> float:
    """``sequence_loss`` over a whole set, in chunks."""
    model.eval()
    total = 0.0
    for i in range(0, states.shape[0], chunk):
        s, a = states[i : i + chunk], actions[i : i + chunk]
        total += float(sequence_loss(model, s, a, free_run, None if dts is None else dts[i : i + chunk])) * s.shape[0]
    return total / states.shape[0]


def train_model(
    name: str,
    model: TransitionModel,
    train: tuple[np.ndarray, ...],
    val: tuple[np.ndarray, ...],
    cfg: TrainConfig,
    generator: torch.Generator,
    device: torch.device,
    on_log: Callable[[int, dict[str, float]], None] | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train ``model`` on windows and keep the checkpoint with the lowest validation loss.

    Args:
        name: model name, for messages.
        train, val: (states (N, L + 1, 4), actions (N, L)[, steps (N, L) or None]) windows (``regular_steps``).
        cfg: optimisation settings.
        generator: seeded generator for batch sampling.
        on_log: called with (iteration, metrics) every ``log_every`` iterations and at validation.
    """
    model.to(device)
    train, val = regular_steps(train, model.dt), regular_steps(val, model.dt)
    s_train = torch.as_tensor(train[0], dtype=torch.float32)
    a_train = torch.as_tensor(train[1])
    dt_train = _tensor_dts(train[2])
    s_val = torch.as_tensor(val[0], dtype=torch.float32, device=device)
    a_val = torch.as_tensor(val[1], device=device)
    dt_val = _tensor_dts(val[2], device)
    free_run = cfg.rollout_steps > 1
    # The batch counts transitions, so that every model sees the same number of targets per step:
    # a window of L steps holds L of them.
    n_windows = max(1, cfg.batch_size // a_train.shape[1])
    opt = _optimizer(cfg, model.parameters())
    if cfg.lr_schedule == "cosine":
        sched: Any = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.iterations, eta_min=cfg.lr * 0.01)
    else:
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda _: 1.0)
    result = TrainResult(model=model, best_iteration=0, best_val_loss=math.inf, seconds=0.0)
    best_state = copy.deepcopy(model.state_dict())
    start, running, n_running = time.perf_counter(), 0.0, 0
    bar = tqdm(range(1, cfg.iterations + 1), desc=f"train {name}", disable=not progress, mininterval=2.0)
    for it in bar:
        model.train()
        idx = torch.randint(0, s_train.shape[0], (n_windows,), generator=generator)
        dts = None if dt_train is None else dt_train[idx].to(device)
        loss = sequence_loss(model, s_train[idx].to(device), a_train[idx].to(device), free_run, dts)
        if not torch.isfinite(loss):
            raise DivergenceError(f"model {name!r} diverged at iteration {it}: loss is {float(loss)}")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        sched.step()
        running, n_running = running + loss.item(), n_running + 1
        if it % cfg.log_every == 0:
            mean = running / n_running
            result.curve.append((it, mean))
            running, n_running = 0.0, 0
            if on_log:
                on_log(it, {"train/loss": mean, "train/lr": sched.get_last_lr()[0]})
        if it % cfg.eval_every == 0 or it == cfg.iterations:
            val_loss = evaluate_loss(model, s_val, a_val, free_run, dts=dt_val)
            if not math.isfinite(val_loss):
                raise DivergenceError(f"model {name!r} diverged at iteration {it}: validation loss is {val_loss}")
            result.val_curve.append((it, val_loss))
            if on_log:
                on_log(it, {"train/val_loss": val_loss})
            if val_loss < result.best_val_loss:
                result.best_val_loss, result.best_iteration = val_loss, it
                best_state = copy.deepcopy(model.state_dict())
            bar.set_postfix(val=f"{val_loss:.2e}", best=f"{result.best_val_loss:.2e}")
    model.load_state_dict(best_state)
    model.eval()
    result.seconds = time.perf_counter() - start
    return result


def save_checkpoint(path: str | Path, name: str, model: TransitionModel, arch: dict[str, Any], meta: dict[str, Any]) -> None:
    """Save what is needed to rebuild and use the model: name, architecture, codec, weights, metadata."""
    codec = model.codec
    payload = {
        "version": CHECKPOINT_VERSION,
        "name": name,
        "arch": arch,
        "codec": {"features": codec.features, "target": codec.target, "action_input": codec.action_input, "wrap_outputs": codec.wrap_outputs,
                  **({"dt_input": True} if codec.dt_input else {}),  # (a fixed-step model's file stays as it was)
                  **({"plant": codec.plant.NAME} if codec.plant.NAME != "acrobot" else {})},  # (and an Acrobot model's)
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "meta": meta,
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


class CheckpointError(ValueError):
    """A model file is missing, corrupt or was written by an incompatible configuration."""


def load_checkpoint(path: str | Path, device: torch.device | str = "cpu") -> tuple[TransitionModel, dict[str, Any]]:
    """Rebuild a model from ``save_checkpoint``'s file; returns (model in eval mode, payload)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: model file not found (run: dvc repro train)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several unrelated types for a corrupt file
        raise CheckpointError(f"{path}: not a readable model file ({type(err).__name__}: {err})") from None
    if not isinstance(payload, dict) or payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path}: not a nodempc checkpoint of version {CHECKPOINT_VERSION}")
    try:
        model = build_model(payload["name"], Codec(**payload["codec"]), **payload["arch"])
        model.load_state_dict(payload["state_dict"])
    except (KeyError, TypeError, RuntimeError, ValueError) as err:
        raise CheckpointError(f"{path}: does not match its recorded configuration ({err})") from None
    return model.to(device).eval(), payload


def seed_files(folder: str | Path, name: str, count: int | None = None, why: str = "") -> list[Path]:
    """The train stage's model files of one architecture, ``<folder>/<name>/seed<k>.pt`` in seed order (the first ``count``).

    Raises ``CheckpointError`` naming the folder when it holds none, or fewer than ``count`` (``why`` names the params key that asks).
    """
    found = sorted((Path(folder) / name).glob("seed*.pt"), key=lambda f: int(f.stem.removeprefix("seed")))[:count]
    if not found or (count is not None and len(found) < count):
        need = "no model files" if not found else f"{len(found)} model files, fewer than {why or count}"
        raise CheckpointError(f"{Path(folder) / name}: {need} (run: dvc repro train@{name})")
    return found


def load_trained(folder: str | Path, names: Sequence[str], device: torch.device | str = "cpu", count: int | None = None,
                 why: str = "") -> tuple[dict[str, list[TransitionModel]], dict[str, list[Path]]]:
    """Every seed's model of each architecture in ``names`` from the train stage's folder (see ``seed_files``), in eval mode on ``device``.

    Returns (models, files): per architecture, its models and the files they came from, in seed order.
    """
    files = {name: seed_files(folder, name, count, why) for name in names}
    return {name: [load_checkpoint(path, device)[0] for path in found] for name, found in files.items()}, files
