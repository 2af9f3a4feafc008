"""The model-free peers, run here: Stable-Baselines3 DQN and sb3-contrib QR-DQN on Gymnasium's Acrobot-v1.

Two configurations of each algorithm:

* ``zoo``: the RL Zoo's Acrobot-v1 hyperparameters, tuned by the Zoo for a 100k-step budget (keys ``dqn``, ``qrdqn``);
* ``low``: the same networks with exploration, target updates and replay ratio scaled to a 10k-step budget, chosen by
  ``--tune`` on the tuning episodes (``mpc.tuning_seed``...) with agent seeds the evaluation never uses (keys
  ``dqn_low``, ``qrdqn_low``); ``--tune`` writes ``benchmarks/dqn_tuning.json`` and the runs read their choice there
  (QR-DQN takes DQN's choice unless it was tuned itself: the Zoo gives both the same settings).

Each agent's greedy policy is evaluated at the training-transition checkpoints ``CHECKPOINTS`` on the mpc stage's
evaluation episodes (``env.reset(seed=mpc.seed + i)``, i < mpc.episodes; no training episode uses them: SB3 seeds its
training env once, with the agent's seed), in a separate env: evaluation steps are not training transitions.
Success = reaching the line before Acrobot-v1's 500-step limit.

What the agents know: the env's reward (-1 per step) and termination, nothing else (``knows: reward``); the data they
see: their own episodes from Acrobot-v1's resets (no simulator-set starts).

``benchmarks/dqn.json`` is merged by key (a run replaces only the entries it ran): {key: {"rounds" (mean over agent
seeds per checkpoint), "per_seed", "transitions_to_95", "knows", "data", "protocol", "provenance"}}.

    python benchmarks/dqn.py --tune --algos dqn              # choose the low-budget configuration (~10 min; QR-DQN uses DQN's)
    python benchmarks/dqn.py --configs low --steps 10000     # dqn_low and qrdqn_low, seeds 0-2
    python benchmarks/dqn.py --configs zoo --steps 20000     # the Zoo configurations to 20k (100k: ~8-11 min per seed)
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from nodempc.io import write_json
from nodempc.provenance import record
from nodempc.studies import logs

ZOO = {  # RL Baselines3 Zoo, hyperparams/dqn.yml and qrdqn.yml, Acrobot-v1 (n_timesteps 1e5); QR-DQN adds n_quantiles 25
    "learning_rate": 6.3e-4, "batch_size": 128, "buffer_size": 50_000, "learning_starts": 0, "gamma": 0.99,
    "target_update_interval": 250, "train_freq": 4, "gradient_steps": -1, "exploration_fraction": 0.12,
    "exploration_final_eps": 0.1, "policy_kwargs": {"net_arch": [256, 256]},
}
QUANTILES = 25
ALGOS = ("dqn", "qrdqn")
CHECKPOINTS = (250, 500, 1000, 2000, 5000, 10_000, 20_000, 30_000, 40_000, 50_000, 60_000, 70_000, 80_000, 90_000, 100_000)
LOW_BUDGET = 10_000
# The low-budget grid: the Zoo's settings over a 10k-step run (its exploration then lasts 1.2k steps), and variants
# that explore longer, update the target more often and replay each transition twice as often.
GRID = {
    "zoo-scaled": {},
    "explore-0.3-target-100": {"exploration_fraction": 0.3, "target_update_interval": 100},
    "explore-0.3-target-100-replay-2": {"exploration_fraction": 0.3, "target_update_interval": 100, "train_freq": 1, "gradient_steps": 2},
    "explore-0.1-target-100-replay-2": {"exploration_fraction": 0.1, "target_update_interval": 100, "train_freq": 1, "gradient_steps": 2},
}
TUNING_AGENT_SEEDS = (100, 101)  # never an evaluation agent seed
TUNING_FILE = Path("benchmarks/dqn_tuning.json")


def hyperparameters(algo: str, config: dict[str, Any]) -> dict[str, Any]:
    """The Zoo's settings with ``config``'s overrides (QR-DQN: its 25 quantiles)."""
    hp = {**ZOO, **config}
    if algo == "qrdqn":
        hp["policy_kwargs"] = {**hp["policy_kwargs"], "n_quantiles": QUANTILES}
    return hp


def evaluate(model: Any, seeds: list[int]) -> dict[str, Any]:
    """The greedy policy on Acrobot-v1 from each seed's reset: success rate, mean return, mean steps, each episode's steps."""
    import gymnasium as gym

    returns, steps, success = [], [], []
    env = gym.make("Acrobot-v1")
    try:
        for s in seeds:
            obs, _ = env.reset(seed=s)
            ret, n, done = 0.0, 0, False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, reward, terminated, truncated, _ = env.step(int(action))
                ret, n, done = ret + float(reward), n + 1, terminated or truncated
            returns.append(ret)
            steps.append(n)
            success.append(bool(terminated))
    finally:
        env.close()
    return {"success_rate": float(np.mean(success)), "mean_return": float(np.mean(returns)), "mean_steps": float(np.mean(steps)),
            "episode_steps": steps}


def train_one(job: tuple[str, dict[str, Any], int, int, list[int]]) -> dict[str, Any]:
    """One agent seed: train to ``steps`` training transitions, evaluating at each checkpoint; returns its rounds and wall time."""
    import torch
    from sb3_contrib import QRDQN
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    algo, hp, seed, steps, eval_seeds = job
    torch.set_num_threads(1)
    rounds: list[dict[str, Any]] = []
    marks = [c for c in CHECKPOINTS if c <= steps]

    class Checkpoints(BaseCallback):
        def _on_step(self) -> bool:
            if marks and self.num_timesteps >= marks[0]:
                rounds.append({"transitions": marks.pop(0), **evaluate(self.model, eval_seeds)})
            return True

    tic = time.perf_counter()
    cls = {"dqn": DQN, "qrdqn": QRDQN}[algo]
    model = cls("MlpPolicy", "Acrobot-v1", seed=seed, verbose=0, device="cpu", **copy.deepcopy(hp))  # SB3 fills policy_kwargs in place
    model.learn(total_timesteps=steps, callback=Checkpoints())
    return {"seed": seed, "rounds": rounds, "seconds": time.perf_counter() - tic}


def transitions_to(rounds: list[dict[str, Any]], success: float = 0.95) -> int | None:
    """The first checkpoint whose success rate reaches ``success`` (None if none does)."""
    return next((r["transitions"] for r in rounds if r["success_rate"] >= success), None)


def mean_rounds(per_seed: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The checkpoints' success, return and steps averaged over agent seeds."""
    keys = ("success_rate", "mean_return", "mean_steps")
    return [{"transitions": rs[0]["transitions"], **{k: float(np.mean([r[k] for r in rs])) for k in keys}}
            for rs in zip(*(s["rounds"] for s in per_seed), strict=True)]


def run_all(jobs: list[tuple[str, dict[str, Any], int, int, list[int]]], workers: int) -> list[dict[str, Any]]:
    """Every agent seed, in ``workers`` processes with the train stage's pinned kernels (``nodempc.parallel``)."""
    from nodempc import parallel

    return parallel.map(train_one, jobs, workers, pin=True, desc=f"train {len(jobs)} agents")


def tune(algos: list[str], steps: int, tuning_seeds: list[int], workers: int) -> dict[str, Any]:
    """Every grid configuration of each algorithm, agent seeds ``TUNING_AGENT_SEEDS``, on the tuning episodes.

    Rule: the highest mean return averaged over the checkpoints up to ``steps`` (the area under the learning curve,
    so that learning early counts), then over agent seeds; the configuration chosen is the one the runs use."""
    jobs = [(a, hyperparameters(a, GRID[g]), s, steps, tuning_seeds) for a in algos for g in GRID for s in TUNING_AGENT_SEEDS]
    results = iter(run_all(jobs, workers))
    out: dict[str, Any] = {}
    for a in algos:
        scores = {}
        for g in GRID:
            per_seed = [next(results) for _ in TUNING_AGENT_SEEDS]
            scores[g] = {"area_mean_return": float(np.mean([np.mean([r["mean_return"] for r in s["rounds"]]) for s in per_seed])),
                         "final_success_rate": float(np.mean([s["rounds"][-1]["success_rate"] for s in per_seed])),
                         "rounds": mean_rounds(per_seed), "seconds": [s["seconds"] for s in per_seed]}
        chosen = max(scores, key=lambda g: scores[g]["area_mean_return"])
        out[a] = {"chosen": chosen, "overrides": GRID[chosen], "grid": scores}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    parser.add_argument("--configs", nargs="+", default=["low", "zoo"], choices=["low", "zoo"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=None, help="training transitions (default: 10k for low, 100k for zoo)")
    parser.add_argument("--tune", action="store_true", help="choose the low-budget configurations -> benchmarks/dqn_tuning.json")
    parser.add_argument("--out", default="benchmarks/dqn.json")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    if set(args.seeds) & set(TUNING_AGENT_SEEDS):
        parser.error(f"agent seeds {TUNING_AGENT_SEEDS} are the tuning ones")
    log = logs("dqn")
    from nodempc.config import load_params

    p = load_params().mpc
    eval_seeds = list(range(p.seed, p.seed + p.episodes))
    tuning_seeds = list(range(p.tuning_seed, p.tuning_seed + p.tuning_episodes))
    if set(eval_seeds) & set(tuning_seeds):
        raise SystemExit("mpc.seed and mpc.tuning_seed overlap: the tuning episodes must not be evaluation ones")
    if args.tune:
        steps = args.steps or LOW_BUDGET
        provenance = record("benchmarks/dqn.py", {"steps": steps, "agent_seeds": list(TUNING_AGENT_SEEDS), "grid": GRID,
                                                  "tuning_episodes": [tuning_seeds[0], tuning_seeds[-1]], "zoo": ZOO})  # the code as it starts
        result = tune(args.algos, steps, tuning_seeds, args.workers)
        result["provenance"] = provenance
        write_json(TUNING_FILE, result)
        for a in args.algos:
            log.info("%s %s -> %s", a, {g: round(v["area_mean_return"], 1) for g, v in result[a]["grid"].items()}, result[a]["chosen"])
        return
    out_path = Path(args.out)
    out: dict[str, Any] = json.loads(out_path.read_text()) if out_path.exists() else {}
    for config in args.configs:
        steps = args.steps or (LOW_BUDGET if config == "low" else 100_000)
        for algo in args.algos:
            if config == "low":
                tuned = json.loads(TUNING_FILE.read_text()) if TUNING_FILE.is_file() else {}
                source = algo if algo in tuned else "dqn"  # QR-DQN shares the Zoo's DQN settings; by default it shares DQN's choice too
                if source not in tuned:
                    raise SystemExit(f"no low-budget choice in {TUNING_FILE}: run python benchmarks/dqn.py --tune first")
                overrides, key, chosen = tuned[source]["overrides"], f"{algo}_low", f"{tuned[source]['chosen']} (tuned for {source})"
            else:
                overrides, key, chosen = {}, algo, "zoo"
            hp = hyperparameters(algo, overrides)
            protocol = {"eval_seeds": [eval_seeds[0], eval_seeds[-1]], "hyperparameters": hp, "steps": steps, "config": chosen}
            provenance = record("benchmarks/dqn.py", {"algo": algo, "seeds": args.seeds, **protocol})  # the code as it starts
            per_seed = run_all([(algo, hp, s, steps, eval_seeds) for s in args.seeds], args.workers)
            rounds = mean_rounds(per_seed)
            out[key] = {"rounds": rounds, "transitions_to_95": transitions_to(rounds), "per_seed": per_seed, "knows": "reward",
                        "data": "its own episodes from Acrobot-v1's resets", "protocol": protocol,
                        "provenance": provenance}
            write_json(out_path, dict(sorted(out.items())))  # after each configuration: a stopped run keeps what finished
            walls = ", ".join(f"seed {s['seed']}: {s['seconds']:.0f} s" for s in per_seed)
            log.info("%s: %s (%s)", key, "; ".join(f"{r['transitions']}: {r['success_rate']:.0%} {r['mean_return']:.1f}" for r in rounds), walls)
    log.info("wrote %s", args.out)


if __name__ == "__main__":
    main()
