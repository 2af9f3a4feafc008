"""Stage mpc: closed-loop swing-up on Gymnasium's Acrobot-v1 with every controller, every model seed, paired episodes (under
partial observation, every controller handed observations only: ``main_history``)."""

import _env  # noqa: F401

# isort: split
import argparse
import logging
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from nodempc import tracking
from nodempc.cli import run_stage
from nodempc.config import Params, flatten
from nodempc.io import write_json
from nodempc.models.belief_fit import load_history_models
from nodempc.models.belief_training import REFERENCE
from nodempc.models.training import load_trained, seed_files
from nodempc.models.value import VALUE_FILE, ValueFunction
from nodempc.observation import Observed
from nodempc.planning import RandomController, controller_variants, make_controller, make_optimizer, paired_reference, plant_control
from nodempc.planning.belief_mpc import KNOWS, BeliefMPC
from nodempc.planning.episodes import compare_entries, latency, render_gif, run_episodes, summarize, summarize_seeds
from nodempc.planning.knowledge import knows
from nodempc.plants import acrobot
from nodempc.report import plotting
from nodempc.seeding import resolve_device
from nodempc.tracking import timings
from nodempc.tracking.runs import StageRun

log = logging.getLogger("nodempc.mpc")
GIF_MAX_FRAMES = 150


def log_gif(run: StageRun, episodes: list, path: Path) -> None:
    """The first swing-up among ``episodes`` (else the first episode) as a GIF of at most ``GIF_MAX_FRAMES`` frames."""
    best = next((e for e in episodes if e.terminated), episodes[0])
    render_gif(best.states, path, every=max(1, -(-len(best.states) // GIF_MAX_FRAMES)))
    run.log_artifact(path, "figures")


def write_outputs(run: StageRun, args: argparse.Namespace, summary: dict, times: dict, tips: dict, figures: Sequence[str] = ()) -> None:
    """The summary, the timings, the tip-height and summary figures (and ``figures`` already drawn), each to the run too."""
    write_json(args.metrics, summary)
    timings.record("mpc", {f"{n}/{k}": v for n, t in times.items() for k, v in t.items()})
    plotting.tip_heights(tips, Path(args.figures) / "tip_height.png")
    plotting.mpc_summary(summary, Path(args.figures) / "summary.png")
    run.log_artifact(args.metrics)
    for fig in ("tip_height.png", "summary.png", *figures):
        run.log_artifact(Path(args.figures) / fig, "figures")


def main_history(params: Params, args: argparse.Namespace) -> None:
    """Partial observation: every controller is handed what ``observe`` shows (the same draws for each, per episode seed),
    plans from its model's belief with the shaping cost of predicted angles (``knows: shaping``); the reference is the
    ``estimator`` (the true dynamics with a least-squares state estimate)."""
    p, om = params.mpc, params.observe.model()
    torch.set_num_threads(p.threads)
    models = load_history_models(args.models, params.models, om.dim, params.observe.context_of(REFERENCE))
    seeds = list(range(p.seed, p.seed + p.episodes))
    summary, tips, times = {}, {}, {}
    with tracking.stage_run("mpc", params.model_dump()) as run:
        run.log_params(flatten({"models": params.models, "mpc": p.model_dump(), "stats": params.stats.model_dump(),
                                "observe": params.observe.model_dump()}))
        for name in p.controllers:
            tic = time.perf_counter()
            if name == "random":
                by_seed = [run_episodes(Observed(RandomController(p.seed), om), seeds, p.max_steps, p.start)]
            else:
                plan = p.planner
                by_seed = [run_episodes(Observed(BeliefMPC(m, make_optimizer(plan), plan.horizon, plan.warm_start, plan.keep_best, seed=p.seed,
                                                           speed_scale=params.observe.speed_scale, stale_best=plan.stale_best), om),
                                        seeds, p.max_steps, p.start)
                           for m in models[name]]
            seconds = time.perf_counter() - tic
            learned = name in params.models
            s = summary[name] = summarize_seeds(by_seed, [params.seed + k for k in range(len(by_seed))]) if learned else summarize(by_seed[0])
            s["knows"] = "nothing" if name == "random" else KNOWS
            s["observe"] = om.name
            episodes = [e for eps in by_seed for e in eps]
            tips[name] = [acrobot.tip_height(e.states) for e in episodes]
            times[name] = {**latency(episodes), "seconds": seconds, "episodes_per_minute": 60 * len(episodes) / seconds}
            log.info("%s (%s): success %.0f%% of %d, mean steps %.1f, %.0f episodes/min", name, om.name, 100 * s["success_rate"], s["episodes"],
                     s["mean_steps"], times[name]["episodes_per_minute"])
            run.log_metrics({f"mpc/{name}/{k}": v for k, v in {**s, **times[name]}.items() if isinstance(v, int | float)})
            if p.gif and learned and name == params.models[0]:
                log_gif(run, by_seed[0], Path(args.figures) / f"{name}.gif")
        if REFERENCE in summary:
            focus = "latent_ode" if "latent_ode" in summary else params.models[0]
            compare_entries(summary, list(summary), REFERENCE, params.models, focus, margin_fraction=params.stats.equivalence_margin,
                            alpha=params.stats.alpha, resamples=params.stats.bootstrap, seed=params.seed, key=f"paired_vs_{REFERENCE}")
        write_outputs(run, args, summary, times, tips)
        log.info("read %s; wrote %s and figures in %s", args.models, args.metrics, args.figures)


def main_plant(params: Params, args: argparse.Namespace) -> None:
    """Another plant: the oracle and every model seed plan with the plant's planner (``plants.<plant>.planner``) and goal
    on the same episodes of its real environment (seeds ``mpc.seed + i``: paired), in ``mpc.threads`` processes of one
    torch thread each; each model is held to the oracle and the NODE to the others over model seeds, on minus the return."""
    s, p = params.plant_settings(), params.mpc
    learned = [c for c in p.controllers if c in params.models]
    files = {m: seed_files(args.models, m) for m in learned}
    seeds = list(range(p.seed, p.seed + p.episodes))
    items = [(params.plant, s, name, 0, None, seeds) for name in p.controllers if name == plant_control.REFERENCE]
    items += [(params.plant, s, m, params.seed + k, str(f), seeds) for m in learned for k, f in enumerate(files[m])]
    with tracking.stage_run("mpc", params.model_dump()) as run:
        run.log_params(flatten({"plant": params.plant, "models": params.models,
                                "mpc": {k: getattr(p, k) for k in ("controllers", "episodes", "seed", "threads")},
                                "plants": {params.plant: {"planner": s.planner}}, "stats": params.stats.model_dump()}))
        controls = plant_control.run_all(plant_control.control_one, items, p.threads, desc="control")
        summary = plant_control.summarize_controls(params.plant, controls, p.controllers)
        compare_entries(summary, list(summary), plant_control.REFERENCE, learned, "node", figure="cost",
                        margin_fraction=params.stats.equivalence_margin, alpha=params.stats.alpha, resamples=params.stats.bootstrap,
                        seed=params.seed)
        times = {}
        for name, e in summary.items():
            e["plant"] = params.plant
            times[name] = {"ms_per_plan": e["ms_per_plan"], "seconds": e["seconds"]}
            run.log_metrics({f"mpc/{name}/{k}": v for k, v in e.items() if isinstance(v, int | float) and not isinstance(v, bool)})
            log.info("%s %s: success %.0f%% of %d, mean return %.1f, mean steps %.1f, %.1f ms per plan", params.plant, name,
                     100 * e["success_rate"], e["episodes"], e["mean_return"], e["mean_steps"], e["ms_per_plan"])
        write_json(args.metrics, summary)
        timings.record("mpc", {f"{n}/{k}": v for n, t in times.items() for k, v in t.items()})
        plotting.plant_summary(summary, params.plant, Path(args.figures) / "summary.png")
        run.log_artifact(args.metrics)
        run.log_artifact(Path(args.figures) / "summary.png", "figures")
        log.info("read %s; wrote %s and figures in %s", args.models, args.metrics, args.figures)


def main(params: Params, args: argparse.Namespace) -> None:
    if params.plant != "acrobot":
        return main_plant(params, args)
    if params.observe.partial:
        return main_history(params, args)
    p = params.mpc
    device = resolve_device(p.device)
    torch.set_num_threads(p.threads)
    learned = [c for c in p.controllers if c in params.models]
    models, _ = load_trained(args.models, learned, device)
    seeds = list(range(p.seed, p.seed + p.episodes))  # the same episode seeds for every controller: paired
    value = ValueFunction.load(Path(args.value) / VALUE_FILE) if "value" in (p.cost.kind, *p.extra_costs) else None
    summary, tips, times, to_go = {}, {}, {}, {}
    with tracking.stage_run("mpc", params.model_dump()) as run:
        run.log_params(flatten({"models": params.models, "mpc": p.model_dump(), "stats": params.stats.model_dump()}))
        for key, name, cost in tqdm(controller_variants(p.controllers, params.models, p.cost, p.extra_costs), desc="mpc", unit="controller"):
            tic = time.perf_counter()
            by_seed = [run_episodes(make_controller(name, p.planner, cost, m, seed=p.seed, device=device, value=value), seeds, p.max_steps, p.start)
                       for m in models.get(name, [None])]
            seconds = time.perf_counter() - tic
            s = summary[key] = summarize_seeds(by_seed, [params.seed + k for k in range(len(by_seed))]) if name in models else summarize(by_seed[0])
            s["knows"] = knows(name, "report" if name == "oracle_report" else cost.kind)
            episodes = [e for eps in by_seed for e in eps]
            if value is not None and name == "oracle" and cost.kind in ("value", p.cost.kind):  # V against the steps still taken
                to_go[key] = [(e.steps - np.arange(e.steps), value(torch.as_tensor(e.states[:-1])).numpy()) for e in by_seed[0] if e.terminated]
            tips[key] = [acrobot.tip_height(e.states) for e in episodes]
            times[key] = {**latency(episodes), "seconds": seconds, "episodes_per_minute": 60 * len(episodes) / seconds}
            mkey = key.replace("@", ":")  # MLflow metric names allow no "@"
            log.info("%s: success %.0f%% of %d, mean steps %.1f, mean return %.1f, %.0f episodes/min", key, 100 * s["success_rate"],
                     s["episodes"], s["mean_steps"], s["mean_return"], times[key]["episodes_per_minute"])
            run.log_metrics({f"mpc/{mkey}/{k}": v for k, v in {**s, **times[key]}.items() if isinstance(v, int | float)})
            for i, e in enumerate(episodes):
                run.log_metrics({f"mpc/{mkey}/episode_steps": e.steps, f"mpc/{mkey}/episode_return": e.ret}, step=i)
            if p.gif and key == name:
                log_gif(run, by_seed[0], Path(args.figures) / f"{key}.gif")
        for reference in dict.fromkeys(paired_reference(k) for k in summary):  # one family per cost: the oracle under it
            keys = [k for k in summary if paired_reference(k) == reference]
            compare_entries(summary, keys, reference, params.models, "node", margin_fraction=params.stats.equivalence_margin,
                            alpha=params.stats.alpha, resamples=params.stats.bootstrap, seed=params.seed)
            for k in keys:
                for other, c in [("oracle", summary[k].get("paired_vs_oracle")), *summary[k].get("paired_vs", {}).items()]:
                    if c:
                        log.info("%s vs %s: %+.2f steps, seed level [%s] (n = %s): %s", k, other, c["seed_level"]["mean_diff"],
                                 ", ".join(f"{v:+.2f}" for v in c["seed_level"]["ci95"] or []), c["seed_level"]["n"], c["verdict"])
                        run.log_metrics({f"mpc/{k.replace('@', ':')}/vs_{other}/seed_mean_diff_steps": c["seed_level"]["mean_diff"]})
        figs = []
        if to_go:
            plotting.value_vs_steps_to_go(to_go, Path(args.figures) / "value.png")
            figs.append("value.png")
        write_outputs(run, args, summary, times, tips, figs)
        log.info("read %s; wrote %s and figures in %s", args.models, args.metrics, args.figures)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--value", default="data/value", help="stage value's output (read when a cost is 'value')")
    parser.add_argument("--metrics", default="metrics/mpc.json")
    parser.add_argument("--figures", default="metrics/figures/mpc")
    run_stage("mpc", main, parser)
