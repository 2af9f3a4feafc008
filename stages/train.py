"""Stage train@<model>: train one transition model with several seeds on the split data (under partial observation,
an observation-history model on the observations: ``train_history``)."""

import _env  # noqa: F401

# isort: split
from nodempc import kernels

kernels.pin()  # before torch computes anything: the same weights on every x86-64 CPU (src/nodempc/kernels.py)

# isort: split
import argparse
import logging
import os
import shutil
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from nodempc import tracking
from nodempc.cli import run_stage
from nodempc.config import Params, ParamsError, flatten
from nodempc.data import observation_dim, observed_trajectories, plant_data, read_table
from nodempc.io import write_csv, write_json
from nodempc.models.belief_fit import fit_seeds as fit_history_seeds
from nodempc.models.belief_training import BeliefTrainConfig, save_belief
from nodempc.models.fit import CodecConfig, curve_table, fit_plant, fit_seeds, plant_arch, summarize, timing
from nodempc.models.training import TrainConfig
from nodempc.plants import get_plant
from nodempc.plants.settings import as_dict
from nodempc.seeding import resolve_device
from nodempc.tracking import registry, timings
from nodempc.tracking.runs import StageRun

log = logging.getLogger("nodempc.train")


def main(params: Params, args: argparse.Namespace) -> None:
    name, common = args.model, params.train.common
    if name not in params.models:
        raise ParamsError(f"train: model {name!r} is not in models {list(params.models)}")
    if params.plant != "acrobot":
        return train_plant(params, args)
    if params.observe.partial:
        return train_history(params, args)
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
    with tracking.stage_run("train", params.model_dump(), run_name=f"train@{name}", tags={"nodempc.model": name}) as run:
        run.log_params(flatten({"model": name, "seed": params.seed, "train": {"common": common.model_dump(), name: arch}, "effective": asdict(cfg)}))
        run.set_tags({"nodempc.device": str(device)})
        run.log_datasets({args.train: "training", args.test: "evaluation"})
        results = publish(args.out, lambda tmp_dir: fit_seeds(name, arch, codec, cfg, train_table, test_table, common.val_fraction, seeds,
                                                              tmp_dir, device, gru_window, common.workers))
        log_results(run, args, name, results, summarize(results, cfg, device))
        tags = {"nodempc.pipeline": tracking.pipeline_key(params.model_dump()), "nodempc.dvc_experiment": os.environ.get("DVC_EXP_NAME", ""),
                "nodempc.run_id": run.run_id}
        registry.log_and_register(run.run_id, name, [Path(args.out) / r.path.name for r in results], [r.seed for r in results],
                                  [r.result.best_val_loss for r in results], tags)
        log.info("read %s, %s; wrote %s and %s", args.train, args.test, args.out, args.metrics)


def publish(out: str, fit: Callable[[Path], list]) -> list:
    """``fit`` writes every seed's model into a temporary folder beside ``out``; the folder replaces ``out`` only once
    every seed has trained (the old one stays until then), and is removed if training fails: never half a model folder."""
    tmp_dir = Path(out).with_name(f".{Path(out).name}.tmp")
    shutil.rmtree(tmp_dir, ignore_errors=True)
    tmp_dir.mkdir(parents=True)
    try:
        results = fit(tmp_dir)
    except BaseException:
        shutil.rmtree(tmp_dir, ignore_errors=True)
        raise
    shutil.rmtree(out, ignore_errors=True)
    tmp_dir.rename(out)
    return results


def log_results(run: StageRun, args: argparse.Namespace, name: str, results: list, metrics: dict) -> None:
    """The metrics file, the curves, the timings, and each seed's model file, to their paths and to the run."""
    write_json(args.metrics, metrics)
    val_path = log_curves(run, args, name, [r.result.curve for r in results], [r.result.val_curve for r in results])
    seconds = timing(results)
    timings.record(f"train@{name}", seconds)
    run.log_metrics({f"train/{k}": v for k, v in {**metrics, **seconds}.items() if isinstance(v, int | float)})
    for path in (args.metrics, args.curve, val_path):
        run.log_artifact(path)
    for r in results:
        run.log_artifact(Path(args.out) / r.path.name, "model")


def log_curves(run: StageRun, args: argparse.Namespace, name: str, curves: list, val_curves: list) -> Path:
    """Every seed's training and validation curves, step by step, to the run (batched: one sqlite call per 1000 points)
    and to ``args.curve`` and its ``<model>_val.csv`` sibling; returns the latter's path."""
    for k, (curve, val_curve) in enumerate(zip(curves, val_curves, strict=True)):
        for it, loss in curve:
            run.log_metrics({f"seed{k}/train/loss": loss}, step=it)
        for it, loss in val_curve:
            run.log_metrics({f"seed{k}/train/val_loss": loss}, step=it)
    val_path = Path(args.curve).with_name(f"{name}_val.csv")
    write_csv(args.curve, *curve_table(curves, "loss"))
    write_csv(val_path, *curve_table(val_curves, "val_loss"))
    return val_path


def history_arch(params: Params, name: str) -> dict:
    """An observation-history model's constructor arguments from params: its section of ``train`` and ``observe.context``."""
    section = getattr(params.train, name).model_dump(exclude={"optimizer", "lr"})
    if name == "gru":
        section = {k: section[k] for k in ("hidden_size", "head", "activation")}  # the window is observe.context.gru's
    return {**section, "context": params.observe.context_of(name)}


def train_history(params: Params, args: argparse.Namespace) -> None:
    """Partial observation: train an observation-history model (gru, latent_ode, mlp_stack) per seed on the training
    split's observations (no state column is read), its checkpoint picked on held-out training episodes."""
    name, common, obs = args.model, params.train.common, params.observe
    table = read_table(args.train)
    dim = observation_dim(table)
    if dim != obs.model().dim:
        raise ParamsError(f"observe: {args.train} holds {dim or 'no'}-channel observations, observe.kind {obs.kind!r} has {obs.model().dim}; "
                          "rerun collect (dvc repro)")
    episodes = observed_trajectories(table)
    model_params = getattr(params.train, name)
    arch = history_arch(params, name)
    cfg = BeliefTrainConfig(iterations=common.iterations, batch=obs.batch_size, lr=model_params.lr or common.lr, grad_clip=common.grad_clip or 1e9,
                            horizon=obs.horizon, copies=1, val_fraction=common.val_fraction, eval_every=min(common.eval_every, common.iterations))
    seeds = [params.seed + k for k in range(common.seeds)]

    def fit(tmp_dir: Path) -> list:
        results = fit_history_seeds([(name, dim, arch, episodes, common.val_fraction, cfg, s, params.seed) for s in seeds], common.workers)
        for k, r in enumerate(results):
            meta = {"best_iteration": r.best_iteration, "best_val_loss": r.best_val_loss, "seed": seeds[k], "observe": obs.model().name}
            save_belief(tmp_dir / f"seed{k}.pt", name, obs.kind, r.model, arch, meta)
        return results

    with tracking.stage_run("train", params.model_dump(), run_name=f"train@{name}", tags={"nodempc.model": name}) as run:
        run.log_params(flatten({"model": name, "seed": params.seed, "train": {"common": common.model_dump(), name: arch},
                                "observe": obs.model_dump(), "effective": asdict(cfg)}))
        run.log_datasets({args.train: "training"})
        results = publish(args.out, fit)
        val = [r.best_val_loss for r in results]
        metrics = {"observe": obs.model().name, "best_val_loss": float(sum(val) / len(val)), "best_val_loss_per_seed": val,
                   "best_iteration_per_seed": [r.best_iteration for r in results], "iterations": cfg.iterations,
                   "parameters": sum(p.numel() for p in results[0].model.parameters())}
        write_json(args.metrics, metrics)
        val_path = log_curves(run, args, name, [r.curve for r in results], [r.val_curve for r in results])
        timings.record(f"train@{name}", {"train_seconds": sum(r.seconds for r in results), "train_seconds_per_seed": [r.seconds for r in results]})
        run.log_metrics({"train/best_val_loss": metrics["best_val_loss"]})
        for path in (args.metrics, args.curve, val_path):
            run.log_artifact(path)
        for k in range(len(results)):
            run.log_artifact(Path(args.out) / f"seed{k}.pt", "model")
        # (not registered: the registry's pyfunc models take states; these take observation histories)
        log.info("read %s; wrote %s and %s", args.train, args.out, args.metrics)


def train_plant(params: Params, args: argparse.Namespace) -> None:
    """Another plant: the model's seeds (``seed + k``, ``train.common.seeds`` of them) on its training episodes with its
    settings (``plants.<plant>``: iterations, batch, lr, the GRU's window, ``arch``), on the CPU (``models.fit.fit_plant``)."""
    name, common = args.model, params.train.common
    plant, s = get_plant(params.plant), params.plant_settings()
    train, _ = plant_data.from_table(plant_data.read(args.train, plant), plant)
    test, _ = plant_data.from_table(plant_data.read(args.test, plant), plant)
    seeds = [params.seed + k for k in range(common.seeds)]
    with tracking.stage_run("train", params.model_dump(), run_name=f"train@{name}", tags={"nodempc.model": name}) as run:
        run.log_params(flatten({"model": name, "seed": params.seed, "plant": params.plant, "seeds": common.seeds,
                                "plants": {params.plant: as_dict(s)}, "arch": plant_arch(name, s, params.plant)}))
        run.set_tags({"nodempc.device": "cpu"})
        run.log_datasets({args.train: "training", args.test: "evaluation"})
        results = publish(args.out, lambda tmp_dir: fit_plant(name, params.plant, s, train, test, seeds, params.seed + 1, tmp_dir,
                                                              workers=common.workers))
        test_mse = [r.test_mse["all"] for r in results]
        metrics = {"plant": params.plant, "test_mse": float(sum(test_mse) / len(test_mse)), "test_mse_per_seed": test_mse,
                   "iterations": s.iterations, "parameters": results[0].parameters, "macs_per_step": results[0].macs_per_step,
                   "seeds": [r.seed for r in results], "best_iteration": [r.result.best_iteration for r in results],
                   "best_val_loss": [r.result.best_val_loss for r in results], "device": "cpu"}
        log_results(run, args, name, results, metrics)
        # (not registered: the registry's pyfunc models take Acrobot's states)
        log.info("%s: read %s, %s; wrote %s and %s", params.plant, args.train, args.test, args.out, args.metrics)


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
