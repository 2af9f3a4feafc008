"""The planner table: costs by what they know x samplers x horizons, chosen on the tuning episodes, measured on 100 evaluation episodes.

Run after `dvc repro` (it reads data/models and stage value's data/value):

    .venv/bin/python benchmarks/planners.py [--tune] [--eval] [--episodes 100] [--model-seeds 3]

``--tune`` (on ``mpc.tuning_seed`` ..., ``mpc.tuning_episodes`` episodes, model seed 0 of each architecture): every
controller (the oracle and each learned model) with every cost of ``COSTS`` (``hybrid``: knows physics; ``value``: knows
only the reward), sampler of ``SAMPLERS`` (CEM and iCEM at about the same sequences per plan) and horizon of ``HORIZONS``.
Each setting also plans one tuning episode alone on one thread for ``LATENCY_STEPS`` steps: its milliseconds per action.

The rule, per (controller, cost): the highest success, then the fewest mean steps (``best``); and the same among the
settings within ``FAST_MS`` ms per action (``fast``).

``--eval``: each chosen setting on ``--episodes`` evaluation episodes (``mpc.seed`` ...) with the first ``--model-seeds``
model seeds; success and mean steps with their intervals (each episode averaged over the model seeds first), the
milliseconds per action measured again (one evaluation episode alone, one thread, EVAL_LATENCY_STEPS steps), and the
steps on the episodes benchmarks/dqn.json measured DQN and QR-DQN on, compared at seed level (Welch over the seeds of
each side, ``stats.between``, Holm over the table). Writes benchmarks/planners.json and planners.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nodempc import stats
from nodempc.config import CostParams, PlannerParams, load_params
from nodempc.io import write_json
from nodempc.models.training import load_trained
from nodempc.models.value import VALUE_FILE, ValueFunction
from nodempc.planning import make_controller
from nodempc.planning.episodes import run_episodes, summarize_seeds
from nodempc.planning.knowledge import knows
from nodempc.provenance import record
from nodempc.studies import logs

log = logging.getLogger("nodempc.planners")

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "planners.json"
CONTROLLERS = ("oracle", "node", "mlp", "gru")
COSTS = ("hybrid", "value")
SAMPLERS: dict[str, dict[str, Any]] = {  # 150 and 161 sequences per plan
    "cem": {"method": "cem", "samples": 50, "iterations": 3},
    "icem": {"method": "icem", "samples": 80, "iterations": 3, "population_decay": 1.6, "keep_elites": 0.3, "stick": 0.3},
}
HORIZONS = (5, 10, 15, 25, 40)
FAST_MS = 20.0
LATENCY_STEPS = 20
EVAL_LATENCY_STEPS = 60  # the evaluation measures each chosen setting again, longer (the tuning's runs share the machine)
PEERS = ("dqn_low", "qrdqn_low")


def planner(sampler: str, horizon: int) -> PlannerParams:
    return PlannerParams(**{**SAMPLERS[sampler], "horizon": horizon})


def one_episode_ms(name: str, plan: PlannerParams, cost: CostParams, model: Any, value: ValueFunction, seed: int,
                   steps: int = LATENCY_STEPS) -> float:
    """Median milliseconds per action of one episode planned alone on one thread, over its first ``steps`` steps."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        ep = run_episodes(make_controller(name, plan, cost, model, seed=seed, value=value), [seed], steps)[0]
    finally:
        torch.set_num_threads(threads)
    return 1000 * statistics.median(ep.seconds_per_action)


def tune(params: Any, models: dict[str, list[Any]], value: ValueFunction, controllers: tuple[str, ...] = CONTROLLERS,
         horizons: tuple[int, ...] = HORIZONS) -> list[dict[str, Any]]:
    m = params.mpc
    seeds = list(range(m.tuning_seed, m.tuning_seed + m.tuning_episodes))
    rows = []
    for name in controllers:
        model = models[name][0] if name in models else None
        for kind in COSTS:
            cost = CostParams(kind=kind)
            for sampler in SAMPLERS:
                for h in horizons:
                    plan = planner(sampler, h)
                    tic = time.perf_counter()
                    eps = run_episodes(make_controller(name, plan, cost, model, seed=m.tuning_seed, value=value), seeds, m.max_steps)
                    row = {"controller": name, "cost": kind, "knows": knows(name, kind), "sampler": sampler, "horizon": h,
                           "success_rate": float(np.mean([e.terminated for e in eps])), "mean_steps": float(np.mean([e.steps for e in eps])),
                           "seconds": time.perf_counter() - tic, "ms_per_action": one_episode_ms(name, plan, cost, model, value, m.tuning_seed)}
                    rows.append(row)
                    log.info(f"{name}@{kind} {sampler} H{h}: {row['success_rate']:.0%} in {row['mean_steps']:.1f} steps, "
                             f"{row['ms_per_action']:.1f} ms/action")
    return rows


def choose(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The module docstring's rule: per controller@cost, ``best`` and ``fast`` (within FAST_MS)."""
    out: dict[str, dict[str, Any]] = {}
    for name in CONTROLLERS:
        for kind in COSTS:
            mine = [r for r in rows if r["controller"] == name and r["cost"] == kind]
            if not mine:
                continue
            key = lambda r: (-r["success_rate"], r["mean_steps"])  # noqa: E731
            fast = [r for r in mine if r["ms_per_action"] <= FAST_MS]
            out[f"{name}@{kind}"] = {"best": min(mine, key=key), "fast": min(fast, key=key) if fast else None}
    return out


def peer_steps(dqn: dict[str, Any], peer: str) -> tuple[list[int], np.ndarray] | None:
    """(episode seeds, (seeds, episodes) steps) of a model-free agent at its last evaluation."""
    entry = dqn.get(peer)
    if not entry:
        return None
    lo, hi = entry["protocol"]["eval_seeds"]
    rows = [s["rounds"][-1]["episode_steps"] for s in entry["per_seed"]]
    return list(range(lo, hi + 1)), np.array(rows, dtype=np.float64)


def evaluate(params: Any, models: dict[str, list[Any]], value: ValueFunction, chosen: dict[str, dict[str, Any]], episodes: int,
             model_seeds: int, dqn: dict[str, Any], choices: tuple[str, ...] = ("best", "fast")) -> dict[str, Any]:
    m = params.mpc
    seeds = list(range(m.seed, m.seed + episodes))
    table: dict[str, Any] = {}
    family = []
    for key, picks in chosen.items():
        name, kind = key.split("@")
        for which in choices:
            pick = picks[which]
            if pick is None or (which == "fast" and pick == picks["best"] and "best" in choices):
                continue
            plan = planner(pick["sampler"], pick["horizon"])
            nets = models[name][:model_seeds] if name in models else [None]
            tic = time.perf_counter()
            by_seed = [run_episodes(make_controller(name, plan, CostParams(kind=kind), net, seed=m.seed, value=value), seeds, m.max_steps)
                       for net in nets]
            s = summarize_seeds(by_seed, list(range(len(nets))))
            entry = {"controller": name, "cost": kind, "knows": knows(name, kind), "choice": which, "sampler": pick["sampler"],
                     "horizon": pick["horizon"], "planner": plan.model_dump(), "tuning_ms_per_action": pick["ms_per_action"],
                     "ms_per_action": one_episode_ms(name, plan, CostParams(kind=kind), nets[0], value, m.seed, EVAL_LATENCY_STEPS),
                     "seconds": time.perf_counter() - tic, **{k: s[k] for k in s if k != "per_seed"}, "vs": {}}
            steps = np.array([[e.steps for e in eps] for eps in by_seed], dtype=np.float64)
            for peer in PEERS:
                got = peer_steps(dqn, peer)
                if got is None:
                    continue
                peer_seeds, theirs = got
                cols = [seeds.index(x) for x in peer_seeds if x in seeds]
                if len(cols) != len(peer_seeds):
                    continue
                margin = params.stats.equivalence_margin * float(theirs.mean())
                if len(nets) == 1 and name == "oracle":  # no model seeds: the planner's episodes are fixed, the test is over the agent's seeds
                    # (-theirs) - (-ours) = ours - theirs per agent seed, paired by episode: fewer steps for the planner reads "better"
                    c = stats.vs_reference(-theirs, -steps[0, cols], margin, resamples=params.stats.bootstrap, seed=len(family))
                else:
                    c = stats.between(steps[:, cols], theirs, margin, resamples=params.stats.bootstrap, seed=len(family))
                entry["vs"][peer] = c
                family.append(c)
            table[f"{key}:{which}"] = entry
            log.info(f"{key} ({which}: {pick['sampler']} H{pick['horizon']}): {s['success_rate']:.0%}, {s['mean_steps']:.1f} steps")
    return table  # undecided: main() applies Holm once, over the merged table


def _ci(d: dict[str, Any], k: str, fmt: str) -> str:
    lo, hi = d.get(f"{k}_ci95") or (None, None)
    return f"{d[k]:{fmt}}" + (f" [{lo:{fmt}}, {hi:{fmt}}]" if lo is not None else "")


def markdown(result: dict[str, Any]) -> str:
    out = ["# Planners: what each cost knows, two samplers, the horizon", "",
           f"Made by `python benchmarks/planners.py` at commit `{result['provenance']['commit'][:7]}`"
           f"{' (uncommitted changes)' if result['provenance']['dirty'] else ''}; the rule is in its docstring.", "",
           "## Tuning episodes (model seed 0)", "",
           "| controller | cost (knows) | sampler | H | success | mean steps | ms/action (1 episode, 1 thread) |", "|---|---|---|---|---|---|---|"]
    for r in result.get("tuning", []):
        out.append(f"| {r['controller']} | `{r['cost']}` ({r['knows']}) | {r['sampler']} | {r['horizon']} | {r['success_rate']:.0%} "
                   f"| {r['mean_steps']:.1f} | {r['ms_per_action']:.1f} |")
    ev = result.get("evaluation", {})
    if ev:
        any_entry = next(iter(ev.values()))
        out += ["", f"## Evaluation: {any_entry['episodes']} episodes", "",
                "The model-free agents (`benchmarks/dqn.json`, knows: reward; their own episodes from resets) were measured on the"
                " first 20 of these episodes only: the difference (planner minus agent) is on those, Welch over the seeds of each side"
                " (the oracle, without model seeds: a t test over the agent's seeds, paired by episode), Holm over the table.", "",
                "| controller | cost (knows) | choice | sampler, H | model seeds | success | mean steps | ms/action | vs dqn_low (steps) "
                "| vs qrdqn_low (steps) |", "|---|---|---|---|---|---|---|---|---|---|"]
        for e in ev.values():
            vs = []
            for peer in PEERS:
                c = e["vs"].get(peer)
                if c is None:
                    vs.append("")
                    continue
                sl = c["seed_level"]
                ci = f" [{sl['ci95'][0]:+.1f}, {sl['ci95'][1]:+.1f}]" if sl["ci95"] else ""
                vs.append(f"{sl['mean_diff']:+.1f}{ci}: {c['verdict']}")
            out.append(f"| {e['controller']} | `{e['cost']}` ({e['knows']}) | {e['choice']} | {e['sampler']}, {e['horizon']} | {e['model_seeds']} "
                       f"| {_ci(e, 'success_rate', '.0%')} | {_ci(e, 'mean_steps', '.1f')} | {e['ms_per_action']:.1f} | {vs[0]} | {vs[1]} |")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", default=str(ROOT / "params.yaml"))
    ap.add_argument("--models", default=str(ROOT / "data" / "models"))
    ap.add_argument("--value", default=str(ROOT / "data" / "value" / VALUE_FILE))
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--tune", action="store_true")
    ap.add_argument("--eval", action="store_true")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--model-seeds", type=int, default=3)
    ap.add_argument("--controllers", nargs="+", default=list(CONTROLLERS), choices=CONTROLLERS)
    ap.add_argument("--costs", nargs="+", default=list(COSTS), choices=COSTS, help="the costs --eval measures")
    ap.add_argument("--choices", nargs="+", default=["best", "fast"], choices=["best", "fast"], help="the picks --eval measures")
    ap.add_argument("--horizons", type=int, nargs="+", default=list(HORIZONS), help="the tuning's horizons [steps]")
    args = ap.parse_args(argv)
    logs("planners")
    params = load_params(args.params)
    torch.set_num_threads(params.mpc.threads)
    learned = [c for c in args.controllers if c != "oracle"]
    models, _ = load_trained(args.models, learned, "cpu")
    value = ValueFunction.load(args.value)
    out = Path(args.out)
    result = json.loads(out.read_text()) if out.exists() else {}
    result.pop("tuned_with", None)  # older files: the tuning rows themselves say which horizons each controller ran
    prov = record("benchmarks/planners.py", {"episodes": args.episodes, "model_seeds": args.model_seeds, "controllers": args.controllers})
    if args.tune:  # one controller at a time, the file written after each
        for name in args.controllers:
            old = [r for r in result.get("tuning", []) if r["controller"] != name]
            result["tuning"] = old + tune(params, models, value, (name,), tuple(args.horizons))
            result["chosen"] = choose(result["tuning"])
            result["provenance"] = prov
            write_json(out, result)
    if args.eval:
        if "chosen" not in result:
            sys.exit("planners: no tuning in the file; run with --tune first")
        dqn = json.loads((ROOT / "benchmarks" / "dqn.json").read_text())
        mine = {k: v for k, v in result["chosen"].items() if k.split("@")[0] in args.controllers and k.split("@")[1] in args.costs}
        kept = {k: v for k, v in result.get("evaluation", {}).items()
                if v["controller"] not in args.controllers or v["cost"] not in args.costs or v["choice"] not in args.choices}
        result["evaluation"] = {**kept, **evaluate(params, models, value, mine, args.episodes, args.model_seeds, dqn, tuple(args.choices))}
        stats.decide([c for e in result["evaluation"].values() for c in e["vs"].values()], params.stats.alpha)  # Holm over the table
    result["provenance"] = prov
    write_json(out, result)
    out.with_suffix(".md").write_text(markdown(result))
    log.info("wrote %s and %s", out, out.with_suffix(".md"))


if __name__ == "__main__":
    main()
