"""How the task suite's costs, weights and horizons were chosen: the oracle on the tuning episodes only.

    .venv/bin/python benchmarks/task_tuning.py [--episodes 20] [--out benchmarks/task_tuning.md]

Every row runs one task with the default params except the settings shown, planned by the true dynamics
(the oracle) on episode seeds ``mpc.tuning_seed`` + i, which the pipeline's evaluation (from ``mpc.seed``)
never uses. A setting is kept when the oracle solves its task there; it is the planner and cost that are
tuned, so the models (stage tasks) are judged against an oracle that was not tuned on their episodes.
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path
from typing import Any

import torch
import yaml

from nodempc.config import parse_params
from nodempc.io import write_text
from nodempc.planning import make_controller, tasks
from nodempc.planning.episodes import run_episodes
from nodempc.studies import logs

# (task, overrides of params.tasks.<task>); the defaults of params.yaml come first for each task.
VARIANTS: list[tuple[str, dict[str, Any]]] = [
    ("tip_height", {}),
    ("tip_height", {"height": 0.5}),
    ("tip_height", {"height": 1.0}),
    ("tip_height", {"height": 1.9}),
    ("reach", {}),
    ("reach", {"horizon": 15}),
    ("reach", {"horizon": 15, "distance_weight": 3.0}),
    ("reach", {"horizon": 15, "energy_weight": 3.0}),
    ("stay_up", {}),
    ("stay_up", {"energy_weight": 0.0}),
    ("stay_up", {"energy_weight": 0.0, "horizon": 25}),
    ("stay_up", {"energy_weight": 3.0}),
    ("low_effort", {}),
    ("low_effort", {"effort_weight": 0.07}),
    ("low_effort", {"effort_weight": 0.1}),
    ("low_effort", {"effort_weight": 0.5}),
    ("rest", {}),
]


def run(raw: dict[str, Any], name: str, over: dict[str, Any], episodes: int) -> dict[str, Any]:
    raw = copy.deepcopy(raw)
    raw["tasks"][name].update(over)
    params = parse_params(raw)
    task = tasks.build(name, params)
    seeds = list(range(params.mpc.tuning_seed, params.mpc.tuning_seed + episodes))
    ctrl = make_controller("oracle", task.planner(params.mpc.planner), task.cost, seed=params.mpc.tuning_seed)
    tic = time.perf_counter()
    eps = run_episodes(ctrl, seeds, task.max_steps, task.start, until=task.until, line_ends=task.line_ends)
    return {**tasks.summarize(task, [eps]), "seconds": time.perf_counter() - tic}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--out", default="benchmarks/task_tuning.md")
    args = parser.parse_args()
    log = logs("task_tuning")
    torch.set_num_threads(1)
    raw = yaml.safe_load(Path(args.params).read_text())
    rows = []
    for name, over in VARIANTS:
        s = run(raw, name, over, args.episodes)
        setting = ", ".join(f"{k}={v}" for k, v in over.items()) or "params.yaml"
        figure = f"{s['fraction_up']:.3f} up" if name == "stay_up" else f"{s['mean_steps']:.1f}"
        rows.append(f"| `{name}` | {setting} | {s['success_rate']:.0%} | {figure} | {s['mean_effort']:.1f} |")
        log.info("%s (%.0f s)", rows[-1], s["seconds"])
    p = parse_params(raw).mpc
    text = "\n".join([
        "# Task suite: the oracle on the tuning episodes",
        "",
        f"`python benchmarks/task_tuning.py` (generated): the true dynamics on episode seeds {p.tuning_seed}-"
        f"{p.tuning_seed + args.episodes - 1}, planner {p.planner.method} {p.planner.samples} x {p.planner.iterations}, "
        "each row the defaults of `params.yaml` but the setting shown. Mean steps to the goal (the cap where missed); "
        "`stay_up`: the mean fraction of steps up. Effort: summed abs(torque).",
        "",
        "| task | setting | success | mean steps | effort |",
        "|---|---|---|---|---|",
        *rows,
        "",
    ])
    write_text(args.out, text)


if __name__ == "__main__":
    main()
