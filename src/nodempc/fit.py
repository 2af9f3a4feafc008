"""From split tables to trained, checkpointed models: one architecture, several seeds."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import torch

from nodempc.data import DataError, split_by_episode, to_windows
from nodempc.features import Codec
from nodempc.models import build_model
from nodempc.seeding import seed_everything
from nodempc.training import TrainConfig, TrainResult, evaluate_loss, save_checkpoint, train_model, window_length

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CodecConfig:
    features: str = "trig"
    target: str = "delta"
    action_input: str = "onehot"
    wrap_outputs: bool = True


@dataclass
class SeedResult:
    seed: int
    path: Path
    result: TrainResult
    test_mse: float
    parameters: int


def _windows(table: pa.Table, length: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    windows = to_windows(table, length)
    if windows[0].shape[0] == 0:
        raise DataError(f"{what}: no trajectory window of {length} steps; collect longer episodes or shorten the window")
    return windows


def fit_seeds(
    name: str,
    arch: dict[str, Any],
    codec_cfg: CodecConfig,
    cfg: TrainConfig,
    train_table: pa.Table,
    test_table: pa.Table,
    val_fraction: float,
    seeds: list[int],
    out_dir: str | Path,
    device: torch.device,
    gru_window: int,
    on_log: Callable[[int, int, dict[str, float]], None] | None = None,
) -> list[SeedResult]:
    """Train ``name`` once per seed on the same data; save ``out_dir/seed<k>.pt`` for each.

    The validation episodes (``val_fraction`` of the training episodes) pick the best checkpoint;
    the test table gives ``test_mse``, the standardised one-step (teacher-forced) MSE.
    """
    length = window_length(name, cfg.rollout_steps, gru_window)
    fit_part, val_part = split_by_episode(train_table, val_fraction, seeds[0])
    train_w = _windows(fit_part, length, "train split")
    val_w = _windows(val_part, length, "validation split")
    test_w = _windows(test_table, length, "test split")
    one_step = to_windows(fit_part, 1)[0]  # (N, 2, 4): normalisation statistics from training data only
    out_dir = Path(out_dir)
    results = []
    for k, seed in enumerate(seeds):
        gen = seed_everything(seed)
        codec = Codec(**asdict(codec_cfg))
        codec.fit(one_step[:, 0], one_step[:, 1])
        model = build_model(name, codec, **arch)
        n_params = sum(p.numel() for p in model.parameters())
        log.info("training %s seed %d: %d parameters, %d windows of %d steps", name, seed, n_params, len(train_w[0]), length)
        res = train_model(
            f"{name}/seed{seed}", model, train_w, val_w, cfg, gen, device,
            on_log=(lambda it, m, k=k: on_log(k, it, m)) if on_log else None,
        )
        s_test = torch.as_tensor(test_w[0], dtype=torch.float32, device=device)
        test_mse = evaluate_loss(res.model, s_test, torch.as_tensor(test_w[1], device=device), free_run=False)
        path = out_dir / f"seed{k}.pt"
        meta = {"seed": seed, "train": asdict(cfg), "test_mse": test_mse, "best_iteration": res.best_iteration}
        save_checkpoint(path, name, res.model.cpu(), arch, meta)
        results.append(SeedResult(seed, path, res, test_mse, n_params))
        log.info("%s seed %d: test MSE %.3g (best iteration %d) in %.1f s -> %s", name, seed, test_mse, res.best_iteration, res.seconds, path)
    return results
