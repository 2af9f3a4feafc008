"""Swing the Acrobot up with a Neural ODE learned from random actions: the whole nodempc pipeline in one file.

1. collect random-action transitions of the Acrobot (the plant's own equations, as Gymnasium's Acrobot-v1 steps them);
2. split them by episode and train a small Neural ODE transition model (one seed) on the training episodes;
3. swing the real Gymnasium Acrobot-v1 up with sampling MPC (CEM over action sequences), twice on the same episode
   seeds: once planning through the true dynamics (the oracle), once through the learned NODE.

Both controllers plan with the pipeline's default cost (``hybrid``: one per step below the line, plus the tip's
height gap and the gap to the upright mechanical energy, which uses the plant's true masses). They differ only in
the dynamics they predict with: the oracle knows the true equations of motion; the NODE knows of them only that each
angle's rate is its velocity (its mechanical prior), and learns the accelerations from the random transitions.

Run (after ``make venv``)::

    .venv/bin/python examples/swing_up.py                     # defaults: 20k transitions, 3k iterations, 10 episodes
    .venv/bin/python examples/swing_up.py --out summary.json  # also write the summary as JSON
    .venv/bin/python examples/swing_up.py --tiny              # the test suite's smoke size (tests/test_examples.py)

It prints the data collected, the model's test MSE (standardised one-step error on held-out episodes), and for each
controller its success rate (episodes whose tip reaches the line, one link length above the pivot, where Acrobot-v1
ends an episode, within the step cap) and mean steps on the same episode seeds, with the NODE's paired difference to
the oracle. At the defaults it runs in about a minute on 2 cores, and the NODE swings up as the oracle does: run it
to see the numbers (``--out`` keeps them); the pipeline's own, over model seeds with intervals, are the README's.
``--tiny`` (1000 transitions, 100 iterations, 2 episodes of at most 80 steps) takes seconds, most of it importing
torch: it checks that everything runs and that the oracle swings up, not that the NODE does (at that size it need not).
The full pipeline (``make repro``: 50k transitions, 10k iterations, 5 seeds, 20 episodes) is in dvc.yaml.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from nodempc import kernels

kernels.pin()  # before torch computes anything: training's kernels fixed, as stages/train.py does (src/nodempc/kernels.py)

# isort: split
import numpy as np  # noqa: E402
import torch  # noqa: E402

from nodempc import (  # noqa: E402  (the public surface: nodempc.__all__)
    CodecConfig,
    TrainConfig,
    collect,
    fit_seeds,
    make_controller,
    parse_params,
    run_episodes,
    split_by_episode,
    summarize,
)


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--samples", type=int, default=20_000, help="random-action transitions to collect (episodes of 100 steps)")
    parser.add_argument("--iterations", type=int, default=3_000, help="training steps of the NODE (batches of 256 transitions)")
    parser.add_argument("--episodes", type=int, default=10, help="Acrobot-v1 episodes per controller (seeds 1000, 1001, ...)")
    parser.add_argument("--max-steps", type=int, default=500, help="step cap per episode (Acrobot-v1's own is 500)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the data, the split and the model")
    parser.add_argument("--tiny", action="store_true", help="smoke-test sizes: 1000 samples, 100 iterations, 2 episodes of at most 80 steps")
    parser.add_argument("--out", type=Path, help="write the summary to this JSON file")
    args = parser.parse_args()
    if args.tiny:
        args.samples, args.iterations, args.episodes, args.max_steps = 1_000, 100, 2, 80
    return args


def main(args: argparse.Namespace) -> dict:
    tic = time.perf_counter()
    params = parse_params({})  # the pipeline's defaults (params.yaml's values): collect, train, mpc sections
    c, common, p = params.collect, params.train.common, params.mpc

    # 1. Data: random actions from Gymnasium's reset and from energy-bounded starts (a pyarrow table, one row per transition).
    table = collect(args.samples, c.episode_length, c.start, c.mixture, c.max_energy, args.seed)
    train, test = split_by_episode(table, params.split.test_fraction, args.seed)  # whole episodes held out
    print(f"data: {table.num_rows} random-action transitions in {table.num_rows // c.episode_length} episodes "
          f"({train.num_rows} to train on, {test.num_rows} held out)")

    # 2. Model: a Neural ODE, d(angles)/dt = velocities and d(velocities)/dt = f(state, action), integrated over 0.2 s with RK4.
    arch = params.train.node.model_dump(exclude={"optimizer", "lr"})  # hidden [128, 128], silu, rk4_classic, mechanical prior
    codec = CodecConfig(common.features, common.target, common.action_input, common.wrap_outputs)  # cos/sin features, wrapped deltas
    cfg = TrainConfig(iterations=args.iterations, batch_size=common.batch_size, lr=common.lr, grad_clip=common.grad_clip,
                      eval_every=min(common.eval_every, args.iterations))
    with tempfile.TemporaryDirectory() as folder:  # fit_seeds saves a checkpoint per seed; this example keeps the model in memory
        [fitted] = fit_seeds("node", arch, codec, cfg, train, test, common.val_fraction, [args.seed], folder, torch.device("cpu"),
                             gru_window=1, progress=not args.tiny)
    model = fitted.result.model
    print(f"model: NODE, {fitted.parameters} parameters, {args.iterations} iterations in {fitted.result.seconds:.0f} s; "
          f"test MSE {fitted.test_mse['all']:.3g} (standardised one-step error on held-out episodes)")

    # 3. Control: the same planner, cost and episode seeds for both controllers (paired); only the dynamics differ.
    torch.set_num_threads(1)  # the plans' batches are small: on 2 shared cores a second thread mostly waits (tests/conftest.py)
    seeds = list(range(p.seed, p.seed + args.episodes))
    knows = {"oracle": "the true dynamics (Acrobot-v1's equations of motion)",
             "node": f"only what a NODE learned from {train.num_rows} random transitions, and that d(angle)/dt = velocity"}
    results = {}
    for name, dynamics in (("oracle", None), ("node", model)):
        controller = make_controller(name, p.planner, p.cost, dynamics, seed=p.seed)
        start = time.perf_counter()
        episodes = run_episodes(controller, seeds, args.max_steps, p.start)
        results[name] = {**summarize(episodes), "knows": knows[name], "seconds": time.perf_counter() - start}
        s = results[name]
        print(f"{name:>6} (knows {knows[name]}): swung up {s['success_rate']:.0%} of {s['episodes']} episodes, "
              f"mean steps {s['mean_steps']:.1f} (cap {args.max_steps}), {s['seconds']:.0f} s")

    steps = {n: np.array(r["outcomes"]["steps"][0]) for n, r in results.items()}  # per episode seed, in the same order
    diff = steps["node"] - steps["oracle"]
    print(f"paired on episode seeds {seeds[0]}..{seeds[-1]}: the NODE took {diff.mean():+.1f} steps per episode on average "
          f"({int((diff <= 0).sum())} of {len(diff)} episodes as fast as the oracle or faster); {time.perf_counter() - tic:.0f} s in all")
    return {"samples": table.num_rows, "train_rows": train.num_rows, "iterations": args.iterations, "seed": args.seed,
            "test_mse": fitted.test_mse["all"], "episode_seeds": seeds, "max_steps": args.max_steps,
            "planner": p.planner.model_dump(), "cost": p.cost.model_dump(), "controllers": results,
            "paired_mean_diff_steps": float(diff.mean())}


if __name__ == "__main__":
    args = parse_args()
    summary = main(args)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(summary, indent=2) + "\n")
        print(f"wrote {args.out}")
