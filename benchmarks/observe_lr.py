"""The observe study's learning rate: each observation-history model on angles at Adam lr 1e-3 and 3e-3, the rest of the
study's settings unchanged, ``--iterations`` (default 1,000) iterations, model seed 0; the validation loss of the study's
held-out training episodes picks the rate (never the test episodes or the evaluation's). One rate for every model: the
one that gives the lower validation loss to most of them.

    .venv/bin/python benchmarks/observe_lr.py [--iterations 1000] [--jobs 2]   # -> benchmarks/observe_lr.json (about 5 minutes)
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, replace
from pathlib import Path

from nodempc import provenance
from nodempc.io import write_json
from nodempc.studies import logs, observe

RATES = (1e-3, 3e-3)
OUT = Path(__file__).with_name("observe_lr.json")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    logs("observe_lr")
    split = Path("data/split")
    digest = observe.digest([observe.file_digest(split / "train.parquet"), observe.file_digest(split / "test.parquet")])
    configs = {lr: replace(observe.load_config(), iterations=args.iterations, lr=lr) for lr in RATES}
    jobs = [(configs[lr], "angles", m, 0, str(split / "train.parquet"), digest) for lr in RATES for m in observe.MODELS]
    with observe.pool(args.jobs) as workers:
        done = list(workers.map(observe.train_one, jobs))
    rows = [{"model": j[2], "lr": j[0].lr, "best_val_loss": r["best_val_loss"], "best_iteration": r["best_iteration"],
             "train_seconds": r["train_seconds"]} for j, r in zip(jobs, done, strict=True)]
    best = {m: min((r for r in rows if r["model"] == m), key=lambda r: r["best_val_loss"])["lr"] for m in observe.MODELS}
    votes = {lr: sum(v == lr for v in best.values()) for lr in RATES}
    out = {"rows": rows, "best_per_model": best, "chosen": max(votes, key=votes.get),
           "provenance": provenance.record("benchmarks/observe_lr.py", {"iterations": args.iterations, "rates": RATES,
                                                                        "study": asdict(configs[RATES[0]])})}
    write_json(OUT, out)
    print(json.dumps({k: out[k] for k in ("best_per_model", "chosen")}))


if __name__ == "__main__":
    main()
