"""Stage tasks: the trained models, unchanged, on every task of tasks.suite, beside the oracle and random (src/nodempc/tasks.py).

It reads the train stage's checkpoints (the first tasks.model_seeds of each architecture) and trains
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
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from nodempc import acrobot, plotting, tasks, timings, tracking
from nodempc.cli import run_stage
from nodempc.config import Params, flatten
from nodempc.control import latency, render_gif, run_episodes
from nodempc.data import STATE_COLUMNS, read_table
from nodempc.io import write_json
from nodempc.models import macs_per_step
from nodempc.planning import make_controller
from nodempc.seeding import resolve_device
from nodempc.training import CheckpointError, load_checkpoint

log = logging.getLogger("nodempc.tasks")
GIF_MAX_FRAMES = 150


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


DATA_QUANTILE = 99  # [%] a visited state lies beyond the training data above this percentile of its energies


def data_energy(path: str) -> float:
    """The ``DATA_QUANTILE`` percentile of the mechanical energy [J] of the states in a transitions file."""
    table = read_table(path)
    states = np.stack([table.column(c).to_numpy() for c in STATE_COLUMNS], 1)
    return float(np.percentile(acrobot.energy(states), DATA_QUANTILE))


def planning_cost(controller: object, episodes: list, model: torch.nn.Module | None, device: torch.device) -> dict:
    """One-step predictions per executed action (after prefix sharing) and, for a model, its multiply-accumulates."""
    dynamics = getattr(controller, "dynamics", None)
    if dynamics is None:  # random
        return {}
    actions = sum(e.steps for e in episodes)
    per_action = dynamics.predictions / actions
    out = {"predictions_per_action": per_action}
    if model is not None:
        sample = torch.tensor(np.stack([e.states[0] for e in episodes[:8]]), dtype=torch.float32, device=device)
        out["macs_per_action"] = per_action * macs_per_step(model, sample, torch.zeros(len(sample), dtype=torch.long, device=device))
    return out


def main(params: Params, args: argparse.Namespace) -> None:
    p, mpc = params.tasks, params.mpc
    device = resolve_device(mpc.device)
    torch.set_num_threads(mpc.threads)
    learned = [c for c in p.controllers if c in params.models]
    paths = {c: sorted((Path(args.models) / c).glob("seed*.pt"), key=lambda f: int(f.stem.removeprefix("seed")))[: p.model_seeds]
             for c in learned}
    if short := [c for c, found in paths.items() if len(found) < p.model_seeds]:
        raise CheckpointError(f"{Path(args.models) / short[0]}: fewer than tasks.model_seeds = {p.model_seeds} model files "
                              f"(run: dvc repro train@{short[0]})")
    models = {c: [load_checkpoint(path, device)[0] for path in found] for c, found in paths.items()}
    files = {c: {str(path): sha256(path) for path in found} for c, found in paths.items()}
    model_seeds = [params.seed + k for k in range(p.model_seeds)]
    beyond = data_energy(args.train)
    seeds = list(range(mpc.seed, mpc.seed + p.episodes))
    order = sorted(p.controllers, key=lambda c: c != "oracle")  # the paired reference first
    figures = Path(args.figures)
    summary: dict[str, dict] = {}
    times: dict[str, float] = {}
    traces: dict[str, tuple[str, str, float, list[np.ndarray]]] = {}
    with tracking.stage_run("tasks", params.model_dump()) as run:
        run.log_params(flatten({"tasks": p.model_dump()}))
        for name in p.suite:
            task = tasks.build(name, params)
            planner = task.planner(mpc.planner)
            summary[name], runs = {}, {}
            for c in tqdm(order, desc=name, unit="controller"):
                tic = time.perf_counter()
                by_seed, cost = [], {}
                for m in models.get(c, [None]):
                    ctrl = make_controller(c, planner, task.cost, m, seed=mpc.seed, device=device)
                    eps = run_episodes(ctrl, seeds, task.max_steps, task.start, until=task.until, line_ends=task.line_ends)
                    by_seed.append(eps)
                    for k, v in planning_cost(ctrl, eps, m, device).items():
                        cost.setdefault(k, []).append(v)
                seconds = time.perf_counter() - tic
                runs[c] = by_seed
                oracle = runs["oracle"][0] if "oracle" in runs and c != "oracle" else None  # the same episodes: paired
                s = tasks.summarize(task, by_seed, model_seeds if c in models else None, oracle)
                s.update({k: float(np.mean(v)) for k, v in cost.items()})
                # where the models extrapolate: states with more energy than nearly all the training data's
                energies = np.concatenate([acrobot.energy(e.states) for eps in by_seed for e in eps])
                s["share_beyond_data"], s["data_energy_p99"] = float((energies > beyond).mean()), beyond
                if c in files:
                    s["model_files"] = files[c]
                summary[name][c] = s
                episodes = [e for eps in by_seed for e in eps]
                times.update({f"{name}/{c}/{k}": v for k, v in {**latency(episodes), "seconds": seconds}.items()})
                run.log_metrics({f"tasks/{name}/{c}/{k}": v for k, v in s.items() if isinstance(v, int | float)})
                log.info("%s %s: success %.0f%% of %d, mean steps %.1f, effort %.1f%s, %.1f s", name, c, 100 * s["success_rate"], s["episodes"],
                         s["mean_steps"], s["mean_effort"], f", fraction up {s['fraction_up']:.2f}" if "fraction_up" in s else "", seconds)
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
