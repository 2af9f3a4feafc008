"""The comparison of training variants: one seed per variant on the pipeline's split data, ranked on validation.

Run after `make repro` (it reads data/split/):

    .venv/bin/python benchmarks/tune.py [--iterations 10000] [--models gru ...] [--out benchmarks/tuning.md]

Each row trains one model for the same number of iterations with the default params except the
columns shown. Variants of a model are ranked by their validation loss: the loss on the validation
episodes that training holds out of the train split (``train.common.val_fraction``), the one that
picks each model's best checkpoint. The one-step validation MSE per start distribution is shown
beside it. The test split is read once, for the last column only, after the ranking: it plays no
part in choosing a variant (choosing on it would make the test MSE of the chosen one optimistic).
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import torch

from nodempc.config import Params, load_params
from nodempc.data import read_table, split_by_episode, to_windows
from nodempc.models import TransitionModel
from nodempc.models.fit import CodecConfig, fit_seeds
from nodempc.models.training import TrainConfig, evaluate_loss, window_length
from nodempc.studies import logs

log = logging.getLogger("nodempc.tune")

# (model, architecture overrides, training overrides); the first row of each model is its default.
VARIANTS = [
    ("mlp", {}, {}),
    ("mlp", {}, {"batch_size": 64, "lr": 1e-3}),
    ("mlp", {"hidden": [256, 256, 256]}, {}),
    ("mlp", {"hidden": [256, 256]}, {}),
    ("node", {}, {}),
    ("node", {}, {"batch_size": 64, "lr": 1e-3}),
    ("node", {}, {"lr": 1e-3}),
    ("node", {"mechanical_prior": False}, {}),
    ("gru", {}, {}),
    ("gru", {}, {"batch_size": 64, "lr": 1e-3}),
    ("gru", {}, {"lr": 1e-3}),
    ("gru", {"hidden_size": 256, "head": [256]}, {}),
    ("gru", {"window": 16}, {}),
]
Variant = tuple[str, dict[str, Any], dict[str, Any]]


@dataclass
class VariantResult:
    model: str
    changed: str  # "default" or the overrides, "k=v, ..."
    parameters: int
    val_loss: float  # the validation loss of the best checkpoint: what ranks the variants
    val_mse: dict[str, float]  # one-step validation MSE per start distribution of the validation episodes
    test_mse: float  # overall one-step test MSE: reported, never used to choose
    seconds: float
    rank: int = 0  # 1 = lowest validation loss among the variants of its model


def mse_by_start(model: TransitionModel, table: pa.Table, length: int) -> dict[str, float]:
    """Teacher-forced standardised MSE over the windows of ``length`` steps of each start distribution in ``table``."""
    out = {}
    for kind in sorted(set(table["start"].to_pylist())):
        states, actions, _ = to_windows(table.filter(pc.equal(table["start"], kind)), length)  # (N, L + 1, 4), (N, L)
        if len(states):
            out[kind] = evaluate_loss(model, torch.as_tensor(states, dtype=torch.float32), torch.as_tensor(actions), False)
    return out


def evaluate_variants(
    params: Params, train: pa.Table, test: pa.Table, variants: Sequence[Variant] = VARIANTS, iterations: int | None = None
) -> list[VariantResult]:
    """Train one seed (``params.seed``) of each variant on ``train`` and rank the variants of each model on validation.

    The validation episodes are those ``fit_seeds`` holds out of ``train`` (the same seeded split);
    ``test`` gives only ``test_mse``.
    """
    common = params.train.common
    base = {k: v for k, v in common.model_dump().items() if k in TrainConfig.__dataclass_fields__}
    if iterations:
        base["iterations"] = iterations
    _, val_part = split_by_episode(train, common.val_fraction, params.seed)  # fit_seeds' split, seeded by the first seed
    results = []
    for name, arch_over, cfg_over in variants:
        arch = {**getattr(params.train, name).model_dump(exclude={"optimizer", "lr"}), **arch_over}
        cfg = TrainConfig(**{**base, **cfg_over})
        with tempfile.TemporaryDirectory() as tmp:
            res = fit_seeds(name, arch, CodecConfig(), cfg, train, test, common.val_fraction, [params.seed], tmp,
                            torch.device("cpu"), arch.get("window", 1), workers=1, progress=False)[0]
        length = window_length(name, cfg.rollout_steps, arch.get("window", 1))
        changed = ", ".join(f"{k}={v}" for k, v in {**arch_over, **cfg_over}.items()) or "default"
        results.append(VariantResult(name, changed, res.parameters, res.result.best_val_loss, mse_by_start(res.result.model, val_part, length),
                                     res.test_mse["all"], res.result.seconds))
        log.info("%s %s: validation loss %.3g", name, changed, results[-1].val_loss)
    for name in dict.fromkeys(r.model for r in results):
        for rank, r in enumerate(sorted((r for r in results if r.model == name), key=lambda r: r.val_loss), 1):
            r.rank = rank
    return results


def render(results: Sequence[VariantResult], iterations: int, seed: int, command: str) -> str:
    """benchmarks/tuning.md: the variants of each model in validation order, the test MSE last."""
    kinds = sorted({k for r in results for k in r.val_mse})
    rows = [f"| {r.model} | {r.rank} | {r.changed} | {r.parameters} | {r.val_loss:.3g} | "
            + " | ".join(f"{r.val_mse[k]:.3g}" if k in r.val_mse else "-" for k in kinds)
            + f" | {r.seconds:.0f} | {r.test_mse:.3g} |" for r in sorted(results, key=lambda r: (r.model, r.rank))]
    best = "; ".join(f"{r.model}: {r.changed}" for r in results if r.rank == 1)
    return "\n".join([
        "# Training variants",
        "",
        f"Command: `{command}`  ",
        f"{iterations} iterations, seed {seed}, one thread; everything else as params.yaml.",
        "",
        "Ranked within each model by the validation loss (the validation episodes held out of the train split, the loss",
        "that picks the best checkpoint); the per-start columns are the one-step validation MSE. The last column is the",
        "test split, read after the ranking and not used to choose.",
        "",
        f"Lowest validation loss: {best}.",
        "",
        "| model | rank (validation) | changed from the default | parameters | validation loss | "
        + " | ".join(f"validation MSE, {k} starts" for k in kinds) + " | train [s] | test MSE (not used to choose) |",
        "|" + "---|" * (7 + len(kinds)),
        *rows,
        "",
    ])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--iterations", type=int, default=None, help="default: train.common.iterations")
    parser.add_argument("--train", default="data/split/train.parquet")
    parser.add_argument("--test", default="data/split/test.parquet")
    parser.add_argument("--out", default="benchmarks/tuning.md")
    parser.add_argument("--models", nargs="+", default=None, help="only these models' variants (default: every model's)")
    args = parser.parse_args()
    logs("tune")
    params = load_params(args.params)
    variants = [v for v in VARIANTS if args.models is None or v[0] in args.models]
    results = evaluate_variants(params, read_table(args.train), read_table(args.test), variants, args.iterations)
    command = " ".join([Path(sys.executable).name, *sys.argv])
    Path(args.out).write_text(render(results, args.iterations or params.train.common.iterations, params.seed, command))
    log.info("wrote %s", args.out)


if __name__ == "__main__":
    main()
