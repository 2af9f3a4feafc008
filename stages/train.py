"""Stage train@<model>: train one transition model with several seeds on the split data."""

import _env  # noqa: F401

# isort: split
from nodempc import kernels

kernels.pin()  # before torch computes anything: the same weights on every x86-64 CPU (src/nodempc/kernels.py)

# isort: split
import argparse
import logging
import os
import shutil
from dataclasses import asdict
from pathlib import Path

from nodempc import tracking
from nodempc.cli import run_stage
from nodempc.config import Params, ParamsError, flatten
from nodempc.data import read_table
from nodempc.io import write_csv, write_json
from nodempc.models.fit import CodecConfig, curve_table, fit_seeds, summarize, timing
from nodempc.models.training import TrainConfig
from nodempc.seeding import resolve_device
from nodempc.tracking import registry, timings

log = logging.getLogger("nodempc.train")


def main(params: Params, args: argparse.Namespace) -> None:
    name, common = args.model, params.train.common
    if name not in params.models:
        raise ParamsError(f"train: model {name!r} is not in models {list(params.models)}")
    model_params = getattr(params.train, name)
    arch = model_params.model_dump(exclude={"optimizer", "lr"})
    overrides = {k: getattr(model_params, k) for k in ("optimizer", "lr") if getattr(model_params, k) is not None}
    gru_window = arch["window"] if name == "gru" else 1
    train_table, test_table = read_table(args.train), read_table(args.test)
    device = resolve_device(common.device)
    cfg_keys = TrainConfig.__dataclass_fields__
    cfg = TrainConfig(**{**{k: v for k, v in common.model_dump().items() if k in cfg_keys}, **overrides})
    codec = CodecConfig(common.features, common.target, common.action_input, common.wrap_outputs)
    seeds = [params.seed + k for k in range(common.seeds)]
    tmp_dir = Path(args.out).with_name(f".{Path(args.out).name}.tmp")
    shutil.rmtree(tmp_dir, ignore_errors=True)
    with tracking.stage_run("train", params.model_dump(), run_name=f"train@{name}", tags={"nodempc.model": name}) as run:
        run.log_params(flatten({"model": name, "seed": params.seed, "train": {"common": common.model_dump(), name: arch}, "effective": asdict(cfg)}))
        run.set_tags({"nodempc.device": str(device)})
        run.log_datasets({args.train: "training", args.test: "evaluation"})
        try:
            results = fit_seeds(
                name, arch, codec, cfg, train_table, test_table, common.val_fraction, seeds, tmp_dir, device, gru_window, common.workers
            )
        except BaseException:
            shutil.rmtree(tmp_dir, ignore_errors=True)  # never leave half a model folder behind
            raise
        # Publish the model folder only once every seed has trained (the old one stays until then).
        shutil.rmtree(args.out, ignore_errors=True)
        tmp_dir.rename(args.out)
        for k, r in enumerate(results):  # the curves, step by step, in batches (one sqlite call per 1000 points)
            for it, loss in r.result.curve:
                run.log_metrics({f"seed{k}/train/loss": loss}, step=it)
            for it, loss in r.result.val_curve:
                run.log_metrics({f"seed{k}/train/val_loss": loss}, step=it)
        metrics = summarize(results, cfg, device)
        write_json(args.metrics, metrics)
        val_path = Path(args.curve).with_name(f"{name}_val.csv")
        write_csv(args.curve, *curve_table([r.result.curve for r in results], "loss"))
        write_csv(val_path, *curve_table([r.result.val_curve for r in results], "val_loss"))
        seconds = timing(results)
        timings.record(f"train@{name}", seconds)
        run.log_metrics({f"train/{k}": v for k, v in {**metrics, **seconds}.items() if isinstance(v, int | float)})
        for path in (args.metrics, args.curve, val_path):
            run.log_artifact(path)
        for r in results:
            run.log_artifact(Path(args.out) / r.path.name, "model")
        tags = {"nodempc.pipeline": tracking.pipeline_key(params.model_dump()), "nodempc.dvc_experiment": os.environ.get("DVC_EXP_NAME", ""),
                "nodempc.run_id": run.run_id}
        registry.log_and_register(run.run_id, name, [Path(args.out) / r.path.name for r in results], [r.seed for r in results],
                                  [r.result.best_val_loss for r in results], tags)
        log.info("read %s, %s; wrote %s and %s", args.train, args.test, args.out, args.metrics)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--model", required=True, help="one of params.yaml's models")
    parser.add_argument("--train", default="data/split/train.parquet")
    parser.add_argument("--test", default="data/split/test.parquet")
    parser.add_argument("--out", default=None, help="model folder (default: data/models/<model>)")
    parser.add_argument("--metrics", default=None, help="default: metrics/train/<model>.json")
    parser.add_argument("--curve", default=None, help="default: metrics/train/<model>_loss.csv")
    args_ = parser.parse_known_args()[0]
    for key, default in (("out", "data/models/{}"), ("metrics", "metrics/train/{}.json"), ("curve", "metrics/train/{}_loss.csv")):
        if getattr(args_, key) is None:
            parser.set_defaults(**{key: default.format(args_.model)})
    run_stage("train", main, parser)
