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

Ensembles (``--members K``): K members of one architecture, each trained on a bootstrap resample of the
windows (its own initialisation and batches), warm-started member by member; planned with trajectory
sampling over the members (``EnsembleDynamics``: a plan's cost is the members' mean cost, plus
``--disagreement`` times their spread). Their key in the output is ``<model>_x<K>``.

    python -m nodempc.studies.mbrl                     # NODE, MLP, GRU, seeds 0-2, 8 rounds, two loops at a time
    python -m nodempc.studies.mbrl --models node mlp --members 5 --rounds 3
    python -m nodempc.studies.mbrl --models node mlp --members 1 5 --rounds 0 --initial 500   # random data alone: keys <controller>@500
    make mbrl                                  # all three, then the report

The output file is updated by key: controllers run now replace their entries, others are kept. With
``--rounds 0`` (random data alone, no loop) a controller's key is ``<controller>@<initial transitions>``.
MLflow: one run per (controller, seed), ``mbrl@<controller> seed <s>``, its rounds as steps of its metrics and
as child runs ``round <r>`` (the round's transitions, evaluation and training loss).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import torch

from nodempc.config import CostParams, PlannerParams
from nodempc.data import NEXT_COLUMNS, SCHEMA, STATE_COLUMNS, split_by_episode, to_windows
from nodempc.data.codec import Codec
from nodempc.models import TransitionModel, build_model
from nodempc.models.training import TrainConfig, train_model, window_length
from nodempc.planning import RandomController, make_controller
from nodempc.planning.episodes import Episode, run_episodes, summarize
from nodempc.plants import acrobot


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
    members: int = 1  # > 1: an ensemble of bootstrapped members
    disagreement: float = 0.0  # weight of the members' cost spread in an ensemble's plans

    @property
    def key(self) -> str:
        """The controller's name in ``mbrl.json``: the model, or ``<model>_x<K>`` for an ensemble."""
        return self.model if self.members == 1 else f"{self.model}_x{self.members}"

    @property
    def entry(self) -> str:
        """Its entry in ``mbrl.json``: the key, or ``<key>@<initial transitions>`` for random data alone (no rounds)."""
        return f"{self.key}@{self.initial_transitions}" if self.rounds == 0 else self.key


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


def fit(previous: TransitionModel | None, table: pa.Table, arch: dict[str, Any], cfg: LoopConfig, iterations: int, seed: int,
        bootstrap: bool = False) -> tuple[TransitionModel, float]:
    """Train on every transition so far, warm-started from ``previous`` (its network; the codec refitted).

    ``bootstrap``: train on a resample, with replacement, of the training windows (an ensemble member).
    Returns the model and its best validation loss.
    """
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
    train = to_windows(fit_part, length)
    if bootstrap:
        pick = np.random.default_rng(seed).integers(len(train[0]), size=len(train[0]))
        train = tuple(x[pick] for x in train)
    train_cfg = TrainConfig(iterations=iterations, batch_size=cfg.batch_size, lr=cfg.lr, eval_every=max(1, iterations // 10))
    res = train_model(cfg.model, model, train, to_windows(val_part, length), train_cfg,
                      torch.Generator().manual_seed(seed), torch.device("cpu"), progress=False)
    return res.model.eval(), float(res.best_val_loss)


def fit_members(previous: list[TransitionModel] | None, table: pa.Table, arch: dict[str, Any], cfg: LoopConfig, iterations: int,
                seed: int) -> tuple[list[TransitionModel], float]:
    """The round's model(s): one, or ``cfg.members`` bootstrapped members (member k warm-starts from member k);
    returns them and their mean best validation loss."""
    if cfg.members == 1:
        model, loss = fit(previous[0] if previous else None, table, arch, cfg, iterations, seed)
        return [model], loss
    out = [fit(previous[k] if previous else None, table, arch, cfg, iterations, seed * 1000 + k, bootstrap=True) for k in range(cfg.members)]
    return [m for m, _ in out], float(np.mean([loss for _, loss in out]))


def run_loop(cfg: LoopConfig, arch: dict[str, Any], planner: PlannerParams, cost: CostParams,
             on_round: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run the loop; returns {"rounds": [{"round", "transitions", "success_rate", "mean_return", "mean_steps",
    "val_loss", "seconds", "episode_steps" (each evaluation episode's, in seed order)}], "transitions_to_95", "config"}."""
    n_init = math.ceil(cfg.initial_transitions / cfg.initial_episode_length)
    collect_seeds = iter(range(cfg.collect_seed, cfg.collect_seed + 10**6))
    data = run_episodes(RandomController(cfg.seed), [next(collect_seeds) for _ in range(n_init)], cfg.initial_episode_length)
    eval_seeds = list(range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes))
    models: list[TransitionModel] | None = None
    rounds = []

    def controller(seed: int) -> Any:
        plan = models[0] if cfg.members == 1 else models
        return make_controller(cfg.model, planner, cost, plan, seed=seed, disagreement=cfg.disagreement)

    for r in range(cfg.rounds + 1):
        tic = time.perf_counter()
        iterations = cfg.iterations_first if r == 0 else cfg.iterations_per_round
        models, val_loss = fit_members(models, episodes_table(data), arch, cfg, iterations, cfg.seed + r)
        episodes = run_episodes(controller(cfg.eval_seed), eval_seeds, cfg.eval_max_steps)
        ev = summarize(episodes)
        rounds.append({"round": r, "transitions": int(sum(e.steps for e in data)), "success_rate": ev["success_rate"],
                       "mean_return": ev["mean_return"], "mean_steps": ev["mean_steps"], "val_loss": val_loss,
                       "seconds": time.perf_counter() - tic, "episode_steps": [int(e.steps) for e in episodes]})
        if on_round:
            on_round(rounds[-1])
        if r == cfg.rounds:
            break
        explore = EpsilonGreedy(controller(cfg.collect_seed + r), cfg.epsilon, cfg.seed)
        data += run_episodes(explore, [next(collect_seeds) for _ in range(cfg.episodes_per_round)], cfg.collect_max_steps)
    first = next((x["transitions"] for x in rounds if x["success_rate"] >= 0.95), None)
    return {"rounds": rounds, "transitions_to_95": first, "config": asdict(cfg)}


def _job(job: tuple[LoopConfig, dict[str, Any], int]) -> dict[str, Any]:
    """One (controller, seed) loop in its own MLflow run, rounds as child runs."""
    from nodempc import tracking
    from nodempc.config import load_params

    cfg, arch, threads = job
    torch.set_num_threads(threads)
    params = load_params()
    tags = {"nodempc.model": cfg.model, "nodempc.controller": cfg.key, "nodempc.seed": str(cfg.seed)}
    with tracking.stage_run("mbrl", params.model_dump(), run_name=f"mbrl@{cfg.key} seed {cfg.seed}", tags=tags) as run:
        run.log_params({f"loop.{k}": v for k, v in asdict(cfg).items()})

        def log(r: dict[str, Any]) -> None:
            metrics = {f"mbrl/{k}": v for k, v in r.items() if k not in ("round", "episode_steps")}
            run.log_metrics(metrics, step=r["round"])
            run.flush()
            with run.child(f"round {r['round']}", {"nodempc.round": str(r["round"])}) as child:
                child.log_params({"transitions": r["transitions"]})
                child.log_metrics(metrics)
            print(f"{cfg.key} seed {cfg.seed} round {r['round']}: {r['transitions']} transitions, success {r['success_rate']:.0%}, "
                  f"return {r['mean_return']:.1f}, {r['seconds']:.0f} s", flush=True)

        return run_loop(cfg, arch, params.mpc.planner, params.mpc.cost, log)


def summarize_seeds(per_seed: list[dict[str, Any]]) -> dict[str, Any]:
    """The contract's entry of one controller: rounds averaged over seeds (round by round), transitions_to_95."""
    keys = ("transitions", "success_rate", "mean_return", "mean_steps")
    rounds = [{k: float(np.mean([x[k] for x in rs])) for k in keys} for rs in zip(*(s["rounds"] for s in per_seed), strict=True)]
    return {"rounds": rounds, "transitions_to_95": next((x["transitions"] for x in rounds if x["success_rate"] >= 0.95), None),
            "per_seed": per_seed}


def main(argv: Sequence[str] | None = None) -> None:
    from nodempc.config import load_params

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", nargs="+", default=["node", "mlp", "gru"], choices=["node", "mlp", "gru"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--rounds", type=int, default=LoopConfig.rounds)
    parser.add_argument("--members", type=int, nargs="+", default=[1], help="ensemble sizes to run (1: the single model)")
    parser.add_argument("--disagreement", type=float, default=0.0)
    parser.add_argument("--initial", type=int, nargs="+", default=[LoopConfig.initial_transitions],
                        help="random transitions to start from; several with --rounds 0 measure random data alone")
    parser.add_argument("--jobs", type=int, default=2, help="loops run at once, in processes (threads: mpc.threads / jobs each)")
    parser.add_argument("--out", default="metrics/mbrl.json")
    args = parser.parse_args(argv)
    if args.rounds < 0 or args.jobs < 1 or min(args.members) < 1 or min(args.initial) < 1 or args.disagreement < 0:
        parser.error("--rounds >= 0, --jobs >= 1, --members >= 1, --initial >= 1 and --disagreement >= 0")
    if len(args.initial) > 1 and args.rounds:
        parser.error("several --initial sizes measure random data alone: use --rounds 0")
    params = load_params()
    threads = max(1, params.mpc.threads // args.jobs)
    base = LoopConfig(rounds=args.rounds, eval_seed=params.mpc.seed, eval_episodes=params.mpc.episodes, disagreement=args.disagreement)
    jobs = []
    for name in args.models:
        arch = getattr(params.train, name).model_dump(exclude={"optimizer", "lr"})
        for k in args.members:
            if k > 1 and name == "gru":
                parser.error("ensembles of recurrent models are not supported (--members > 1 with gru)")
            for n0 in args.initial:
                jobs += [(replace(base, model=name, seed=seed, members=k, initial_transitions=n0), arch, threads) for seed in args.seeds]
    if args.jobs > 1 and len(jobs) > 1:
        with multiprocessing.get_context("spawn").Pool(min(args.jobs, len(jobs))) as pool:
            results = pool.map(_job, jobs, chunksize=1)
    else:
        results = [_job(j) for j in jobs]
    out_path = Path(args.out)
    out: dict[str, Any] = json.loads(out_path.read_text()) if out_path.exists() else {}
    groups: dict[str, list[dict[str, Any]]] = {}
    for (cfg, _, _), res in zip(jobs, results, strict=True):
        groups.setdefault(cfg.entry, []).append(res)
    for key, per_seed in groups.items():
        out[key] = summarize_seeds(per_seed)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(dict(sorted(out.items())), indent=1) + "\n")
    print(f"wrote {args.out} ({', '.join(groups)})")


if __name__ == "__main__":
    from nodempc import kernels

    kernels.pin()  # before torch computes anything: the same weights on every x86-64 CPU
    main()
