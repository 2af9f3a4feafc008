"""The model-based RL loop: only what an agent on Acrobot-v1 gets, rounds of train, act, add the data, evaluate.

Start from ``initial_transitions`` random-action transitions in episodes from Gymnasium's reset (the agent
ends each after ``initial_episode_length`` steps). Each round:

1. train the model on every transition so far, warm-started from the last round's weights (the codec's
   normalisation statistics are refitted to the data, the network continues from where it was);
2. evaluate it: MPC on ``eval_episodes`` Acrobot-v1 episodes from the mpc stage's episode seeds, which never
   collect data (the same seeds as ``benchmarks/dqn.py``);
3. run ``episodes_per_round`` MPC episodes from fresh reset seeds (collection seeds, apart from the evaluation
   ones) with epsilon-random exploration, each ended at ``collect_max_steps``, and add every transition.

Exploration: epsilon-random actions (``epsilon``) on top of CEM's own sampling noise. The planner already
tries many sequences; the epsilon actions put into the data the torques the plan would not choose, near
the states the plan visits, which is where a model trained on its own plans is blind.

    python -m nodempc.mbrl --models node --seeds 0 --rounds 8 --out metrics/mbrl.json
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import torch

from nodempc import acrobot
from nodempc.config import CostParams, PlannerParams
from nodempc.control import Episode, run_episodes, summarize
from nodempc.data import NEXT_COLUMNS, SCHEMA, STATE_COLUMNS, split_by_episode, to_windows
from nodempc.features import Codec
from nodempc.models import TransitionModel, build_model
from nodempc.planning import RandomController, make_controller
from nodempc.training import TrainConfig, train_model, window_length


@dataclass(frozen=True)
class LoopConfig:
    model: str = "node"
    seed: int = 0
    initial_transitions: int = 100
    initial_episode_length: int = 25
    rounds: int = 8
    episodes_per_round: int = 2
    collect_max_steps: int = 200
    epsilon: float = 0.1
    iterations_first: int = 2000
    iterations_per_round: int = 1000
    batch_size: int = 256
    lr: float = 3e-3
    eval_episodes: int = 20
    eval_seed: int = 1000
    eval_max_steps: int = acrobot.MAX_EPISODE_STEPS
    collect_seed: int = 20_000


class EpsilonGreedy:
    """A controller whose action is replaced, with probability ``epsilon``, by a uniform one (per-episode generators)."""

    def __init__(self, inner: Any, epsilon: float, seed: int) -> None:
        self.inner, self.epsilon, self.seed = inner, epsilon, seed

    def reset(self, seeds: Sequence[int]) -> None:
        self.inner.reset(seeds)
        self.rngs = [np.random.default_rng([self.seed, int(s)]) for s in seeds]

    def observe(self, states: np.ndarray, actions: np.ndarray, idx: Sequence[int] | None = None) -> None:
        self.inner.observe(states, actions, idx)

    def act(self, states: np.ndarray, idx: Sequence[int] | None = None) -> np.ndarray:
        actions = np.array(self.inner.act(states, idx))
        for k, i in enumerate(range(len(states)) if idx is None else idx):
            if self.rngs[i].random() < self.epsilon:
                actions[k] = self.rngs[i].integers(acrobot.N_ACTIONS)
        return actions


def episodes_table(episodes: Sequence[Episode]) -> pa.Table:
    """The transitions of Acrobot-v1 episodes in the pipeline's Parquet layout (one episode id each, start ``reset``)."""
    cols: dict[str, list] = {f.name: [] for f in SCHEMA}
    for k, e in enumerate(episodes):
        n = e.steps
        cols["episode"] += [k] * n
        cols["t"] += list(range(n))
        cols["start"] += ["reset"] * n
        for i, c in enumerate(STATE_COLUMNS):
            cols[c] += e.states[:-1, i].tolist()
        for i, c in enumerate(NEXT_COLUMNS):
            cols[c] += e.states[1:, i].tolist()
        cols["action"] += e.actions.tolist()
        cols["dt"] += [e.dt] * n
    return pa.table({k: pa.array(v, type=SCHEMA.field(k).type) for k, v in cols.items()}, schema=SCHEMA)


def fit(previous: TransitionModel | None, table: pa.Table, arch: dict[str, Any], cfg: LoopConfig, iterations: int, seed: int) -> TransitionModel:
    """Train on every transition so far, warm-started from ``previous`` (its network; the codec refitted)."""
    torch.manual_seed(seed)
    n_episodes = len(set(table["episode"].to_pylist()))
    fit_part, val_part = split_by_episode(table, max(0.2, 1.0 / n_episodes), seed)  # at least one validation episode
    one = to_windows(fit_part, 1)
    codec = Codec()
    codec.fit(one[0][:, 0], one[0][:, 1])
    model = build_model(cfg.model, codec, **arch)
    if previous is not None:
        state = {k: v for k, v in previous.state_dict().items() if not k.startswith("codec.") and ".codec." not in k}
        model.load_state_dict(state, strict=False)
    length = window_length(cfg.model, 1, arch.get("window", 1))
    train_cfg = TrainConfig(iterations=iterations, batch_size=cfg.batch_size, lr=cfg.lr, eval_every=max(1, iterations // 10))
    res = train_model(cfg.model, model, to_windows(fit_part, length), to_windows(val_part, length), train_cfg,
                      torch.Generator().manual_seed(seed), torch.device("cpu"), progress=False)
    return res.model.eval()


def run_loop(cfg: LoopConfig, arch: dict[str, Any], planner: PlannerParams, cost: CostParams,
             on_round: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run the loop; returns {"rounds": [{"round", "transitions", "success_rate", "mean_return", "mean_steps"}], "transitions_to_95"}."""
    n_init = math.ceil(cfg.initial_transitions / cfg.initial_episode_length)
    collect_seeds = iter(range(cfg.collect_seed, cfg.collect_seed + 10**6))
    data = run_episodes(RandomController(cfg.seed), [next(collect_seeds) for _ in range(n_init)], cfg.initial_episode_length)
    eval_seeds = list(range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes))
    model, rounds = None, []
    for r in range(cfg.rounds + 1):
        model = fit(model, episodes_table(data), arch, cfg, cfg.iterations_first if r == 0 else cfg.iterations_per_round, cfg.seed + r)
        ev = summarize(run_episodes(make_controller(cfg.model, planner, cost, model, seed=cfg.eval_seed), eval_seeds, cfg.eval_max_steps))
        rounds.append({"round": r, "transitions": int(sum(e.steps for e in data)), "success_rate": ev["success_rate"],
                       "mean_return": ev["mean_return"], "mean_steps": ev["mean_steps"]})
        if on_round:
            on_round(rounds[-1])
        if r == cfg.rounds:
            break
        explore = EpsilonGreedy(make_controller(cfg.model, planner, cost, model, seed=cfg.collect_seed + r), cfg.epsilon, cfg.seed)
        data += run_episodes(explore, [next(collect_seeds) for _ in range(cfg.episodes_per_round)], cfg.collect_max_steps)
    first = next((x["transitions"] for x in rounds if x["success_rate"] >= 0.95), None)
    return {"rounds": rounds, "transitions_to_95": first, "config": asdict(cfg)}


def main(argv: Sequence[str] | None = None) -> None:
    from nodempc import tracking
    from nodempc.config import load_params

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", nargs="+", default=["node", "mlp", "gru"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--rounds", type=int, default=LoopConfig.rounds)
    parser.add_argument("--out", default="metrics/mbrl.json")
    args = parser.parse_args(argv)
    params = load_params()
    torch.set_num_threads(params.mpc.threads)
    out: dict[str, Any] = {}
    for name in args.models:
        arch = getattr(params.train, name).model_dump(exclude={"optimizer", "lr"})
        per_seed = []
        for seed in args.seeds:
            cfg = LoopConfig(model=name, seed=seed, rounds=args.rounds, eval_seed=params.mpc.seed, eval_episodes=params.mpc.episodes)
            with tracking.stage_run("mbrl", params.model_dump(), run_name=f"mbrl@{name} seed {seed}", tags={"nodempc.model": name}) as run:
                run.log_params({f"loop.{k}": v for k, v in asdict(cfg).items()})

                def log(r: dict[str, Any], run: Any = run, name: str = name, seed: int = seed) -> None:
                    run.log_metrics({f"mbrl/{k}": v for k, v in r.items() if k != "round"}, step=r["round"])
                    print(f"{name} seed {seed} round {r['round']}: {r['transitions']} transitions, success {r['success_rate']:.0%}, "
                          f"return {r['mean_return']:.1f}", flush=True)

                per_seed.append(run_loop(cfg, arch, params.mpc.planner, params.mpc.cost, log))
        keys = ("transitions", "success_rate", "mean_return", "mean_steps")
        rounds = [{k: float(np.mean([x[k] for x in rs])) for k in keys} for rs in zip(*(s["rounds"] for s in per_seed), strict=True)]
        out[name] = {"rounds": rounds, "transitions_to_95": next((x["transitions"] for x in rounds if x["success_rate"] >= 0.95), None),
                     "per_seed": per_seed}
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
