"""Planning speed of every controller, alone and batched, its share of the matmul peak, and success vs planning compute.

Run after `make repro` (it loads data/models/<model>/seed0.pt):

    .venv/bin/python benchmarks/latency.py [--params params.yaml] [--out benchmarks/results.md] [--episodes N] [--quick]

In one run, on the tuning episode seeds (``mpc.tuning_seed`` ..., never the evaluation's ``mpc.seed`` ...):

* **single episode** (the real-time figure): median milliseconds per planned action of one episode
  planned alone, for each controller at the planner settings of params.yaml, on 1 and 2 torch threads;
* **batched**: ``mpc.tuning_episodes`` episodes planned together, as the mpc stage does: episodes per
  minute, and the share of the machine's float32 matmul peak that the rollouts' layers reach
  (peak measured in the same run, so that the share is a ratio of two numbers taken together);
* **success vs compute** for the NODE: success rate, mean steps and milliseconds over the tuning episodes for a
  grid of samples x iterations: the NODE's trade-off. The default itself is chosen by ``benchmarks/planner_grid.py``
  with the oracle and every architecture, by the rule written there.

Writes ``--out`` (Markdown) and the same numbers as JSON beside it (``results.json``), which the
README's generated block reads.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nodempc.config import PlannerParams, load_params
from nodempc.models import TransitionModel, macs_per_step
from nodempc.models.training import load_checkpoint
from nodempc.planning import make_controller
from nodempc.planning.episodes import run_episode, run_episodes
from nodempc.studies import logs

SINGLE_STEPS = 40  # [steps] of each single-episode timing run (the swing-up's first half)
BATCH_STEPS = 60  # [steps] cap of the batched timing run
COMPUTE_GRID = [(50, 2), (100, 2), (100, 3), (200, 2), (200, 3), (400, 3)]  # (samples, iterations) for the NODE


def matmul_peak_gflops(threads: int, n: int = 1024, repeats: int = 10) -> float:
    """Best-case float32 GEMM throughput [GFLOP/s] of this machine at ``threads``."""
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    times = []
    for _ in range(repeats):
        tic = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - tic)
    return 2 * n**3 / statistics.median(times) / 1e9


def model_flops_per_step(model: TransitionModel) -> float:
    """FLOPs (2 x multiply-accumulates) of one prediction step per sample, counted by the model's own hooks."""
    states = torch.zeros(8, 4)
    return 2.0 * macs_per_step(model, states, torch.zeros(8, dtype=torch.long))


# The planning paths compared: the models' own steps, every sample's every step (the reference), and
# the default: fused steps (planning/fused.py) over each distinct action prefix once.
PATHS = {"reference": {"fused": False, "share_prefixes": False}, "default": {"fused": True, "share_prefixes": True}}


def controller(name: str, pl: PlannerParams, cost: Any, model: TransitionModel | None, seed: int, path: str) -> Any:
    """A controller on planning ``path`` whose dynamics count the model rows they compute (``ctrl.rows``)."""
    ctrl = make_controller(name, pl, cost, model, seed=seed, **PATHS[path])
    ctrl.rows = 0
    step, rollout = ctrl.dynamics.step, ctrl.dynamics.rollout

    def counted_step(states: torch.Tensor, actions: torch.Tensor, hidden: Any = None) -> Any:
        ctrl.rows += states.shape[0]
        return step(states, actions, hidden)

    def counted_rollout(states: torch.Tensor, actions: torch.Tensor, hidden: Any = None) -> torch.Tensor:
        ctrl.rows += actions.numel()
        return rollout(states, actions, hidden)

    ctrl.dynamics.step, ctrl.dynamics.rollout = counted_step, counted_rollout
    return ctrl


def single_episode_ms(name: str, pl: PlannerParams, cost: Any, model: TransitionModel | None, seed: int, path: str) -> float:
    """Median ms per planned action of one episode planned alone, over its first SINGLE_STEPS steps."""
    ctrl = controller(name, pl, cost, model, seed, path)
    run_episode(ctrl, seed, max_steps=3)  # warm-up
    return 1000 * statistics.median(run_episode(ctrl, seed, max_steps=SINGLE_STEPS).seconds_per_action)


def batched(name: str, pl: PlannerParams, cost: Any, model: TransitionModel | None, seeds: list[int], max_steps: int,
            path: str = "default") -> dict[str, float]:
    """Episodes planned together: wall time, planned actions, model rows computed, success and steps."""
    ctrl = controller(name, pl, cost, model, seeds[0], path)
    tic = time.perf_counter()
    eps = run_episodes(ctrl, seeds, max_steps=max_steps)
    seconds = time.perf_counter() - tic
    actions = sum(e.steps for e in eps)
    rows = [len([e for e in eps if e.steps > t]) for t in range(max(e.steps for e in eps))]  # episodes planned at step t
    return {"seconds": seconds, "actions": actions, "row_steps": float(sum(rows)), "rows_computed": float(ctrl.rows),
            "success_rate": float(np.mean([e.terminated for e in eps])), "mean_steps": float(np.mean([e.steps for e in eps])),
            "actions_sha1": [hashlib.sha1(np.asarray(e.actions, dtype=np.int64).tobytes()).hexdigest()[:12] for e in eps]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--out", default="benchmarks/results.md")
    parser.add_argument("--episodes", type=int, default=None, help="tuning episodes (default: mpc.tuning_episodes)")
    parser.add_argument("--quick", action="store_true", help="4 episodes and 2 grid points (a smoke run)")
    args = parser.parse_args()
    log = logs("latency")
    params = load_params(args.params)
    mp, pl, cost = params.mpc, params.mpc.planner, params.mpc.cost
    n_tune = 4 if args.quick else args.episodes or mp.tuning_episodes
    seeds = list(range(mp.tuning_seed, mp.tuning_seed + n_tune))
    models = {m: load_checkpoint(Path(args.models) / m / "seed0.pt")[0] for m in params.models}
    names = ["oracle", *params.models]
    peaks = {t: matmul_peak_gflops(t) for t in (1, 2)}
    single, batch, compute = [], [], []
    for threads, path in ((1, "reference"), (1, "default"), (2, "default")):
        torch.set_num_threads(threads)
        for name in names:
            ms = single_episode_ms(name, pl, cost, models.get(name), seeds[0], path)
            single.append({"controller": name, "threads": threads, "path": path, "ms_per_action": ms})
            b = batched(name, pl, cost, models.get(name), seeds, BATCH_STEPS, path)
            dense = b["row_steps"] * pl.samples * pl.iterations * pl.horizon  # model rows of every sample's every step
            row = {"controller": name, "threads": threads, "path": path, "episodes": n_tune, "ms_per_action": 1000 * b["seconds"] / b["actions"],
                   "episodes_per_minute_at_66_steps": 60 * b["actions"] / b["seconds"] / 66.0, "rows_computed_share": b["rows_computed"] / dense,
                   "actions_sha1": b["actions_sha1"]}
            if name in models:  # the FLOPs of the rows the rollouts computed, per second, against the peak
                row["share_of_peak"] = model_flops_per_step(models[name]) * b["rows_computed"] / b["seconds"] / 1e9 / peaks[threads]
            batch.append(row)
            log.info("%s %s", single[-1], batch[-1])
    torch.set_num_threads(mp.threads)
    grid = COMPUTE_GRID[:2] if args.quick else COMPUTE_GRID
    for samples, iterations in grid:
        g = pl.model_copy(update={"samples": samples, "iterations": iterations})
        b = batched("node", g, cost, models.get("node"), seeds, mp.max_steps)
        compute.append({"samples": samples, "iterations": iterations, "episodes": n_tune, "success_rate": b["success_rate"],
                        "mean_steps": b["mean_steps"], "ms_per_action_batched": 1000 * b["seconds"] / b["actions"],
                        "default": samples == pl.samples and iterations == pl.iterations})
        log.info("%s", compute[-1])
    result = {"command": " ".join([Path(sys.executable).name, *sys.argv]), "machine": platform.processor() or platform.machine(),
              "torch": torch.__version__, "planner": pl.model_dump(), "tuning_seed": mp.tuning_seed, "tuning_episodes": n_tune,
              "matmul_peak_gflops": {str(t): v for t, v in peaks.items()}, "single_episode": single, "batched": batch,
              "success_vs_compute": compute}
    out = Path(args.out)
    out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    out.write_text(render(result))
    print(render(result))


def render(r: dict[str, Any]) -> str:
    """Markdown of one benchmark run."""
    pl = r["planner"]
    lines = [
        "# Planning speed", "",
        f"Command: `{r['command']}`  ",
        f"Machine: {r['machine']}, torch {r['torch']}. Planner: {pl['method']}, horizon {pl['horizon']}, "
        f"{pl['samples']} samples x {pl['iterations']} iterations. Episode seeds {r['tuning_seed']} to "
        f"{r['tuning_seed'] + r['tuning_episodes'] - 1} (tuning seeds; the evaluation never uses them). The control period is 200 ms.",
        f"Matmul peak measured in this run (float32 1024 x 1024 GEMM): {r['matmul_peak_gflops']['1']:.0f} GFLOP/s on 1 thread, "
        f"{r['matmul_peak_gflops']['2']:.0f} on 2.", "",
        "## One episode alone (the real-time figure) and episodes planned together", "",
        "Planning paths: `reference` runs the models' own `step` on every sample's every step (torch's float64 oracle); "
        "`default` runs the fused steps of `planning/fused.py` on each distinct action prefix once (the NumPy oracle, "
        "dense below 400 rows). *Rows computed*: the model rows the rollouts ran, as a share of every sample's every "
        "step; *share of the peak*: the FLOPs of those rows per second against the GEMM peak above.", "",
        "| controller | threads | path | ms per action, alone (median) | ms per action, batched | episodes per minute, batched "
        "(66-step episodes) | rows computed | share of the matmul peak, batched |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s, b in zip(r["single_episode"], r["batched"], strict=True):
        share = f"{100 * b['share_of_peak']:.0f}%" if "share_of_peak" in b else "-"
        lines.append(f"| {s['controller']} | {s['threads']} | {s['path']} | {s['ms_per_action']:.1f} | {b['ms_per_action']:.2f} | "
                     f"{b['episodes_per_minute_at_66_steps']:.0f} | {100 * b['rows_computed_share']:.0f}% | {share} |")
    ref = {b["controller"]: b["actions_sha1"] for b in r["batched"] if b["path"] == "reference"}
    same = [f"{b['controller']} {sum(x == y for x, y in zip(ref[b['controller']], b['actions_sha1'], strict=True))}/{len(ref[b['controller']])}"
            for b in r["batched"] if b["path"] == "default" and b["threads"] == 1 and b["controller"] in ref]
    if same:
        lines += ["", "Batched episodes whose actions (every step up to the cap) are identical on the `reference` and `default` paths: "
                  f"{', '.join(same)}. The fused steps round differently in float32 (`tests/test_fused.py`), so a near tie between "
                  "two plans can break the other way; on the fused steps and the oracle, prefix sharing alone changes no number."]
    lines += ["", f"## NODE: success vs planning compute ({r['tuning_episodes']} tuning episodes, batched)", "",
              "| samples | iterations | samples x iterations | success | mean steps | ms per action, batched |", "|---|---|---|---|---|---|"]
    for c in r["success_vs_compute"]:
        mark = " (default)" if c["default"] else ""
        lines.append(f"| {c['samples']}{mark} | {c['iterations']} | {c['samples'] * c['iterations']} | {100 * c['success_rate']:.0f}% | "
                     f"{c['mean_steps']:.1f} | {c['ms_per_action_batched']:.2f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
