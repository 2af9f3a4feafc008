"""The cross-plant study: the pipeline's models and planner on Pendulum-v1, CartPole-v1 and MountainCar-v0.

For each plant (``nodempc.plants``), the same steps as the root pipeline runs for Acrobot:

* collect: episodes of random actions (uniform over the plant's actions or its torque box) from a mixture of
  Gymnasium's reset and a coverage box, through the plant's batched dynamics (``env.step`` to ~1e-12,
  tests/test_plants.py), each ended at the plant's termination; split by episode into training and held-out;
* train: GRU, MLP and NODE (the mechanical prior: every plant here is mechanical) once per model seed, with the
  pipeline's trainer (``models.fit.fit_windows``) on the plant's codec (its angles, its actions);
* mpc: the oracle (the plant's own dynamics, ``PlantDynamics``) and every learned model seed plan with the same
  sampling planner (categorical CEM, or ``GaussianCEM`` for Pendulum's torque) and cost (``planning.plant_goals``)
  on the same evaluation episodes of the real Gymnasium environment (paired); ``success_rate`` is the plant's own
  success test, and each learned model is held to the oracle and the NODE to the MLP and GRU over model seeds
  (``episodes.compare_entries`` on minus the return: seed-level tests, Holm, TOST);
* horizon: open-loop prediction along the oracle's evaluation trajectories (the states control visits), on their
  own actions, from every ``predict_every``-th step; the valid horizon is when the largest position error first
  passes ``threshold`` of that position's range (Acrobot's 0.5 rad is 0.08 of its 2 pi), compared at seed level
  (``horizon.compare_models``, the NODE against each other model).

Acrobot's row is the root pipeline's own (``metrics/mpc.json``, ``metrics/horizon.json``): the study reads it, it does
not rerun it. Settings are ``PlantSettings`` per plant, overridden by ``presets/studies.yaml``'s ``plants.study`` (one
place, validated as the params are); ``presets/results/plants.json`` is the summary, with its provenance.

    python -m nodempc.studies.plants run [--jobs 2] [--quick] [--plants pendulum cartpole]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import torch
import yaml

from nodempc import provenance
from nodempc.evaluation.horizon import compare_models, valid_horizon
from nodempc.io import write_json
from nodempc.models.fit import CodecConfig, fit_windows
from nodempc.models.training import TrainConfig, load_checkpoint
from nodempc.planning.episodes import Episode, compare_entries, latency, run_episodes, summarize_seeds
from nodempc.planning.mpc import ModelDynamics, MPCController, PlantDynamics
from nodempc.planning.optimizers import CEM, GaussianCEM
from nodempc.planning.plant_goals import COSTS, KNOWS, SUCCESS
from nodempc.plants import get_plant

ENTRY = "src/nodempc/studies/plants.py"
SUMMARY = Path("presets/results/plants.json")
CACHE = Path("data/plants")
PLANT_NAMES = ("pendulum", "cartpole", "mountain_car")
MODELS = ("gru", "mlp", "node")
REFERENCE = "oracle"

# Published scores of RL Baselines3 Zoo, as issue 29 quotes them: plant -> (agent, mean return, env transitions it
# trained on); None where the issue names none (CartPole's 500 is the cap, which several of the zoo's agents reach).
RL_ZOO: dict[str, tuple[str | None, float, int | None]] = {
    "pendulum": ("TD3", -151.9, 20_000),
    "cartpole": (None, 500.0, None),
    "mountain_car": ("DQN", -100.8, 120_000),
    "acrobot": ("QR-DQN", -69.1, None),
}
RL_ZOO_ALSO: dict[str, list[tuple[str | None, float, int | None]]] = {"pendulum": [("SAC", -157.0, 20_000)]}


@dataclass(frozen=True)
class PlantSettings:
    """One plant's data, training, planning and prediction settings (``plants.study.<plant>`` overrides them)."""

    episodes: int  # random-action episodes collected (training and held-out)
    episode_length: int  # [steps] at most (an episode ends at termination)
    reset_fraction: float  # of the episodes from env.reset's distribution; the others uniform over the coverage box
    cover: tuple[float, ...]  # (STATE_DIM,) half-widths of the coverage box, centred on zero
    iterations: int
    planner: dict[str, Any]  # horizon, samples, iterations, elite_fraction, smoothing, prob_floor (discrete) or init_std, min_std, beta
    predict_steps: int  # [steps] of open-loop prediction from each start
    test_fraction: float = 0.2
    val_fraction: float = 0.1
    batch_size: int = 256
    lr: float = 3e-3
    window: int = 8  # the GRU's training window; it reads window - 1 observed steps before each plan and prediction
    predict_every: int = 10  # [steps] between prediction starts along each oracle episode
    threshold: float = 0.08  # of each position's range: the valid horizon's error bound
    arch: dict[str, dict[str, Any]] = field(default_factory=lambda: {
        "gru": {"hidden_size": 64, "head": [64]}, "mlp": {"hidden": [128, 128]}, "node": {"hidden": [128, 128]}})


_DISCRETE = {"samples": 50, "iterations": 3, "elite_fraction": 0.2, "smoothing": 0.7, "prob_floor": 0.02}
DEFAULTS: dict[str, PlantSettings] = {
    "pendulum": PlantSettings(episodes=250, episode_length=40, reset_fraction=0.5, cover=(np.pi, 8.0), iterations=4000,
                              planner={"horizon": 30, "samples": 100, "iterations": 4, "elite_fraction": 0.1, "smoothing": 0.8,
                                       "init_std": 1.0, "min_std": 0.05, "beta": 0.0},
                              predict_steps=100),
    "cartpole": PlantSettings(episodes=1000, episode_length=50, reset_fraction=0.5, cover=(2.0, 1.5, 0.2, 1.5), iterations=4000,
                              planner={"horizon": 20, **_DISCRETE}, predict_steps=100),
    "mountain_car": PlantSettings(episodes=250, episode_length=100, reset_fraction=0.3, cover=(0.9, 0.07), iterations=4000,
                                  planner={"horizon": 40, **_DISCRETE}, predict_steps=100),
}
_OFFSET = {"pendulum": 0.0, "cartpole": 0.0, "mountain_car": -0.3}  # centre of the coverage box's first coordinate (the valley)


@dataclass(frozen=True)
class StudyConfig:
    """What the study runs (``presets/studies.yaml``'s ``plants.study`` overrides these and each plant's settings)."""

    plants: tuple[str, ...] = PLANT_NAMES
    models: tuple[str, ...] = MODELS
    seeds: int = 3
    episodes: int = 20  # evaluation episodes per controller (the mpc stage's seeds: seed + i)
    episode_seed: int = 1000
    data_seed: int = 0
    settings: dict[str, PlantSettings] = field(default_factory=lambda: dict(DEFAULTS))


def _check(cfg: StudyConfig, where: str) -> None:
    for p in cfg.plants:
        if p not in DEFAULTS:
            raise SystemExit(f"{where}.plants: unknown plant {p!r}; choose from {list(DEFAULTS)} (acrobot is the root pipeline's)")
    for m in cfg.models:
        if m not in MODELS:
            raise SystemExit(f"{where}.models: unknown model {m!r}; choose from {list(MODELS)}")
    for k in ("seeds", "episodes"):
        if getattr(cfg, k) < 1:
            raise SystemExit(f"{where}.{k}: must be >= 1, got {getattr(cfg, k)}")
    for name, s in cfg.settings.items():
        plant = get_plant(name)
        at = f"{where}.{name}"
        for k in ("episodes", "episode_length", "iterations", "predict_steps", "batch_size", "window", "predict_every"):
            if not isinstance(getattr(s, k), int) or getattr(s, k) < 1:
                raise SystemExit(f"{at}.{k}: must be a whole number >= 1, got {getattr(s, k)!r}")
        for k in ("reset_fraction", "test_fraction", "val_fraction"):
            if not 0 <= getattr(s, k) < 1 or (k != "reset_fraction" and getattr(s, k) == 0):
                raise SystemExit(f"{at}.{k}: must lie in (0, 1), got {getattr(s, k)!r}")
        if len(s.cover) != plant.STATE_DIM or any(c <= 0 for c in s.cover):
            raise SystemExit(f"{at}.cover: {plant.STATE_DIM} positive half-widths ({', '.join(plant.STATE_NAMES)}), got {list(s.cover)}")
        if not 0 < s.threshold <= 1 or s.lr <= 0:
            raise SystemExit(f"{at}: threshold must lie in (0, 1] and lr be positive")
        need = {"horizon", "samples", "iterations", "elite_fraction", "smoothing"}
        need |= {"init_std", "min_std", "beta"} if plant.ACTION_KIND == "continuous" else {"prob_floor"}
        if set(s.planner) != need:
            raise SystemExit(f"{at}.planner: needs exactly {sorted(need)}, got {sorted(s.planner)}")
        if s.episode_length < s.window:
            raise SystemExit(f"{at}.episode_length: {s.episode_length} is shorter than the GRU's window {s.window}")


def load_config(studies: Path = Path("presets/studies.yaml"), quick: bool = False) -> StudyConfig:
    """The study's settings: defaults, then ``plants.study`` of ``studies`` (unknown keys are an error naming them)."""
    spec = (yaml.safe_load(studies.read_text()) or {}).get("plants", {}).get("study", {}) if studies.is_file() else {}
    where = f"{studies}: plants.study"
    top = {f.name for f in fields(StudyConfig)} - {"settings"}
    unknown = sorted(set(spec) - top - set(DEFAULTS))
    if unknown:
        raise SystemExit(f"{where}: unknown keys {unknown}; known: {sorted(top | set(DEFAULTS))}")
    settings = dict(DEFAULTS)
    known = {f.name for f in fields(PlantSettings)}
    for name in DEFAULTS:
        over = spec.get(name) or {}
        bad = sorted(set(over) - known)
        if bad:
            raise SystemExit(f"{where}.{name}: unknown keys {bad}; known: {sorted(known)}")
        merged = {k: ({**getattr(DEFAULTS[name], k), **v} if k in ("planner", "arch") else tuple(v) if isinstance(v, list) else v)
                  for k, v in over.items()}
        settings[name] = replace(DEFAULTS[name], **merged)
    cfg = StudyConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in spec.items() if k in top}, settings=settings)
    _check(cfg, where)
    if quick:  # a smoke run: minutes, never the reported numbers
        small = {n: replace(s, episodes=min(s.episodes, 60), iterations=200, predict_steps=min(s.predict_steps, 40),
                            planner={**s.planner, "samples": 20, "iterations": 2}) for n, s in settings.items()}
        cfg = replace(cfg, seeds=1, episodes=2, settings=small)
    return cfg


# -- collect and split ------------------------------------------------------------------------------------------

@dataclass
class Episodes:
    """Random-action episodes of one plant: states (T_i + 1, D), actions (T_i,), and where each started."""

    states: list[np.ndarray]
    actions: list[np.ndarray]
    starts: list[str]

    def subset(self, idx: Sequence[int]) -> Episodes:
        return Episodes([self.states[i] for i in idx], [self.actions[i] for i in idx], [self.starts[i] for i in idx])

    @property
    def transitions(self) -> int:
        return int(sum(len(a) for a in self.actions))


def collect(plant: ModuleType, s: PlantSettings, seed: int) -> Episodes:
    """``s.episodes`` episodes of uniform random actions through the plant's batched dynamics, each ended at its
    termination (the terminating step included) or after ``s.episode_length`` steps. Deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    n_reset = round(s.reset_fraction * s.episodes)
    centre = np.zeros(plant.STATE_DIM)
    centre[0] = _OFFSET[plant.NAME]
    cover = np.asarray(s.cover)
    starts = np.concatenate([plant.reset_states(rng, n_reset),
                             rng.uniform(np.maximum(centre - cover, plant.STATE_LOW), np.minimum(centre + cover, plant.STATE_HIGH),
                                         size=(s.episodes - n_reset, plant.STATE_DIM))])
    kinds = ["reset"] * n_reset + ["cover"] * (s.episodes - n_reset)
    if plant.ACTION_KIND == "continuous":
        actions = rng.uniform(plant.ACTION_LOW, plant.ACTION_HIGH, size=(s.episodes, s.episode_length))
    else:
        actions = rng.integers(0, plant.N_ACTIONS, size=(s.episodes, s.episode_length))
    states = np.empty((s.episodes, s.episode_length + 1, plant.STATE_DIM))
    states[:, 0] = plant.wrap_and_clip(starts)
    for t in range(s.episode_length):
        states[:, t + 1] = plant.wrap_and_clip(plant.step(states[:, t], actions[:, t]))
    ended = plant.is_terminal(states[:, 1:])  # (E, L)
    length = np.where(ended.any(1), ended.argmax(1) + 1, s.episode_length)
    return Episodes([states[i, : length[i] + 1] for i in range(s.episodes)], [actions[i, : length[i]] for i in range(s.episodes)], kinds)


def split(episodes: Episodes, fraction: float, seed: int) -> tuple[Episodes, Episodes]:
    """(kept, held out): a seeded permutation of the episodes, ``fraction`` of them held out."""
    order = np.random.default_rng(seed).permutation(len(episodes.states))
    n_out = max(1, round(fraction * len(order)))
    return episodes.subset(sorted(order[n_out:])), episodes.subset(sorted(order[:n_out]))


def windows(episodes: Episodes, length: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every window of ``length`` transitions of every episode long enough: states (N, L + 1, D), actions (N, L), steps (N, L)."""
    s, a = [], []
    for states, actions in zip(episodes.states, episodes.actions, strict=True):
        for t in range(len(actions) - length + 1):
            s.append(states[t : t + length + 1])
            a.append(actions[t : t + length])
    if not s:
        raise SystemExit(f"no episode holds a window of {length} steps: collect longer episodes")
    actions_arr = np.array(a)
    return np.array(s), actions_arr, np.full(actions_arr.shape, dt)


# -- workers ----------------------------------------------------------------------------------------------------

def _init_worker() -> None:
    torch.set_num_threads(1)


def _window_length(name: str, s: PlantSettings) -> int:
    return s.window if name == "gru" else 1


def _arch(name: str, s: PlantSettings, plant: ModuleType) -> dict[str, Any]:
    arch = dict(s.arch.get(name, {}))
    if name == "gru":
        arch["window"] = s.window
    if name == "node":
        arch["dt"] = plant.DT
    return arch


def train_plant(plant: ModuleType, cfg: StudyConfig, s: PlantSettings, train: Episodes, test: Episodes, out: Path,
                jobs: int) -> list[dict[str, Any]]:
    """Every model's seeds on the plant's training episodes; returns one record per (model, seed)."""
    kept, val = split(train, s.val_fraction, cfg.data_seed + 1)
    one = windows(kept, 1, plant.DT)
    codec_cfg = CodecConfig(action_input="continuous" if plant.ACTION_KIND == "continuous" else "onehot", plant=plant.NAME)
    records = []
    for name in cfg.models:
        length = _window_length(name, s)
        train_cfg = TrainConfig(iterations=s.iterations, batch_size=s.batch_size, lr=s.lr, eval_every=max(1, s.iterations // 10),
                                log_every=max(1, s.iterations // 100))
        seeds = [cfg.data_seed + k for k in range(cfg.seeds)]
        results = fit_windows(name, _arch(name, s, plant), codec_cfg, train_cfg, windows(kept, length, plant.DT), windows(val, length, plant.DT),
                              {"all": windows(test, length, plant.DT)}, np.stack([one[0][:, 0], one[0][:, 1]], 1), one[2][:, 0], seeds,
                              out / name, torch.device("cpu"), workers=jobs, progress=False)
        records += [{"model": name, "seed": r.seed, "path": str(r.path), "best_iteration": r.result.best_iteration,
                     "best_val_loss": r.result.best_val_loss, "test_mse": r.test_mse["all"], "train_seconds": r.result.seconds,
                     "parameters": r.parameters, "val_curve": r.result.val_curve} for r in results]
    return records


def _controller(plant: ModuleType, s: PlantSettings, model_path: str | None) -> MPCController:
    p = s.planner
    if plant.ACTION_KIND == "continuous":
        optimizer: Any = GaussianCEM(p["samples"], p["iterations"], p["elite_fraction"], p["smoothing"], plant.ACTION_LOW, plant.ACTION_HIGH,
                                     init_std=p["init_std"], min_std=p["min_std"], beta=p["beta"])
    else:
        optimizer = CEM(p["samples"], p["iterations"], p["elite_fraction"], p["smoothing"], p["prob_floor"])
    context = 0
    if model_path is None:
        dynamics: Any = PlantDynamics(plant)
    else:
        model = load_checkpoint(model_path)[0]
        dynamics = ModelDynamics(model)  # (no fused form for these plants: model.rollout, measured in the summary's ms_per_plan)
        context = s.window - 1 if model.recurrent else 0
    return MPCController(dynamics, COSTS[plant.NAME], optimizer, p["horizon"], context=context, n_actions=max(plant.N_ACTIONS, 1))


def control_one(args: tuple[str, PlantSettings, str, int, str | None, list[int]]) -> dict[str, Any]:
    """One controller (the oracle, or one model seed) on the evaluation episodes of the plant's real environment."""
    plant_name, s, name, seed, model_path, episode_seeds = args
    plant = get_plant(plant_name)
    controller = _controller(plant, s, model_path)
    tic = time.perf_counter()
    eps = run_episodes(controller, episode_seeds, max_steps=plant.MAX_EPISODE_STEPS, plant=plant)
    return {"model": name, "seed": seed, "episodes": eps, "seconds": time.perf_counter() - tic, **latency(eps)}


def prediction_starts(episodes: Sequence[Episode], context: int, steps: int, every: int) -> list[tuple[int, int]]:
    """(episode, step) starts every ``every`` steps with ``context`` observed steps before and ``steps`` after."""
    return [(i, t) for i, e in enumerate(episodes) for t in range(context, e.steps - steps + 1, every)]


@torch.inference_mode()
def position_errors(plant: ModuleType, model_path: str, episodes: Sequence[Episode], starts: Sequence[tuple[int, int]], context: int,
                    steps: int) -> np.ndarray:
    """(N, steps + 1) the largest position error (each over its range; angles wrapped) of open-loop prediction on the
    episodes' own actions; a recurrent model first reads the ``context`` steps before each start."""
    model = load_checkpoint(model_path)[0]
    x0 = torch.tensor(np.array([episodes[i].states[t] for i, t in starts]), dtype=torch.float32)
    adtype = torch.float32 if plant.ACTION_KIND == "continuous" else torch.int64
    acts = torch.tensor(np.array([episodes[i].actions[t : t + steps] for i, t in starts]), dtype=adtype)
    hidden = None
    if model.recurrent and context:
        hist_s = torch.tensor(np.array([episodes[i].states[t - context : t] for i, t in starts]), dtype=torch.float32)
        hist_a = torch.tensor(np.array([episodes[i].actions[t - context : t] for i, t in starts]), dtype=adtype)
        hidden = model.filter(hist_s, hist_a)
    pred = model.rollout(x0, acts, hidden).double().numpy()  # (N, steps, D)
    true = np.array([episodes[i].states[t + 1 : t + steps + 1] for i, t in starts])
    pos = list(plant.POSITIONS)
    diff = pred[..., pos] - true[..., pos]
    for j, p in enumerate(pos):
        if p in plant.ANGLES:
            diff[..., j] = np.remainder(diff[..., j] + np.pi, 2 * np.pi) - np.pi
    scaled = np.abs(diff) / (plant.STATE_HIGH[pos] - plant.STATE_LOW[pos])
    return np.concatenate([np.zeros((len(starts), 1)), scaled.max(-1)], 1)


def predict_one(args: tuple[str, PlantSettings, str, int, str, list[Episode]]) -> dict[str, Any]:
    plant_name, s, name, seed, model_path, episodes = args
    plant = get_plant(plant_name)
    context = s.window - 1
    starts = prediction_starts(episodes, context, s.predict_steps, s.predict_every)
    err = position_errors(plant, model_path, episodes, starts, context, s.predict_steps)
    vh = valid_horizon(err, s.threshold)
    return {"model": name, "seed": seed, "valid_horizon": vh.tolist(), "valid_horizon_s": float(np.median(vh)) * plant.DT,
            "censored": float(np.mean(vh >= s.predict_steps)), "starts": len(starts)}


# -- the study --------------------------------------------------------------------------------------------------

class _Serial:
    """``ProcessPoolExecutor``'s ``map`` in this process (``--jobs 1``: no workers to start)."""

    def __enter__(self) -> _Serial:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def map(self, fn: Any, items: Any) -> Any:
        return map(fn, items)


def pool(jobs: int) -> ProcessPoolExecutor | _Serial:
    if jobs <= 1:
        _init_worker()  # one torch thread, as each worker has: the same numbers for any --jobs
        return _Serial()
    return ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker)


def run_plant(name: str, cfg: StudyConfig, params: dict[str, Any], jobs: int, folder: Path) -> dict[str, Any]:
    """Collect, train, control and predict on one plant; returns its section of the summary."""
    plant, s = get_plant(name), cfg.settings[name]
    tic = time.perf_counter()
    data = collect(plant, s, cfg.data_seed)
    train, test = split(data, s.test_fraction, cfg.data_seed)
    trained = train_plant(plant, cfg, s, train, test, folder / name, jobs)
    t_train = time.perf_counter() - tic
    episode_seeds = [cfg.episode_seed + i for i in range(cfg.episodes)]
    jobs_list = [(name, s, REFERENCE, 0, None, episode_seeds)] + [(name, s, r["model"], r["seed"], r["path"], episode_seeds) for r in trained]
    with pool(jobs) as workers:
        controls = list(workers.map(control_one, jobs_list))
        t_control = time.perf_counter() - tic - t_train
        oracle_eps = controls[0]["episodes"]
        preds = list(workers.map(predict_one, [(name, s, r["model"], r["seed"], r["path"], oracle_eps) for r in trained]))
    st = params["stats"]
    control: dict[str, Any] = {}
    for m in (REFERENCE, *cfg.models):
        rows = sorted((c for c in controls if c["model"] == m), key=lambda c: c["seed"])
        entry = summarize_seeds([r["episodes"] for r in rows], None if m == REFERENCE else [r["seed"] for r in rows], success=SUCCESS[name])
        entry["outcomes"]["cost"] = [[-r for r in row] for row in entry["outcomes"]["return"]]  # minus the return: lower is better
        entry["seeds"] = entry.pop("model_seeds")
        entry["knows"] = "physics" if m == REFERENCE else KNOWS[name]
        entry["seconds"] = float(sum(r["seconds"] for r in rows))
        entry["ms_per_plan"] = float(np.median([r["ms_per_plan"] for r in rows]))
        control[m] = entry
    compare_entries(control, list(control), REFERENCE, list(cfg.models), "node", figure="cost", margin_fraction=st["equivalence_margin"],
                    alpha=st["alpha"], resamples=st["bootstrap"], seed=0)
    horizons = {m: np.array([p["valid_horizon"] for p in sorted((q for q in preds if q["model"] == m), key=lambda q: q["seed"])])
                for m in cfg.models}
    horizon = {m: {"valid_horizon_steps": float(np.median(h, 1).mean()), "valid_horizon_s": float(np.median(h, 1).mean()) * plant.DT,
                   "valid_horizon_s_per_seed": (np.median(h, 1) * plant.DT).tolist(), "censored": float(np.mean(h >= s.predict_steps)),
                   "starts": int(h.shape[1]), "seeds": int(h.shape[0])} for m, h in horizons.items()}
    vs_node = compare_models({"oracle_trajectories": horizons}, "node", margin_fraction=st["equivalence_margin"], alpha=st["alpha"],
                             resamples=st["bootstrap"], seed=0) if "node" in horizons and len(horizons) > 1 else {}
    training = [{k: r[k] for k in ("model", "seed", "best_iteration", "best_val_loss", "test_mse", "train_seconds", "parameters")} for r in trained]
    return {"control": control, "horizon": horizon, "horizon_vs_node": vs_node.get("oracle_trajectories", {}), "training": training,
            "data": {"episodes": len(data.states), "transitions": data.transitions, "train_transitions": train.transitions,
                     "test_transitions": test.transitions, "terminated_episodes": int(sum(len(a) < s.episode_length for a in data.actions))},
            "seconds": {"collect_and_train": t_train, "control": t_control, "total": time.perf_counter() - tic},
            "curves": {f"{r['model']}/seed{r['seed']}": r["val_curve"] for r in trained}}


def acrobot_row(metrics: Path = Path("metrics")) -> dict[str, Any]:
    """Acrobot's entries from the root pipeline's own files (the default params' ``dvc repro``), not rerun here."""
    mpc = json.loads((metrics / "mpc.json").read_text())
    hz = json.loads((metrics / "horizon.json").read_text())
    keep = ("success_rate", "success_rate_ci95", "mean_return", "mean_return_ci95", "mean_steps", "mean_steps_ci95", "knows", "episodes")
    control = {}
    for key, e in mpc.items():
        name, _, cost = key.partition("@")
        if name in (REFERENCE, *MODELS) and cost in ("", "value"):
            control[key] = {**{k: e[k] for k in keep if k in e}, "seeds": e.get("model_seeds", 1)}
    horizon = {m: {"valid_horizon_s": hz[m]["energy_bounded"]["valid_horizon"] * 0.2, "set": "energy_bounded"} for m in MODELS if m in hz}
    return {"control": control, "horizon": horizon, "source": ["metrics/mpc.json", "metrics/horizon.json"]}


def targets(summary: dict[str, Any], plants: Sequence[str]) -> dict[str, Any]:
    """The issue's targets per plant: every controller's success >= 95%, Pendulum's return >= -160, the learned models
    within 10% of the oracle's return (steps where the return counts them)."""
    out: dict[str, Any] = {}
    for p in plants:
        c = summary[p]
        oracle = c[REFERENCE]
        rows = {}
        for m, e in c.items():
            gap = abs(e["mean_return"] - oracle["mean_return"]) / max(abs(oracle["mean_return"]), 1e-9)
            rows[m] = {"success_rate": e["success_rate"], "success_met": e["success_rate"] >= 0.95, "mean_return": e["mean_return"],
                       "return_gap_to_oracle": gap if m != REFERENCE else 0.0, "within_10pct": bool(gap <= 0.10)}
            if p == "pendulum":
                rows[m]["return_met"] = e["mean_return"] >= -160.0
        out[p] = rows
    return out


def run(cfg: StudyConfig, params: dict[str, Any], jobs: int, out: Path = SUMMARY, folder: Path = CACHE) -> dict[str, Any]:
    """Every plant of ``cfg``, then the summary ``out`` (those plants only, beside Acrobot's row)."""
    tic = time.perf_counter()
    sections = {}
    for name in cfg.plants:
        print(f"plants: {name} ...", flush=True)
        sections[name] = run_plant(name, cfg, params, jobs, folder)
        print(f"plants: {name} done in {sections[name]['seconds']['total']:.0f} s", flush=True)
    summary: dict[str, Any] = {name: sec["control"] for name, sec in sections.items()}
    summary["acrobot"] = acrobot_row()["control"]
    summary["horizon"] = {name: sec["horizon"] for name, sec in sections.items()} | {"acrobot": acrobot_row()["horizon"]}
    summary["horizon_vs_node"] = {name: sec["horizon_vs_node"] for name, sec in sections.items()}
    summary["data"] = {name: sec["data"] for name, sec in sections.items()}
    summary["training"] = {name: sec["training"] for name, sec in sections.items()}
    summary["seconds"] = {name: sec["seconds"] for name, sec in sections.items()} | {"total": time.perf_counter() - tic}
    summary["rl_zoo"] = {p: [{"agent": a, "mean_return": r, "transitions": n} for a, r, n in [RL_ZOO[p], *RL_ZOO_ALSO.get(p, [])]]
                         for p in RL_ZOO}
    summary["targets"] = targets(summary, cfg.plants)
    summary["acrobot_source"] = acrobot_row()["source"]
    summary["provenance"] = provenance.record(ENTRY, {"study": _jsonable(asdict(cfg)), "stats": params["stats"]})
    write_json(out, summary)
    log_run(params, cfg, sections, out)
    return summary


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    return float(x) if isinstance(x, np.floating) else x


def log_run(params: dict[str, Any], cfg: StudyConfig, sections: dict[str, Any], out: Path) -> None:
    """The study in MLflow: one run (tag ``nodempc.study: plants``) with a child run per plant (tag ``nodempc.plant``), its
    controllers' success and return, its valid horizons, and a grandchild per trained model with its validation curve."""
    from nodempc import tracking

    with tracking.stage_run("plants", params, run_name="plants study", tags={"nodempc.study": "plants"}) as run:
        run.log_params({"plants.plants": list(cfg.plants), "plants.models": list(cfg.models), "plants.seeds": cfg.seeds,
                        "plants.episodes": cfg.episodes})
        for name, sec in sections.items():
            with run.child(f"plant {name}", {"nodempc.plant": name}) as child:
                child.log_params({f"plants.{name}.{k}": v for k, v in asdict(cfg.settings[name]).items()})
                for m, e in sec["control"].items():
                    child.log_metrics({f"plants/{m}/success_rate": e["success_rate"], f"plants/{m}/mean_return": e["mean_return"],
                                       f"plants/{m}/mean_steps": e["mean_steps"]})
                for m, h in sec["horizon"].items():
                    child.log_metrics({f"plants/{m}/valid_horizon_s": h["valid_horizon_s"]})
                for key, curve in sec["curves"].items():
                    model, _, seed = key.partition("/seed")
                    with child.child(f"{name} {model} seed {seed}", {"nodempc.plant": name, "nodempc.model": model, "nodempc.seed": seed}) as g:
                        for it, loss in curve:
                            g.log_metrics({"train/val_loss": loss}, step=it)
        run.log_artifact(out)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m nodempc.studies.plants", description=__doc__.split("\n")[0])
    parser.add_argument("command", choices=["run"])
    parser.add_argument("--jobs", type=int, default=2, help="processes (one torch thread each)")
    parser.add_argument("--quick", action="store_true", help="a smoke run (1 seed, 200 iterations, 2 episodes) into --out")
    parser.add_argument("--plants", nargs="+", default=None, help="a subset of the study's plants")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    from nodempc.config import load_params

    params = load_params("params.yaml").model_dump(mode="json")
    cfg = load_config(quick=args.quick)
    if args.plants:
        cfg = replace(cfg, plants=tuple(args.plants))
        _check(cfg, "--plants")
    out = args.out or (CACHE / "quick.json" if args.quick else SUMMARY)
    summary = run(cfg, params, args.jobs, out, CACHE / ("quick" if args.quick else "models"))
    print(json.dumps(summary["targets"], indent=1))


if __name__ == "__main__":
    main()
