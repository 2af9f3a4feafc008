"""Stage mpc: closed-loop swing-up on Gymnasium's Acrobot-v1 with every controller."""

import argparse
import logging
from pathlib import Path

import torch
from tqdm import tqdm

from nodempc import acrobot, plotting, timings, tracking
from nodempc.cli import run_stage
from nodempc.config import Params, flatten
from nodempc.control import latency, render_gif, run_episode, summarize
from nodempc.io import write_json
from nodempc.planning import make_controller
from nodempc.seeding import resolve_device
from nodempc.training import load_checkpoint

log = logging.getLogger("nodempc.mpc")
GIF_MAX_FRAMES = 150


def main(params: Params, args: argparse.Namespace) -> None:
    p = params.mpc
    device = resolve_device(p.device)
    torch.set_num_threads(p.threads)
    models = {c: load_checkpoint(Path(args.models) / c / "seed0.pt", device)[0] for c in p.controllers if c in params.models}
    summary, tips, times = {}, {}, {}
    with tracking.stage_run("mpc", params.model_dump()) as run:
        run.log_params(flatten({"models": params.models, "mpc": p.model_dump()}))
        for name in p.controllers:
            ctrl = make_controller(name, p.planner, p.cost, models.get(name), seed=p.seed, device=device)
            episodes = []
            for i in tqdm(range(p.episodes), desc=f"mpc {name}", unit="episode"):
                episodes.append(run_episode(ctrl, p.seed + i, p.max_steps, p.start))
            summary[name] = summarize(episodes)
            tips[name] = [acrobot.tip_height(e.states) for e in episodes]
            s, times[name] = summary[name], latency(episodes)
            log.info("%s: success %.0f%%, mean steps %.1f, mean return %.1f, %.1f ms/action",
                     name, 100 * s["success_rate"], s["mean_steps"], s["mean_return"], times[name]["ms_per_action"])
            run.log_metrics({f"mpc/{name}/{k}": v for k, v in {**s, **times[name]}.items() if isinstance(v, int | float)})
            for i, e in enumerate(episodes):
                run.log_metrics({f"mpc/{name}/episode_steps": e.steps, f"mpc/{name}/episode_return": e.ret}, step=i)
            if p.gif:
                best = next((e for e in episodes if e.terminated), episodes[0])
                every = max(1, -(-len(best.states) // GIF_MAX_FRAMES))
                gif = Path(args.figures) / f"{name}.gif"
                render_gif(best.states, gif, every=every)
                run.log_artifact(gif, "figures")
        write_json(args.metrics, summary)
        timings.record("mpc", {f"{n}/{k}": v for n, t in times.items() for k, v in t.items()})
        plotting.tip_heights(tips, Path(args.figures) / "tip_height.png")
        plotting.mpc_summary(summary, Path(args.figures) / "summary.png")
        run.log_artifact(args.metrics)
        for fig in ("tip_height.png", "summary.png"):
            run.log_artifact(Path(args.figures) / fig, "figures")
        log.info("read %s; wrote %s and figures in %s", args.models, args.metrics, args.figures)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--metrics", default="metrics/mpc.json")
    parser.add_argument("--figures", default="metrics/figures/mpc")
    run_stage("mpc", main, parser)
