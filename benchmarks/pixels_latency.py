"""Planning speed from pixels, one episode alone: the real-time figure of the pixels study's controllers.

The study (``python -m nodempc.studies.pixels run``) plans a model seed's evaluation episodes together, as the mpc stage
does, so its ``ms_per_action`` is the time of one batched call for all of them. This measures what a controller on
the real plant would spend: each episode planned alone, on one torch thread, the env's render of its frame timed
apart. Run after the study (it loads its cached models, heads and V from ``data/pixels/``):

    .venv/bin/python benchmarks/pixels_latency.py [--episodes 3] [--out benchmarks/pixels_latency.json]

Episodes: ``mpc.tuning_seed`` ... of params.yaml (never the evaluation's seeds); model seed 0 of each architecture,
under each cost of the study; each episode's median over its planned actions, then the median over the episodes.
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

import numpy as np
import torch

from nodempc import provenance
from nodempc.io import write_json
from nodempc.studies import logs
from nodempc.studies import pixels as study
from nodempc.studies.pixels_cache import open_cache

ENTRY = "benchmarks/pixels_latency.py"
OUT = Path("benchmarks/pixels_latency.json")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=3, help="episodes per controller, each planned alone")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--summary", type=Path, default=study.SUMMARY, help="the study's summary (its settings and the models it trained)")
    args = parser.parse_args()
    log = logs("pixels_latency")
    torch.set_num_threads(1)
    cache = open_cache(args.summary)
    params, summary, cfg = cache.params, cache.summary, cache.cfg
    mpc = params["mpc"]
    seeds = [mpc["tuning_seed"] + i for i in range(args.episodes)]
    out: dict[str, dict[str, float]] = {}
    for cost in cfg.costs:
        for name in cfg.models:
            model = cache.model(name, 0)
            runs = [study._control_one((cfg, name, 1, cost, str(model), str(cache.heads), mpc["planner"], [s])) for s in seeds]
            key = name if cost == "steps_to_go" else f"{name}@{cost}"
            out[key] = {"ms_per_action": float(np.median([r["ms_per_action"] for r in runs])),  # median over episodes of each one's median
                        "ms_per_action_per_episode": [r["ms_per_action"] for r in runs],
                        "render_ms_per_call": float(np.median([r["render_ms_per_call"] for r in runs])),
                        "actions": int(sum(len(e.seconds_per_action) for r in runs for e in r["episodes"])), "episodes": len(seeds),
                        "success_rate": float(np.mean([e.terminated for r in runs for e in r["episodes"]]))}
            log.info("%s: %.1f ms per action alone (render %.1f ms apart)", key, out[key]["ms_per_action"], out[key]["render_ms_per_call"])
    record = {"alone": out, "threads": 1, "episode_seeds": seeds, "machine": platform.processor() or platform.machine(),
              "study_commit": summary.get("provenance", {}).get("commit"),
              "provenance": provenance.record(ENTRY, {"planner": mpc["planner"], "episodes": args.episodes, "study": cfg.__dict__})}
    write_json(args.out, record)


if __name__ == "__main__":
    main()
