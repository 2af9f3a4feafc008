"""The model-free peer, run here: Stable-Baselines3 DQN with the RL Zoo's Acrobot-v1 hyperparameters.

Trains DQN on Gymnasium's Acrobot-v1 and evaluates its greedy policy at env-step checkpoints with the
protocol of the MPC evaluation: ``mpc.episodes`` episodes from ``env.reset(seed=mpc.seed + i)`` (the mpc
stage's episode seeds, which no training episode uses: SB3 seeds its training env with the agent's seed
only once), success = reaching the line before Acrobot-v1's 500-step limit. Writes
``benchmarks/dqn.json`` in the format of ``metrics/mbrl.json``:
{"dqn": {"rounds": [{"transitions", "success_rate", "mean_return", "mean_steps"}], "transitions_to_95": n | null,
"per_seed": [...]}} (the rounds: the mean over agent seeds at each checkpoint).

    python benchmarks/dqn.py                      # 2 agent seeds x 100k steps, one process each (~8 min each on one core)
    python benchmarks/dqn.py --steps 20000 --seeds 0

RL Zoo hyperparameters (``hyperparams/dqn.yml``, Acrobot-v1), as measured in ../shared/notes/FACTS.md.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from pathlib import Path

import numpy as np

ZOO = {  # RL Baselines3 Zoo, dqn.yml, Acrobot-v1 (n_timesteps 1e5)
    "learning_rate": 6.3e-4, "batch_size": 128, "buffer_size": 50_000, "learning_starts": 0, "gamma": 0.99,
    "target_update_interval": 250, "train_freq": 4, "gradient_steps": -1, "exploration_fraction": 0.12,
    "exploration_final_eps": 0.1, "policy_kwargs": {"net_arch": [256, 256]},
}
CHECKPOINTS = (500, 1000, 2000, 5000, 10_000, 20_000, 30_000, 40_000, 50_000, 60_000, 70_000, 80_000, 90_000, 100_000)


def evaluate(model, seeds: list[int]) -> dict[str, float]:  # noqa: ANN001 (an SB3 model)
    """The greedy policy on Acrobot-v1 from each seed's reset: success rate, mean return, mean steps."""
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
    return {"success_rate": float(np.mean(success)), "mean_return": float(np.mean(returns)), "mean_steps": float(np.mean(steps))}


def train_one(args: tuple[int, int, list[int]]) -> dict:
    """One agent seed: train to ``steps``, evaluating at each checkpoint; returns its rounds and wall time."""
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    seed, steps, eval_seeds = args
    torch.set_num_threads(1)
    rounds: list[dict] = []
    marks = [c for c in CHECKPOINTS if c <= steps]

    class Checkpoints(BaseCallback):
        def _on_step(self) -> bool:
            if marks and self.num_timesteps >= marks[0]:
                rounds.append({"transitions": marks.pop(0), **evaluate(self.model, eval_seeds)})
            return True

    tic = time.perf_counter()
    model = DQN("MlpPolicy", "Acrobot-v1", seed=seed, verbose=0, device="cpu", **ZOO)
    model.learn(total_timesteps=steps, callback=Checkpoints())
    return {"seed": seed, "rounds": rounds, "seconds": time.perf_counter() - tic}


def transitions_to(rounds: list[dict], success: float = 0.95) -> int | None:
    """The first checkpoint whose success rate reaches ``success`` (None if none does)."""
    return next((r["transitions"] for r in rounds if r["success_rate"] >= success), None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--out", default="benchmarks/dqn.json")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    from nodempc.config import load_params

    p = load_params().mpc
    eval_seeds = list(range(p.seed, p.seed + p.episodes))
    jobs = [(s, args.steps, eval_seeds) for s in args.seeds]
    if args.workers > 1 and len(jobs) > 1:
        with multiprocessing.get_context("spawn").Pool(min(args.workers, len(jobs))) as pool:
            per_seed = pool.map(train_one, jobs)
    else:
        per_seed = [train_one(j) for j in jobs]
    keys = ("success_rate", "mean_return", "mean_steps")
    rounds = [{"transitions": rs[0]["transitions"], **{k: float(np.mean([r[k] for r in rs])) for k in keys}}
              for rs in zip(*(s["rounds"] for s in per_seed), strict=True)]
    out = {"dqn": {"rounds": rounds, "transitions_to_95": transitions_to(rounds), "per_seed": per_seed,
                   "protocol": {"eval_seeds": [eval_seeds[0], eval_seeds[-1]], "hyperparameters": ZOO, "steps": args.steps}}}
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    for r in rounds:
        print(f"{r['transitions']:>7} transitions: success {r['success_rate']:.0%}, mean return {r['mean_return']:.1f}")
    walls = ", ".join(f"seed {s['seed']}: {s['seconds']:.0f} s" for s in per_seed)
    print(f"wrote {args.out} ({walls})")


if __name__ == "__main__":
    main()
