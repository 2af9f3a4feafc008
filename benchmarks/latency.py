"""Planning latency of every controller, and how much of the machine's matmul peak each model reaches.

Run after `make repro` (it loads data/models/<model>/seed0.pt):

    .venv/bin/python benchmarks/latency.py [--params params.yaml] [--out benchmarks/results.md]

For each controller at the planner settings of params.yaml it times one planning call (ms per action)
from states along a true-dynamics swing-up, with 1 and 2 torch threads; it times one batched rollout of
M sequences x H steps per model; and it measures the machine's float32 matmul peak in the same run, so
that the share of peak each rollout reaches is a ratio of two numbers taken together.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from nodempc.config import load_params
from nodempc.control import closed_loop_true
from nodempc.models import TransitionModel
from nodempc.models.node import NODEModel
from nodempc.planning import TrueDynamics, make_controller
from nodempc.training import load_checkpoint

REPEATS = 15


def median_ms(fn, repeats: int = REPEATS) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        tic = time.perf_counter()
        fn()
        times.append(time.perf_counter() - tic)
    return 1000 * statistics.median(times)


def matmul_peak_gflops(threads: int, n: int = 1024) -> float:
    """Best-case float32 GEMM throughput [GFLOP/s] of this machine at ``threads``."""
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    ms = median_ms(lambda: a @ b, repeats=10)
    return 2 * n**3 / (ms / 1000) / 1e9


def rollout_flops(model: TransitionModel, m: int, h: int) -> float:
    """Multiply-adds x 2 of the linear and recurrent layers in one M x H rollout."""
    macs = 0
    for mod in model.modules():
        if isinstance(mod, nn.Linear):
            macs += mod.in_features * mod.out_features
        elif isinstance(mod, nn.GRU):
            macs += 3 * mod.hidden_size * (mod.input_size + mod.hidden_size)
    evals = 4 if isinstance(model, NODEModel) and model.method == "rk4" else 1
    return 2.0 * macs * evals * m * h


def _fmt(x: float | None, spec: str) -> str:
    if x is None:
        return "-"
    return format(x, spec.removesuffix("%")) + ("%" if spec.endswith("%") else "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--out", default="benchmarks/results.md")
    args = parser.parse_args()
    params = load_params(args.params)
    pl = params.mpc.planner
    models = {m: load_checkpoint(Path(args.models) / m / "seed0.pt")[0] for m in params.models}
    torch.set_num_threads(1)
    # States a swing-up visits: the planner is timed where it works in the episode, not only at rest.
    states, _ = closed_loop_true(make_controller("oracle", pl, params.mpc.cost, seed=0), np.zeros(4), 60)
    probe = states[::6]
    rows, roll_rows = [], []
    peaks = {t: matmul_peak_gflops(t) for t in (1, 2)}
    for threads in (1, 2):
        torch.set_num_threads(threads)
        for name in ["oracle", *params.models]:
            ctrl = make_controller(name, pl, params.mpc.cost, models.get(name), seed=0)
            per_state = []
            for s in probe:
                ctrl.reset()
                per_state.append(median_ms(lambda s=s, ctrl=ctrl: ctrl.act(s), repeats=5))
            rows.append((name, threads, statistics.median(per_state), max(per_state)))
    torch.set_num_threads(1)
    x0 = torch.as_tensor(probe[3], dtype=torch.float32).expand(pl.samples, -1)
    seqs = torch.randint(0, 3, (pl.samples, pl.horizon))
    with torch.inference_mode():
        oracle = TrueDynamics()
        roll_rows.append(("oracle", median_ms(lambda: oracle.rollout(x0.double(), seqs)), None))
        for name, model in models.items():
            ms = median_ms(lambda model=model: model.rollout(x0, seqs))
            gflops = rollout_flops(model, pl.samples, pl.horizon) / (ms / 1000) / 1e9
            roll_rows.append((name, ms, gflops))
    lines = [
        "# Planning latency",
        "",
        f"Command: `{' '.join([Path(sys.executable).name, *sys.argv])}`  ",
        f"Machine: {platform.processor() or platform.machine()}, torch {torch.__version__}.  ",
        f"Planner: {pl.method}, horizon {pl.horizon}, {pl.samples} samples x {pl.iterations} iterations (M x H = {pl.samples} x {pl.horizon}).",
        "Medians over repeated planning calls from 10 states along a swing-up; the control period is 200 ms.",
        "",
        "| controller | threads | ms per action (median) | ms per action (worst state) |",
        "|---|---|---|---|",
        *[f"| {n} | {t} | {ms:.1f} | {worst:.1f} |" for n, t, ms, worst in rows],
        "",
        f"Matmul peak measured in this run (float32 1024x1024 GEMM): {peaks[1]:.1f} GFLOP/s on 1 thread, {peaks[2]:.1f} on 2.",
        "",
        "| model | one M x H rollout [ms], 1 thread | GFLOP/s in its layers | share of the 1-thread peak |",
        "|---|---|---|---|",
        *[f"| {n} | {ms:.1f} | {_fmt(g, '.1f')} | {_fmt(None if g is None else 100 * g / peaks[1], '.0f%')} |" for n, ms, g in roll_rows],
        "",
    ]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
