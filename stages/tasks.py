"""Stage tasks: the trained models, unchanged, on every task of tasks.suite, beside the oracle and random (src/nodempc/planning/tasks/).

It reads the train stage's checkpoints (every seed of each architecture, or the first tasks.model_seeds) and trains
nothing: each learned entry of tasks.json names the files it read with their SHA-256. Every controller
runs the same episode seeds (mpc.seed + i, paired) on Gymnasium's Acrobot-v1, all episodes of a
(task, controller, model seed) planned together. The planning cost of each task is counted, not timed:
one-step predictions per action, and for the models the multiply-accumulates they take (deterministic,
in tasks.json); its milliseconds go to metrics/timings/tasks.json. Each entry also gives the share of the
states its episodes visit beyond the training data: with more mechanical energy than 99% of the train
split's states (``data_energy_p99``, read from --train).
"""

import _env  # noqa: F401

# isort: split
import argparse
import hashlib
import logging
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from nodempc import tracking
from nodempc.cli import run_stage
from nodempc.config import Params, flatten
from nodempc.data import read_table
from nodempc.io import write_json
from nodempc.models.training import load_trained
from nodempc.planning import tasks
from nodempc.planning.episodes import latency, render_gif
from nodempc.planning.tasks import suite
from nodempc.planning.tasks.summary import compare
from nodempc.report import plotting
from nodempc.seeding import resolve_device
from nodempc.tracking import timings

log = logging.getLogger("nodempc.planning.tasks")
GIF_MAX_FRAMES = 150


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def main(params: Params, args: argparse.Namespace) -> None:
    p, mpc = params.tasks, params.mpc
    if not p.suite:  # switched off (as under partial observation)
        write_json(args.metrics, {})
        Path(args.figures).mkdir(parents=True, exist_ok=True)
        (Path(args.figures) / "OFF").write_text("stage tasks is off: tasks.suite is []\n")
        log.info("tasks.suite is []: stage tasks is off; wrote {} to %s", args.metrics)
        return
    device = resolve_device(mpc.device)
    torch.set_num_threads(mpc.threads)
    learned = [c for c in p.controllers if c in params.models]
    models, paths = load_trained(args.models, learned, device, p.model_seeds, why=f"tasks.model_seeds = {p.model_seeds}")
    files = {c: {str(path): sha256(path) for path in found} for c, found in paths.items()}
    model_seeds = [params.seed + k for k in range(len(next(iter(models.values()), [])))]
    beyond = suite.data_energy(read_table(args.train))
    seeds = list(range(mpc.seed, mpc.seed + p.episodes))
    order = sorted(p.controllers, key=lambda c: c != "oracle")  # the paired reference first
    figures = Path(args.figures)
    summary: dict[str, dict] = {}
    times: dict[str, float] = {}
    traces: dict[str, tuple[str, str, float, list[np.ndarray]]] = {}
    with tracking.stage_run("tasks", params.model_dump()) as run:
        run.log_params(flatten({"tasks": p.model_dump(), "stats": params.stats.model_dump()}))
        for name in p.suite:
            task = tasks.build(name, params)
            summary[name], runs = {}, {}
            for c in tqdm(order, desc=name, unit="controller"):
                runs[c], cost, seconds = suite.run_controller(task, c, mpc.planner, models.get(c), seeds, mpc.seed, device)
                s = summary[name][c] = suite.entry(task, runs[c], model_seeds if c in models else None, cost, beyond, files.get(c))
                times.update({f"{name}/{c}/{k}": v for k, v in {**latency([e for eps in runs[c] for e in eps]), "seconds": seconds}.items()})
                run.log_metrics({f"tasks/{name}/{c}/{k}": v for k, v in s.items() if isinstance(v, int | float)})
                log.info("%s %s: success %.0f%% of %d, mean steps %.1f, effort %.1f%s, %.1f s", name, c, 100 * s["success_rate"], s["episodes"],
                         s["mean_steps"], s["mean_effort"], f", fraction up {s['fraction_up']:.2f}" if "fraction_up" in s else "", seconds)
            compare(task, summary[name], params.models, "node", margin_fraction=params.stats.equivalence_margin, alpha=params.stats.alpha,
                    resamples=params.stats.bootstrap, seed=params.seed)  # the paired family of this task (one cost)
            shown = "node" if "node" in runs else next((c for c in order if c in models), order[0])
            traces[name] = (shown, task.trace_label, task.trace_goal, [task.trace(e.states) for e in runs[shown][0]])
            if p.gif:
                first = runs[shown][0]
                best = next((e for e in first if task.measure(e)["success"]), first[0])
                gif = figures / f"{name}.gif"
                render_gif(best.states, gif, every=max(1, -(-len(best.states) // GIF_MAX_FRAMES)))
                run.log_artifact(gif, "figures")
        write_json(args.metrics, summary)
        timings.record("tasks", times)
        plotting.task_traces(traces, figures / "traces.png")
        run.log_artifact(args.metrics)
        run.log_artifact(figures / "traces.png", "figures")
        log.info("read %s; wrote %s and figures in %s", args.models, args.metrics, figures)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--train", default="data/split/train.parquet", help="the train split (its states' energies)")
    parser.add_argument("--metrics", default="metrics/tasks.json")
    parser.add_argument("--figures", default="metrics/figures/tasks")
    run_stage("tasks", main, parser)
