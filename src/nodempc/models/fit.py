"""From split tables to trained, checkpointed models: one architecture, several seeds."""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute  # noqa: F401  (pa.compute)
import torch

from nodempc.data import DataError, plant_data, split_by_episode, to_windows
from nodempc.data.codec import Codec
from nodempc.data.plant_data import Episodes
from nodempc.models import MODELS, build_model, macs_per_step
from nodempc.models.training import TrainConfig, TrainResult, evaluate_loss, regular_steps, save_checkpoint, train_model, window_length
from nodempc.parallel import Executor
from nodempc.plants import get_plant
from nodempc.plants.settings import PlantSettings
from nodempc.seeding import seed_everything

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CodecConfig:
    features: str = "trig"
    target: str = "delta"
    action_input: str = "onehot"
    wrap_outputs: bool = True
    dt_input: bool = False  # set by fit_seeds for a discrete-time model on irregular data
    plant: str = "acrobot"


@dataclass
class SeedResult:
    seed: int
    path: Path
    result: TrainResult
    test_mse: dict[str, float]  # "all" and one entry per start distribution in the test split
    parameters: int
    macs_per_step: float  # multiply-accumulates of one prediction step, per sample


def _windows(table: pa.Table, length: int, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    windows = to_windows(table, length)
    if windows[0].shape[0] == 0:
        raise DataError(f"{what}: no trajectory window of {length} steps; collect longer episodes or shorten the window")
    return windows


@dataclass(frozen=True)
class _Job:
    """Everything one seed's training needs; picklable, so a worker process can run it."""

    k: int
    seed: int
    name: str
    arch: dict[str, Any]
    codec_cfg: CodecConfig
    cfg: TrainConfig
    train_w: tuple[np.ndarray, np.ndarray, np.ndarray]
    val_w: tuple[np.ndarray, np.ndarray, np.ndarray]
    test_w: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]
    one_step: np.ndarray
    one_step_dt: np.ndarray
    out_dir: Path
    device: str
    progress: bool
    init: dict[str, torch.Tensor] | None = None  # network weights to start from (a warm start; the codec is refitted)
    resample: bool = False  # train on a bootstrap resample of the training windows (an ensemble member)


def _test_windows(table: pa.Table | None, length: int) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Test windows overall and per start distribution (the ``start`` column); none without a test table."""
    if table is None:
        return {}
    out = {"all": _windows(table, length, "test split")}
    for kind in sorted(set(table["start"].to_pylist())):
        out[kind] = to_windows(table.filter(pa.compute.equal(table["start"], kind)), length)
    return {k: w for k, w in out.items() if len(w[0])}


def _fit_one(job: _Job) -> SeedResult:
    # One thread per training: the small matmuls gain little from two, and a fixed thread count
    # keeps CPU results identical however many seeds run side by side.
    torch.set_num_threads(1)
    device = torch.device(job.device)
    gen = seed_everything(job.seed)
    codec = Codec(**asdict(job.codec_cfg))
    codec.fit(job.one_step[:, 0], job.one_step[:, 1], job.one_step_dt)
    model = build_model(job.name, codec, **job.arch)
    if job.init is not None:
        model.load_state_dict({k: v for k, v in job.init.items() if not k.startswith("codec.") and ".codec." not in k}, strict=False)
    n_params = sum(p.numel() for p in model.parameters())
    train_w = job.train_w
    if job.resample:
        pick = np.random.default_rng(job.seed).integers(len(train_w[0]), size=len(train_w[0]))
        train_w = tuple(x[pick] for x in train_w)
    log.info("training %s seed %d: %d parameters, %d windows", job.name, job.seed, n_params, len(train_w[0]))
    res = train_model(f"{job.name}/seed{job.seed}", model, train_w, job.val_w, job.cfg, gen, device, progress=job.progress)
    test_mse = {}
    for kind, w in job.test_w.items():
        s, a, dts = regular_steps(w, res.model.dt)
        test_mse[kind] = evaluate_loss(res.model, torch.as_tensor(s, dtype=torch.float32, device=device), torch.as_tensor(a, device=device), False,
                                       dts=None if dts is None else torch.as_tensor(dts, dtype=torch.float32, device=device))
    path = job.out_dir / f"seed{job.k}.pt"
    meta = {"seed": job.seed, "train": asdict(job.cfg), "test_mse": test_mse, "best_iteration": res.best_iteration}
    res.model = res.model.cpu()
    save_checkpoint(path, job.name, res.model, job.arch, meta)
    log.info("%s seed %d: test MSE %.3g (best iteration %d) in %.1f s -> %s",
             job.name, job.seed, test_mse.get("all", float("nan")), res.best_iteration, res.seconds, path)
    sample = torch.as_tensor(job.one_step[:64, 0], dtype=torch.float32)
    macs = macs_per_step(res.model, sample, torch.zeros(len(sample), dtype=torch.long))  # at the model's own step
    return SeedResult(job.seed, path, res, test_mse, n_params, macs)


def fit_seeds(
    name: str,
    arch: dict[str, Any],
    codec_cfg: CodecConfig,
    cfg: TrainConfig,
    train_table: pa.Table,
    test_table: pa.Table | None,
    val_fraction: float,
    seeds: list[int],
    out_dir: str | Path,
    device: torch.device,
    gru_window: int,
    workers: int = 1,
    progress: bool = True,
    *,
    val_table: pa.Table | None = None,
    init: list[dict[str, torch.Tensor]] | None = None,
    resample: bool = False,
) -> list[SeedResult]:
    """Train ``name`` once per seed on the same data; save ``out_dir/seed<k>.pt`` for each.

    The validation episodes (``val_fraction`` of the training episodes, or ``val_table`` where given: episodes
    the caller keeps apart) pick the best checkpoint; the test table (optional) gives ``test_mse``, the
    standardised one-step (teacher-forced) MSE. With ``workers`` > 1, seeds train in that many processes
    at once (CPU only); results are identical.

    ``init``: each seed's network weights to start from (a warm start: the codec is refitted to the data);
    ``resample``: each seed trains on its own bootstrap resample of the training windows (ensemble members).
    """
    length = window_length(name, cfg.rollout_steps, gru_window)
    if init is not None and len(init) != len(seeds):
        raise ValueError(f"init: {len(init)} weight sets for {len(seeds)} seeds")
    fit_part, val_part = (train_table, val_table) if val_table is not None else split_by_episode(train_table, val_fraction, seeds[0])
    one_step = to_windows(fit_part, 1)
    if not MODELS[name].continuous_time and not np.all(train_table["dt"].to_numpy() == MODELS[name].dt):
        # Irregular steps: a discrete-time model takes each transition's dt as an input (the NODE integrates over it).
        codec_cfg = replace(codec_cfg, dt_input=True)
        log.info("%s: the training data hold irregular steps: dt is an input", name)
    return fit_windows(name, arch, codec_cfg, cfg, _windows(fit_part, length, "train split"), _windows(val_part, length, "validation split"),
                       _test_windows(test_table, length), one_step[0], one_step[2][:, 0], seeds, out_dir, device, workers, progress,
                       init=init, resample=resample)


def fit_windows(
    name: str,
    arch: dict[str, Any],
    codec_cfg: CodecConfig,
    cfg: TrainConfig,
    train_w: tuple[np.ndarray, np.ndarray, np.ndarray],
    val_w: tuple[np.ndarray, np.ndarray, np.ndarray],
    test_w: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    one_step: np.ndarray,
    one_step_dt: np.ndarray,
    seeds: list[int],
    out_dir: str | Path,
    device: torch.device,
    workers: int = 1,
    progress: bool = True,
    *,
    init: list[dict[str, torch.Tensor]] | None = None,
    resample: bool = False,
) -> list[SeedResult]:
    """``fit_seeds`` from windows already cut: (states (N, L + 1, D), actions (N, L), steps (N, L)) for training and
    validation, test windows by start distribution, and the (N, 2, D) one-step pairs (with their (N,) steps) whose
    statistics normalise the codec. The cross-plant study cuts its own (nodempc.studies.plants)."""
    common = {
        "name": name, "arch": arch, "codec_cfg": codec_cfg, "cfg": cfg, "train_w": train_w, "val_w": val_w, "test_w": test_w,
        "one_step": one_step,  # (N, 2, D): normalisation statistics from training data only
        "one_step_dt": one_step_dt,
        "out_dir": Path(out_dir), "device": str(device),
    }
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    on_cpu = device.type == "cpu"
    ex = Executor(max(1, min(workers, len(seeds))) if on_cpu else 1, pin=on_cpu)
    here = ex.here or not on_cpu  # a GPU trains in this process; the CPU with the train stage's pinned kernels
    jobs = [_Job(k=k, seed=seed, progress=progress and here, init=None if init is None else init[k], resample=resample, **common)
            for k, seed in enumerate(seeds)]
    if not on_cpu:
        return [_fit_one(job) for job in jobs]
    if not here:
        log.info("training %d seeds of %s in %d worker processes", len(seeds), name, ex.jobs)
    with ex:
        return ex.map(_fit_one, jobs, desc=f"train {name} seeds")


def summarize(results: list[SeedResult], cfg: TrainConfig, device: torch.device) -> dict[str, Any]:
    """metrics/train/<model>.json: test MSE over seeds (overall and per start distribution), size and cost.

    Deterministic given the params: the seconds training took are in ``timing`` (metrics/timings/).
    """
    test = np.array([r.test_mse["all"] for r in results])
    kinds = [k for k in results[0].test_mse if k != "all"]
    return {
        "test_mse": float(test.mean()),
        "test_mse_std": float(test.std(ddof=1)) if len(test) > 1 else 0.0,
        "test_mse_per_seed": test.tolist(),
        **{f"test_mse_{kind}": float(np.mean([r.test_mse[kind] for r in results])) for kind in kinds},
        "iterations": cfg.iterations,
        "parameters": results[0].parameters,
        "macs_per_step": results[0].macs_per_step,
        "seeds": [r.seed for r in results],
        "best_iteration": [r.result.best_iteration for r in results],
        "best_val_loss": [r.result.best_val_loss for r in results],
        "device": str(device),
    }


def timing(results: list[SeedResult]) -> dict[str, Any]:
    """Wall-clock seconds of each seed's training (not a DVC output: see nodempc.tracking.timings)."""
    return {"train_seconds": sum(r.result.seconds for r in results), "train_seconds_per_seed": [r.result.seconds for r in results]}


def curve_table(curves: list[list[tuple[int, float]]], column: str) -> tuple[list[str], list[list[Any]]]:
    """Per-seed curves [(iteration, value)] -> CSV header and rows: iteration, mean over seeds, each seed."""
    header = ["iteration", column, *[f"{column}_seed{k}" for k in range(len(curves))]]
    rows = [[row[0][0], float(np.mean([v for _, v in row])), *[v for _, v in row]] for row in zip(*curves, strict=True)]
    return header, rows


def plant_arch(name: str, s: PlantSettings, plant_name: str) -> dict[str, Any]:
    """Another plant's model constructor arguments: ``s.arch[name]``, the GRU's window, the NODE's step (the plant's)."""
    arch = dict(s.arch.get(name, {}))
    if name == "gru":
        arch["window"] = s.window
    if name == "node":
        arch["dt"] = get_plant(plant_name).DT
    return arch


def fit_plant(name: str, plant_name: str, s: PlantSettings, train: Episodes, test: Episodes, seeds: list[int], split_seed: int,
              out_dir: str | Path, workers: int = 1, progress: bool = False) -> list[SeedResult]:
    """Another plant's model ``name``, once per seed, on its training episodes (``s.val_fraction`` of them, drawn with
    ``split_seed``, pick the checkpoint), tested on ``test``: the root pipeline's train stage and the cross-plant study
    both call this."""
    plant = get_plant(plant_name)
    kept, val = plant_data.split(train, s.val_fraction, split_seed)
    one = plant_data.windows(kept, 1, plant.DT)
    codec_cfg = CodecConfig(action_input="continuous" if plant.ACTION_KIND == "continuous" else "onehot", plant=plant.NAME)
    length = s.window if name == "gru" else 1
    cfg = TrainConfig(iterations=s.iterations, batch_size=s.batch_size, lr=s.lr, eval_every=max(1, s.iterations // 10),
                      log_every=max(1, s.iterations // 100))
    return fit_windows(name, plant_arch(name, s, plant_name), codec_cfg, cfg, plant_data.windows(kept, length, plant.DT),
                       plant_data.windows(val, length, plant.DT), {"all": plant_data.windows(test, length, plant.DT)},
                       np.stack([one[0][:, 0], one[0][:, 1]], 1), one[2][:, 0], seeds, out_dir, torch.device("cpu"), workers=workers,
                       progress=progress)
