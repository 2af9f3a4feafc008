"""Choose the planner's samples x iterations on the tuning episodes, with the oracle and every learned architecture.

Run after `make repro` (it loads data/models/<model>/seed0.pt):

    .venv/bin/python benchmarks/planner_grid.py [--params params.yaml] [--out benchmarks/planner_grid.md]

Every controller (the oracle and the seed-0 model of each architecture in ``models``) plans the tuning episodes
(``mpc.tuning_seed`` + i, i < ``mpc.tuning_episodes``, never the evaluation's ``mpc.seed`` + i) at every point of
the grid, with the rest of ``mpc.planner`` and ``mpc.cost`` as params.yaml says, all episodes planned together
as the mpc stage plans them. The rule that picks the default:

1. every controller reaches the line in every tuning episode;
2. each controller's mean steps are within ``--tolerance`` (3%) of its own best over the grid;
3. among the settings that pass, the cheapest: fewest rollouts per action (samples x iterations), then fewer
   iterations (they run in sequence).

The script prints the setting the rule picks and whether params.yaml's default is it. It writes ``--out``
(Markdown) and the same numbers as JSON beside it.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nodempc.config import load_params
from nodempc.models.training import load_trained
from nodempc.planning import make_controller
from nodempc.planning.episodes import run_episodes
from nodempc.studies import logs

GRID = [(50, 2), (50, 3), (100, 2), (100, 3), (200, 2), (200, 3), (400, 3)]  # (samples, iterations)


def pick(rows: list[dict[str, Any]], tolerance: float) -> tuple[int, int] | None:
    """The rule (module doc) over the grid's rows: {"controller", "samples", "iterations", "success_rate", "mean_steps"}."""
    best = {c: min(r["mean_steps"] for r in rows if r["controller"] == c) for c in {r["controller"] for r in rows}}
    passing = []
    for point in dict.fromkeys((r["samples"], r["iterations"]) for r in rows):
        mine = [r for r in rows if (r["samples"], r["iterations"]) == point]
        if all(r["success_rate"] == 1.0 and r["mean_steps"] <= (1 + tolerance) * best[r["controller"]] for r in mine):
            passing.append(point)
    return min(passing, key=lambda p: (p[0] * p[1], p[1])) if passing else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--out", default="benchmarks/planner_grid.md")
    parser.add_argument("--tolerance", type=float, default=0.03, help="mean steps within this fraction of each controller's best")
    args = parser.parse_args()
    log = logs("planner_grid")
    params = load_params(args.params)
    mp = params.mpc
    torch.set_num_threads(mp.threads)
    seeds = list(range(mp.tuning_seed, mp.tuning_seed + mp.tuning_episodes))
    models, _ = load_trained(args.models, params.models, count=1)  # the seed-0 model of each architecture
    rows = []
    for samples, iterations in GRID:
        planner = mp.planner.model_copy(update={"samples": samples, "iterations": iterations})
        for name in ["oracle", *models]:
            model = models[name][0] if name in models else None
            tic = time.perf_counter()
            eps = run_episodes(make_controller(name, planner, mp.cost, model, seed=mp.tuning_seed), seeds, mp.max_steps, mp.start)
            seconds = time.perf_counter() - tic
            rows.append({"controller": name, "samples": samples, "iterations": iterations,
                         "success_rate": float(np.mean([e.terminated for e in eps])), "mean_steps": float(np.mean([e.steps for e in eps])),
                         "ms_per_action": 1000 * seconds / sum(e.steps for e in eps)})
            log.info("%s", rows[-1])
    chosen = pick(rows, args.tolerance)
    default = (mp.planner.samples, mp.planner.iterations)
    result = {"command": " ".join([Path(sys.executable).name, *sys.argv]), "machine": platform.processor() or platform.machine(),
              "tuning_seed": mp.tuning_seed, "tuning_episodes": mp.tuning_episodes, "tolerance": args.tolerance,
              "planner": mp.planner.model_dump(), "cost": mp.cost.kind, "rows": rows, "chosen": chosen, "default": list(default)}
    out = Path(args.out)
    out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    out.write_text(render(result))
    print(render(result))


def render(r: dict[str, Any]) -> str:
    controllers = list(dict.fromkeys(row["controller"] for row in r["rows"]))
    points = list(dict.fromkeys((row["samples"], row["iterations"]) for row in r["rows"]))
    cell = {(row["controller"], row["samples"], row["iterations"]): row for row in r["rows"]}
    chosen = tuple(r["chosen"]) if r["chosen"] else None
    lines = [
        "# Planner settings: samples x iterations on the tuning episodes", "",
        f"Command: `{r['command']}`  ",
        f"Machine: {r['machine']}. Tuning episode seeds {r['tuning_seed']} to {r['tuning_seed'] + r['tuning_episodes'] - 1} (never the "
        f"evaluation's), planned together; cost `{r['cost']}`, horizon {r['planner']['horizon']}; the oracle and the seed-0 model of each "
        "architecture.", "",
        "The rule (`benchmarks/planner_grid.py`): every controller reaches the line in every tuning episode, each controller's mean "
        f"steps within {r['tolerance']:.0%} of its own best over the grid, then the fewest rollouts per action (samples x iterations), "
        "then fewer iterations.", "",
        (f"Chosen: **{chosen[0]} x {chosen[1]}**" if chosen else "Chosen: none (no setting passes)")
        + ("" if chosen == tuple(r["default"]) else
           f" (params.yaml had {r['default'][0]} x {r['default'][1]} when this ran: set it to the chosen one)"),
        "",
        "| samples x iterations | " + " | ".join(f"{c}: success, mean steps, ms per action" for c in controllers) + " |",
        "|---|" + "---|" * len(controllers),
    ]
    for s, i in points:
        mark = " (chosen)" if (s, i) == chosen else ""
        lines.append(f"| {s} x {i}{mark} | " + " | ".join(
            f"{100 * cell[(c, s, i)]['success_rate']:.0f}%, {cell[(c, s, i)]['mean_steps']:.1f}, {cell[(c, s, i)]['ms_per_action']:.1f}"
            for c in controllers) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
