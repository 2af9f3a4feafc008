"""Stage value: the learned steps-to-go V (fitted Q iteration on the training split's transitions) for the ``value`` cost."""

import _env  # noqa: F401

# isort: split
from nodempc import kernels

kernels.pin()  # before torch computes anything: the same weights on every x86-64 CPU (src/nodempc/kernels.py)

# isort: split
import argparse
import logging
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from nodempc import tracking
from nodempc.cli import run_stage
from nodempc.config import Params, flatten
from nodempc.data import read_table
from nodempc.io import write_csv, write_json
from nodempc.models.value import VALUE_FILE, ValueConfig, fit_value, transitions_from_table
from nodempc.tracking import timings

log = logging.getLogger("nodempc.value")


def main(params: Params, args: argparse.Namespace) -> None:
    p = params.value
    off = params.observe.partial or params.plant != "acrobot"
    if off:  # V reads the state, which the agent does not see (mpc.extra_costs lists no 'value'); V is Acrobot's steps to go
        out = Path(args.out)
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        if params.plant != "acrobot":
            reason = f"plant: {params.plant} (the value is Acrobot's steps to the line; the plant plans with its own goal)"
        else:
            reason = f"observe: {params.observe.model().name} (the value reads the full state)"
        (out / "OFF").write_text(f"stage value is off, {reason}\n")
        write_json(args.metrics, {"off": reason})
        write_csv(args.curve, ["iteration", "td_loss"], [])
        write_csv(Path(args.curve).with_name("value_heldout.csv"), ["iteration", "heldout_td_error_steps"], [])
        log.info("%s: stage value is off; wrote an empty %s", reason, out)
        return
    torch.set_num_threads(2)
    cfg = ValueConfig(iterations=p.iterations, batch_size=p.batch_size, lr=p.lr, target_every=p.target_every, cap=p.cap,
                      hidden=tuple(p.hidden), eval_every=p.eval_every, log_every=p.log_every, seed=params.seed)
    train, test = transitions_from_table(read_table(args.train)), transitions_from_table(read_table(args.test))
    with tracking.stage_run("value", params.model_dump()) as run:
        run.log_params(flatten({"seed": params.seed, "value": p.model_dump(), "effective": asdict(cfg)}))
        run.log_datasets({args.train: "training", args.test: "evaluation"})
        result = fit_value(train, cfg, test, log=log.info)
        out = Path(args.out)
        tmp = out.with_name(f".{out.name}.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        result.value.meta.update({"successors": p.successors, "knows": "reward", "train_transitions": len(train), "seed": params.seed})
        result.value.save(tmp / VALUE_FILE)
        shutil.rmtree(out, ignore_errors=True)  # publish only once the value is written
        tmp.rename(out)
        for it, loss in result.curve:
            run.log_metrics({"value/td_loss": loss}, step=it)
        for it, rms in result.val_curve:
            run.log_metrics({"value/heldout_td_error_steps": rms}, step=it)
        v = result.value(test.states)
        metrics = {
            "successors": p.successors, "knows": "reward", "train_transitions": len(train), "test_transitions": len(test),
            "heldout_td_error_steps": result.val_curve[-1][1],  # no seconds here: an output, so the same on every rerun
            "test_value_steps": {q: float(np.quantile(v.numpy(), x)) for q, x in (("p10", 0.1), ("median", 0.5), ("p90", 0.9))},
        }
        write_json(args.metrics, metrics)
        write_csv(args.curve, ["iteration", "td_loss"], result.curve)
        write_csv(Path(args.curve).with_name("value_heldout.csv"), ["iteration", "heldout_td_error_steps"], result.val_curve)
        timings.record("value", {"train_seconds": result.seconds})
        run.log_metrics({f"value/{k}": v for k, v in metrics.items() if isinstance(v, int | float)})
        for path in (args.metrics, args.curve, Path(out) / VALUE_FILE):
            run.log_artifact(path)
        log.info("read %s, %s; wrote %s and %s (held-out TD error %.2f steps, %.0f s)", args.train, args.test, out, args.metrics,
                 metrics["heldout_td_error_steps"], result.seconds)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--train", default="data/split/train.parquet")
    parser.add_argument("--test", default="data/split/test.parquet")
    parser.add_argument("--out", default="data/value")
    parser.add_argument("--metrics", default="metrics/value.json")
    parser.add_argument("--curve", default="metrics/value_loss.csv")
    run_stage("value", main, parser)
