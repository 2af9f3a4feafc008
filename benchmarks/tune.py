"""The comparison that chose the training defaults: one seed per variant on the pipeline's split data.

Run after `make repro` (it reads data/split/):

    .venv/bin/python benchmarks/tune.py [--iterations 10000] [--out benchmarks/tuning.md]

Each row trains one model for the same number of iterations with the default params except the
columns shown, and reports the standardised one-step test MSE (overall, reset starts, energy-bounded
starts) and the training time on one thread. The defaults in params.yaml are the rows marked "default".
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch

from nodempc.config import load_params
from nodempc.data import read_table
from nodempc.fit import CodecConfig, fit_seeds
from nodempc.training import TrainConfig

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
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--iterations", type=int, default=None, help="default: train.common.iterations")
    parser.add_argument("--out", default="benchmarks/tuning.md")
    args = parser.parse_args()
    params = load_params(args.params)
    common = params.train.common
    train, test = read_table("data/split/train.parquet"), read_table("data/split/test.parquet")
    base = {k: v for k, v in common.model_dump().items() if k in TrainConfig.__dataclass_fields__}
    if args.iterations:
        base["iterations"] = args.iterations
    rows = []
    for name, arch_over, cfg_over in VARIANTS:
        arch = {**getattr(params.train, name).model_dump(exclude={"optimizer", "lr"}), **arch_over}
        cfg = TrainConfig(**{**base, **cfg_over})
        with tempfile.TemporaryDirectory() as tmp:
            res = fit_seeds(name, arch, CodecConfig(), cfg, train, test, common.val_fraction, [params.seed], tmp,
                            torch.device("cpu"), arch.get("window", 1), workers=1, progress=False)[0]
        changed = ", ".join(f"{k}={v}" for k, v in {**arch_over, **cfg_over}.items()) or "default"
        mse = res.test_mse
        rows.append(f"| {name} | {changed} | {res.parameters} | {mse['all']:.3g} | {mse.get('reset', float('nan')):.3g} | "
                    f"{mse.get('energy_bounded', float('nan')):.3g} | {res.result.seconds:.0f} |")
        print(rows[-1], flush=True)
    lines = [
        "# Training variants",
        "",
        f"Command: `{' '.join([Path(sys.executable).name, *sys.argv])}`  ",
        f"{base['iterations']} iterations, seed {params.seed}, one thread; everything else as params.yaml.",
        "",
        "| model | changed from the default | parameters | test MSE | reset starts | energy-bounded starts | train [s] |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]
    Path(args.out).write_text("\n".join(lines))


if __name__ == "__main__":
    main()
