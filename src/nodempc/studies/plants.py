"""The cross-plant study: the pipeline's models and planner on Pendulum-v1, CartPole-v1 and MountainCar-v0.

For each plant (``nodempc.plants``), the steps the root pipeline's stages run under ``plant: <name>`` (the same library
functions: ``data.plant_data``, ``models.fit.fit_plant``, ``planning.plant_control``, ``evaluation.plant_horizon``),
in one process pool instead of one DVC run per plant:

* collect: episodes of random actions (uniform over the plant's actions or its torque box) from a mixture of
  Gymnasium's reset and a coverage box, through the plant's batched dynamics (``env.step`` to ~1e-12,
  tests/test_plants.py), each ended at the plant's termination; split by episode into training and held-out;
* train: GRU, MLP and NODE (the mechanical prior: every plant here is mechanical), and the NODE without the prior
  (``node_free``: its field outputs every rate; it separates the prior from the continuous-time integration), once per model seed, with the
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
not rerun it. Each plant's settings are the pipeline's: ``plants.settings.DEFAULTS`` with params.yaml's ``plants.<plant>``
(one place, validated as the params are); ``presets/studies.yaml``'s ``plants.study`` sets only the study's seeds,
episodes, plants and models. ``presets/results/plants.json`` is the summary, with its provenance.

    python -m nodempc.studies.plants run [--jobs 2] [--quick] [--plants pendulum cartpole]
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from nodempc import provenance
from nodempc.config import Params
from nodempc.data import plant_data
from nodempc.evaluation.horizon import compare_models
from nodempc.evaluation.plant_horizon import by_model, horizon_rows, oracle_episodes, predict_one
from nodempc.io import write_json
from nodempc.models.fit import SeedResult, fit_plant
from nodempc.planning.episodes import compare_entries
from nodempc.planning.plant_control import REFERENCE, control_one, run_all, summarize_controls
from nodempc.plants import get_plant
from nodempc.plants.settings import DEFAULTS, PlantSettings, as_dict
from nodempc.studies import logs

log = logging.getLogger(__name__)

ENTRY = "src/nodempc/studies/plants.py"
SUMMARY = Path("presets/results/plants.json")
CACHE = Path("data/plants")
PLANT_NAMES = ("pendulum", "cartpole", "mountain_car")
MODELS = ("gru", "mlp", "node", "node_free")
PIPELINE_MODELS = ("gru", "mlp", "node")  # the pipeline's; ``node_free`` is this study's: the NODE with mechanical_prior false
FREE = "node_free"

# Published scores of RL Baselines3 Zoo: its benchmark.md, table "Performance of trained agents" (one run per agent,
# as its note says; rows td3 and sac Pendulum-v1, dqn MountainCar-v0, qrdqn Acrobot-v1, the mean return rounded to a
# tenth): plant -> (agent, mean return, env transitions it trained on); None for CartPole, whose 500 is the cap that
# several of the table's agents reach.
RL_ZOO: dict[str, tuple[str | None, float, int | None]] = {
    "pendulum": ("TD3", -151.9, 20_000),
    "cartpole": (None, 500.0, None),
    "mountain_car": ("DQN", -100.8, 120_000),
    "acrobot": ("QR-DQN", -69.1, None),
}
RL_ZOO_ALSO: dict[str, list[tuple[str | None, float, int | None]]] = {"pendulum": [("SAC", -157.0, 20_000)]}


@dataclass(frozen=True)
class StudyConfig:
    """What the study runs: its plants and models, the model seeds and evaluation episodes (``presets/studies.yaml``'s
    ``plants.study`` overrides these), and each plant's settings (params.yaml's ``plants.<plant>``, as the pipeline's)."""

    plants: tuple[str, ...] = PLANT_NAMES
    models: tuple[str, ...] = MODELS
    seeds: int = 3
    episodes: int = 20  # evaluation episodes per controller (the mpc stage's: mpc.episodes)
    episode_seed: int = 1000  # mpc.seed
    data_seed: int = 0  # seed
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


def load_config(params: Params, studies: Path = Path("presets/studies.yaml"), quick: bool = False) -> StudyConfig:
    """The study's settings: the pipeline's (``params``: its seeds, episodes and ``plants.<plant>`` settings), then
    ``plants.study`` of ``studies`` (unknown keys are an error naming them; a plant's settings belong in params.yaml)."""
    spec = (yaml.safe_load(studies.read_text()) or {}).get("plants", {}).get("study", {}) if studies.is_file() else {}
    where = f"{studies}: plants.study"
    top = {f.name for f in fields(StudyConfig)} - {"settings"}
    unknown = sorted(set(spec) - top)
    if unknown:
        hint = " (a plant's settings are params.yaml's plants.<plant>)" if set(unknown) & set(DEFAULTS) else ""
        raise SystemExit(f"{where}: unknown keys {unknown}; known: {sorted(top)}{hint}")
    base = StudyConfig(episodes=params.mpc.episodes, episode_seed=params.mpc.seed, data_seed=params.seed,
                       settings={name: params.plant_settings(name) for name in DEFAULTS})
    cfg = replace(base, **{k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()})
    _check(cfg, where)
    if quick:  # a smoke run: minutes, never the reported numbers
        small = {n: replace(s, episodes=min(s.episodes, 60), iterations=200, predict_steps=min(s.predict_steps, 40),
                            planner={**s.planner, "samples": 20, "iterations": 2}) for n, s in cfg.settings.items()}
        cfg = replace(cfg, seeds=1, episodes=2, settings=small)
    return cfg


def _record(name: str, r: SeedResult) -> dict[str, Any]:
    return {"model": name, "seed": r.seed, "path": str(r.path), "best_iteration": r.result.best_iteration,
            "best_val_loss": r.result.best_val_loss, "test_mse": r.test_mse["all"], "train_seconds": r.result.seconds,
            "parameters": r.parameters, "val_curve": r.result.val_curve}


def train_one(args: tuple[str, str, PlantSettings, plant_data.Episodes, plant_data.Episodes, int, int, Path]) -> dict[str, Any]:
    """One model seed, as the train stage trains it (``fit_plant``, in a process with pinned kernels: ``run_all``)."""
    model, plant_name, s, train, test, seed, split_seed, out = args
    if model == FREE:  # the NODE of the same settings, its mechanical prior off
        s = replace(s, arch={**s.arch, "node": {**s.arch.get("node", {}), "mechanical_prior": False}})
    return _record(model, fit_plant("node" if model == FREE else model, plant_name, s, train, test, [seed], split_seed, out)[0])


def run_plant(name: str, cfg: StudyConfig, params: dict[str, Any], jobs: int, folder: Path) -> dict[str, Any]:
    """Collect, train, control and predict on one plant, as the pipeline's stages do under ``plant: <name>``; returns
    its section of the summary."""
    plant, s = get_plant(name), cfg.settings[name]
    tic = time.perf_counter()
    data = plant_data.collect(plant, s, cfg.data_seed)
    train, test = plant_data.split(data, s.test_fraction, cfg.data_seed)
    seeds = [cfg.data_seed + k for k in range(cfg.seeds)]
    items = [(m, name, s, train, test, seed, cfg.data_seed + 1, folder / name / m / f"seed{seed}") for m in cfg.models for seed in seeds]
    trained = run_all(train_one, items, jobs, pin_kernels=True, desc=f"{name}: train")
    t_train = time.perf_counter() - tic
    episode_seeds = [cfg.episode_seed + i for i in range(cfg.episodes)]
    jobs_list = [(name, s, REFERENCE, 0, None, episode_seeds)] + [(name, s, r["model"], r["seed"], r["path"], episode_seeds) for r in trained]
    controls = run_all(control_one, jobs_list, jobs, desc=f"{name}: control")
    t_control = time.perf_counter() - tic - t_train
    same = (s.predict_seed, s.predict_episodes) == (cfg.episode_seed, cfg.episodes)  # the oracle's evaluation episodes, as by default
    oracle_eps = controls[0]["episodes"] if same else oracle_episodes(name, s)
    preds = run_all(predict_one, [(name, s, r["model"], r["seed"], r["path"], oracle_eps) for r in trained], jobs, desc=f"{name}: predict")
    st = params["stats"]
    control = summarize_controls(name, controls, (REFERENCE, *cfg.models))
    compare_entries(control, list(control), REFERENCE, list(cfg.models), "node", figure="cost", margin_fraction=st["equivalence_margin"],
                    alpha=st["alpha"], resamples=st["bootstrap"], seed=0)
    horizons = by_model(preds, cfg.models)
    vs_node = compare_models({"oracle_trajectories": horizons}, "node", margin_fraction=st["equivalence_margin"], alpha=st["alpha"],
                             resamples=st["bootstrap"], seed=0) if "node" in horizons and len(horizons) > 1 else {}
    training = [{k: r[k] for k in ("model", "seed", "best_iteration", "best_val_loss", "test_mse", "train_seconds", "parameters")} for r in trained]
    return {"control": control, "horizon": horizon_rows(name, s, horizons), "horizon_vs_node": vs_node.get("oracle_trajectories", {}),
            "training": training,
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
        if name in (REFERENCE, *PIPELINE_MODELS) and cost in ("", "value"):
            control[key] = {**{k: e[k] for k in keep if k in e}, "seeds": e.get("model_seeds", 1)}
    horizon = {m: {"valid_horizon_s": hz[m]["energy_bounded"]["valid_horizon"] * 0.2, "set": "energy_bounded"} for m in PIPELINE_MODELS
               if m in hz}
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
        log.info("%s ...", name)
        sections[name] = run_plant(name, cfg, params, jobs, folder)
        log.info("%s done in %.0f s", name, sections[name]["seconds"]["total"])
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
                child.log_params({f"plants.{name}.{k}": v for k, v in as_dict(cfg.settings[name]).items()})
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
    logs("plants")
    from nodempc.config import load_params

    params_model = load_params("params.yaml")
    params = params_model.model_dump(mode="json")
    cfg = load_config(params_model, quick=args.quick)
    if args.plants:
        cfg = replace(cfg, plants=tuple(args.plants))
        _check(cfg, "--plants")
    out = args.out or (CACHE / "quick.json" if args.quick else SUMMARY)
    summary = run(cfg, params, args.jobs, out, CACHE / ("quick" if args.quick else "models"))
    print(json.dumps(summary["targets"], indent=1))


if __name__ == "__main__":
    main()
