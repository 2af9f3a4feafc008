"""Stage rates: swing-up on Acrobot-v1 at every control step of mpc.rates, by the oracle and every model that answers there.

At each rate the plant runs with ``env.unwrapped.dt`` set; the planning horizon and the episode cap stay
in seconds (``planner.horizon`` and ``max_steps`` count 0.2 s steps) and the cost counts time in seconds.
Every rate runs the same episode seeds: each controller is compared with the oracle at its rate and
with itself at the first rate, episode by episode (paired). At Acrobot-v1's own 0.2 s the runs repeat
stage mpc's and give its numbers (tests/test_pipeline.py).
"""

import _env  # noqa: F401

# isort: split
import argparse
import logging
import time
from pathlib import Path

import torch
from tqdm import tqdm

from nodempc import tracking
from nodempc.cli import run_stage
from nodempc.config import Params, flatten, steps_in
from nodempc.io import write_json
from nodempc.models.training import load_trained
from nodempc.planning import make_controller
from nodempc.planning.episodes import latency, run_episodes
from nodempc.planning.rates import compare_rates, entry
from nodempc.plants import acrobot
from nodempc.report import plotting
from nodempc.seeding import resolve_device
from nodempc.tracking import timings

log = logging.getLogger("nodempc.rates")


def main(params: Params, args: argparse.Namespace) -> None:
    p = params.mpc
    device = resolve_device(p.device)
    torch.set_num_threads(p.threads)
    learned = [c for c in p.controllers if c in params.models] if p.rates else []  # []: the stage is off, no model read
    models, _ = load_trained(args.models, learned, device)
    seeds = list(range(p.seed, p.seed + p.episodes))  # paired: the same episode seeds at every rate
    controllers = ["oracle", *models]
    results: dict[str, dict] = {}
    times: dict[str, dict] = {}
    with tracking.stage_run("rates", params.model_dump()) as run:
        run.log_params(flatten({"models": params.models, "mpc": p.model_dump(exclude={"gif", "extra_costs"}), "stats": params.stats.model_dump()}))
        for dt in tqdm(p.rates, desc="rates", unit="rate"):
            key = f"{dt:g}"
            results[key] = {}
            cap = steps_in(p.max_steps * acrobot.DT, dt)
            for name in controllers:
                ms = models.get(name, [None])
                if ms[0] is not None and not ms[0].answers_at(dt):
                    results[key][name] = {"answers": False, "dt": dt}
                    continue
                tic = time.perf_counter()
                by_seed = [run_episodes(make_controller(name, p.planner, p.cost, m, seed=p.seed, device=device, dt=dt), seeds, cap, p.start, dt)
                           for m in ms]
                elapsed = time.perf_counter() - tic
                r = results[key][name] = entry(by_seed, dt)
                times[f"{key}/{name}"] = {**latency([e for eps in by_seed for e in eps]), "seconds": elapsed}
                log.info("%s at %g s: success %.0f%% of %d, mean %.2f s to the line (%d-step cap), %.0f s", name, dt,
                         100 * r["success_rate"], r["episodes"], r["mean_seconds"], cap, elapsed)
                run.log_metrics({f"rates/{key}/{name}/{k}": v for k, v in r.items() if isinstance(v, int | float) and not isinstance(v, bool)})
                for i, e in enumerate(e for eps in by_seed for e in eps):
                    run.log_metrics({f"rates/{key}/{name}/episode_seconds": e.seconds}, step=i)
        if results:
            compare_rates(results, list(models), f"{p.rates[0]:g}", params.stats)
        write_json(args.metrics, results)
        timings.record("rates", {f"{k}/{m}": v for k, t in times.items() for m, v in t.items()})
        plotting.rates_summary(results, Path(args.figures) / "summary.png")
        run.log_artifact(args.metrics)
        run.log_artifact(Path(args.figures) / "summary.png", "figures")
        log.info("read %s; wrote %s and figures in %s", args.models, args.metrics, args.figures)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--metrics", default="metrics/rates.json")
    parser.add_argument("--figures", default="metrics/figures/rates")
    run_stage("rates", main, parser)
