"""One-step error of each ODE solver with the exact Acrobot field, beside the trained NODE's model error.

Run after `make repro` (it loads data/models/node/seed*.pt):

    .venv/bin/python benchmarks/solvers.py [--out benchmarks/solvers.md]

From energy-bounded starts under random actions, one control step of 0.2 s: the larger wrapped
angle error [rad] of each solver's step with the exact vector field (a) against Gymnasium's step
(one classic RK4 step, the plant) and (b) against the exact flow (classic RK4 with 1,000
sub-steps); Gymnasium's own step against the exact flow; and each trained NODE's one-step error
against Gymnasium's step on the same transitions. A field trained through a scheme other than the
plant's fits the schemes' difference as well as the physics.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torchdiffeq import odeint

import nodempc.models.node  # noqa: F401  (registers rk4_classic)
from nodempc.data import sample_starts
from nodempc.evaluation.horizon import angle_error
from nodempc.models.training import load_trained
from nodempc.plants import acrobot

STARTS = 2000
SOLVERS = [("rk4_classic", {}), ("rk4", {}), ("midpoint", {}), ("euler", {}), ("dopri5", {"rtol": 1e-7, "atol": 1e-9})]
EXACT_SUBSTEPS = 1000


class _Exact(nn.Module):
    def __init__(self, torque: torch.Tensor) -> None:
        super().__init__()
        self.torque = torque

    def forward(self, t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:  # noqa: ARG002
        return acrobot.dsdt(y, self.torque)


def _step(method: str, kw: dict, field: nn.Module, y0: torch.Tensor, substeps: int = 1) -> np.ndarray:
    t = torch.tensor([0.0, acrobot.DT], dtype=torch.float64)
    opts = {"options": {"step_size": acrobot.DT / substeps}} if method != "dopri5" else {}
    return acrobot.wrap_and_clip(odeint(field, y0, t, method=method, **opts, **kw)[-1].numpy())


def _stats(err: np.ndarray) -> str:
    return f"{np.median(err):.2e} | {np.percentile(err, 90):.2e}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--out", default="benchmarks/solvers.md")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    starts = sample_starts("energy_bounded", STARTS, rng, 20.0)
    actions = rng.integers(0, acrobot.N_ACTIONS, STARTS)
    y0 = torch.tensor(starts)
    field = _Exact(torch.tensor(np.asarray(acrobot.TORQUES)[actions], dtype=torch.float64))
    plant = acrobot.step(starts, actions)  # Gymnasium's step (proven equal in tests/test_acrobot.py)
    exact = _step("rk4_classic", {}, field, y0, EXACT_SUBSTEPS)
    rows = [f"| Gymnasium's step (the plant) | - | - | {_stats(angle_error(plant, exact))} |"]
    for method, kw in SOLVERS:
        got = _step(method, kw, field, y0)
        rows.append(f"| `{method}`, one step, exact field | {_stats(angle_error(got, plant))} | {_stats(angle_error(got, exact))} |")
    models, paths = load_trained(args.models, ["node"])  # the one loader: seeds in numeric order, one device rule
    for model, path in zip(models["node"], paths["node"], strict=True):
        with torch.inference_mode():
            pred = model.step(torch.tensor(starts, dtype=torch.float32), torch.tensor(actions))[0].double().numpy()
        rows.append(f"| trained NODE `{path.stem}` (`{model.method}`) | {_stats(angle_error(pred, plant))} | "
                    f"{_stats(angle_error(pred, exact))} |")
    lines = [
        "# One-step error of the ODE solvers and of the trained NODE", "",
        f"Command: `{' '.join([Path(sys.executable).name, *sys.argv])}`  ",
        f"{STARTS} energy-bounded starts (below 20 J), random actions, one step of {acrobot.DT} s; the larger wrapped angle error [rad]. "
        f"Exact flow: classic RK4 with {EXACT_SUBSTEPS} sub-steps.", "",
        "| one step of | vs Gymnasium's step: median | p90 | vs the exact flow: median | p90 |",
        "|---|---|---|---|---|",
        *rows, "",
    ]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
