"""Choose the model-based loop's own settings on the tuning episodes, never the evaluation ones.

Two steps, each written to ``benchmarks/loop_tuning.json`` (with its provenance), which the loop
(``python -m nodempc.studies.mbrl``) reads as its defaults:

1. ``speed_scale``, the shaping cost's weight of tip speed against height: the oracle (true dynamics, the mpc
   stage's planner) plans with ``shaping_cost(speed_scale=s)`` on the tuning episodes for each s of the grid.
   Rule: the highest success rate, then the fewest mean steps.
2. The loop's exploration and collection (``epsilon``, then ``episodes_per_round`` with ``collect_max_steps``), a
   coordinate search: loops of NODE and MLP (``--models``), loop seeds ``TUNING_LOOP_SEEDS`` (their own data, apart
   from the evaluation loops' seeds), ``--rounds`` rounds, evaluated on the tuning episodes. Score: the mean return
   at the last evaluation within each budget of ``SCORE_BUDGETS`` training transitions (the report's budget rule),
   averaged over budgets, loop seeds and models. Highest wins.

    python benchmarks/loop_tuning.py                 # both steps (~25 min on 2 cores)
    python benchmarks/loop_tuning.py --only speed    # step 1 alone
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from nodempc import kernels
from nodempc.config import load_params
from nodempc.io import write_json
from nodempc.planning import make_controller
from nodempc.planning.episodes import run_episodes, summarize
from nodempc.planning.knowledge import shaping_cost
from nodempc.provenance import record
from nodempc.studies import logs, mbrl

log = logging.getLogger("nodempc.loop_tuning")

SPEED_SCALES = (2.5, 5.0, 10.0, 20.0, 40.0, 80.0, 160.0, 320.0, 640.0)
EPSILONS = (0.0, 0.1, 0.3)
COLLECTION = ((1, 200), (2, 200), (4, 100))  # (episodes_per_round, collect_max_steps): about the same data per round at most
TUNING_LOOP_SEEDS = (50, 51)
SCORE_BUDGETS = (250, 500, 1000)


def tune_speed_scale(params: Any) -> dict[str, Any]:
    p = params.mpc
    seeds = list(range(p.tuning_seed, p.tuning_seed + p.tuning_episodes))
    grid = {}
    for s in SPEED_SCALES:
        ev = summarize(run_episodes(make_controller("oracle", p.planner, shaping_cost(speed_scale=s), seed=p.tuning_seed), seeds))
        grid[str(s)] = {"success_rate": ev["success_rate"], "mean_steps": ev["mean_steps"]}
        log.info("speed_scale %s: success %.0f%%, mean steps %.1f", s, 100 * ev["success_rate"], ev["mean_steps"])
    best = max(SPEED_SCALES, key=lambda s: (grid[str(s)]["success_rate"], -grid[str(s)]["mean_steps"]))
    return {"chosen": best, "grid": grid, "rule": "highest success, then fewest mean steps (oracle, tuning episodes)"}


def at_budget(rounds: list[dict[str, Any]], budget: int) -> dict[str, Any] | None:
    within = [r for r in rounds if r["transitions"] <= budget]
    return within[-1] if within else None


def score(out_path: Path) -> float:
    """Mean return at the budgets, averaged over budgets, seeds and models, of the loops in ``out_path``."""
    vals = []
    for entry in json.loads(out_path.read_text()).values():
        for s in entry["per_seed"]:
            vals += [r["mean_return"] if (r := at_budget(s["rounds"], b)) else -500.0 for b in SCORE_BUDGETS]
    return float(np.mean(vals))


def run_setting(settings: dict[str, Any], models: list[str], rounds: int, jobs: int, tmp: Path) -> float:
    out = tmp / ("loop-" + "-".join(f"{k}={v}" for k, v in sorted(settings.items())) + ".json")
    if not out.is_file():
        mbrl.main(["--models", *models, "--seeds", *map(str, TUNING_LOOP_SEEDS), "--rounds", str(rounds), "--eval", "tuning",
                   "--jobs", str(jobs), "--out", str(out), "--untuned", "--set", *(f"{k}={v}" for k, v in settings.items())])
    result = score(out)
    log.info("%s: score %.1f", settings, result)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", choices=["speed", "loop"], default=None)
    parser.add_argument("--models", nargs="+", default=["node", "mlp"])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--work", default="benchmarks/.loop_tuning", help="the grid's loop files (kept: a rerun skips what ran)")
    args = parser.parse_args()
    logs("loop_tuning")
    params = load_params()
    provenance = record("benchmarks/loop_tuning.py", {  # the code as it starts
        "speed_scales": SPEED_SCALES, "epsilons": EPSILONS, "collection": COLLECTION, "loop_seeds": TUNING_LOOP_SEEDS, "budgets": SCORE_BUDGETS,
        "tuning_episodes": [params.mpc.tuning_seed, params.mpc.tuning_episodes], "defaults": asdict(mbrl.LoopConfig()), "only": args.only})
    path = mbrl.TUNING_FILE
    result: dict[str, Any] = json.loads(path.read_text()) if path.is_file() else {}
    chosen = dict(result.get("chosen", {}))
    if args.only in (None, "speed"):
        result["speed_scale"] = {**tune_speed_scale(params), "provenance": provenance}
        chosen["speed_scale"] = result["speed_scale"]["chosen"]
    if args.only in (None, "loop"):
        tmp = Path(args.work)
        tmp.mkdir(parents=True, exist_ok=True)
        base = {"speed_scale": chosen.get("speed_scale", mbrl.LoopConfig.speed_scale)}
        first = {**base, "episodes_per_round": mbrl.LoopConfig.episodes_per_round, "collect_max_steps": mbrl.LoopConfig.collect_max_steps}
        eps = {str(e): run_setting({**first, "epsilon": e}, args.models, args.rounds, args.jobs, tmp) for e in EPSILONS}
        best_eps = max(EPSILONS, key=lambda e: eps[str(e)])
        coll = {f"{n}x{cap}": run_setting({**base, "epsilon": best_eps, "episodes_per_round": n, "collect_max_steps": cap},
                                          args.models, args.rounds, args.jobs, tmp) for n, cap in COLLECTION}
        best_n, best_cap = max(COLLECTION, key=lambda c: coll[f"{c[0]}x{c[1]}"])
        chosen.update(epsilon=best_eps, episodes_per_round=best_n, collect_max_steps=best_cap)
        result["loop"] = {"epsilon": eps, "collection": coll, "models": args.models, "loop_seeds": list(TUNING_LOOP_SEEDS),
                          "rounds": args.rounds, "budgets": list(SCORE_BUDGETS),
                          "rule": "coordinate search: epsilon, then (episodes_per_round, collect_max_steps); highest mean return "
                                  "at the last evaluation within each budget, averaged over budgets, seeds and models", "provenance": provenance}
    result["chosen"] = chosen
    result["provenance"] = provenance  # the last invocation's; each step keeps its own
    write_json(path, result)
    log.info("chosen: %s -> %s", chosen, path)
    return 0


if __name__ == "__main__":
    kernels.pin_process()
    sys.exit(main())
