"""The hidden-state study: control from the angles alone, from noisy and from missing observations.

Each observation kind (``state``, ``angles``) trains every observation-history model (``gru``, ``latent_ode``,
``mlp_stack``: nodempc.models.belief) once per model seed on the pipeline's training episodes
(``data/split/train.parquet``) observed through ``nodempc.observation``, the ``angles`` models on copies with
random drop rates and angle noise (nodempc.models.belief_training), so that one model serves every condition; the
``estimator`` (the true dynamics with a least-squares state estimate) needs no training. Then, per condition
``<kind>[-drop<p>][-noise<std>]``:

* prediction: open-loop prediction of the observations of the held-out episodes (``data/split/test.parquet``) from a
  history window, scored on the true angles (nodempc.evaluation.belief_horizon): the valid horizon of each model seed,
  the latent ODE against the others at seed level (``evaluation.horizon.compare_models``);
* control: ``BeliefMPC`` on Acrobot-v1's evaluation episodes (the mpc stage's seeds, the same observation draws for
  every controller and model seed), the cost reading predicted angles only (``knows: shaping``) under every condition,
  ``state`` included; each entry is ``episodes.summarize_seeds`` and the learned ones are compared with the estimator
  (``episodes.compare_entries``: seed-level tests, Holm, TOST).

Settings come from ``presets/studies.yaml`` (entry ``observe``, key ``study``), the planner from params.yaml's
``mpc.planner`` and the statistics from its ``stats``. Models are cached under ``data/observe/`` by a digest of their
settings; the summary ``presets/results/observe.json`` records its provenance.

    python -m nodempc.studies.observe run [--jobs 2] [--quick]   # train what is missing, evaluate, write the summary
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from nodempc import kernels, parallel, provenance
from nodempc.data.table import read_table
from nodempc.evaluation.belief_horizon import (
    angle_errors,
    belief_trace,
    horizon_summary,
    observed_test,
    prediction_starts,
    start_kinds,
)
from nodempc.evaluation.horizon import compare_models, valid_horizon
from nodempc.io import write_json
from nodempc.models.belief_training import (
    BELIEF_MODELS,
    REFERENCE,
    BeliefTrainConfig,
    build_belief_model,
    load_belief,
    observe_episodes,
    save_belief,
    train_belief,
    trajectories,
)
from nodempc.observation import DIMS, KINDS, ObservationModel, Observed
from nodempc.planning.belief_mpc import KNOWS, BeliefMPC
from nodempc.planning.episodes import compare_entries, latency, run_episodes, summarize, summarize_seeds
from nodempc.planning.optimizers import CEM
from nodempc.plants import acrobot
from nodempc.seeding import seed_everything
from nodempc.studies import logs

ENTRY = "src/nodempc/studies/observe.py"
SUMMARY = Path("presets/results/observe.json")
CACHE = Path("data/observe")
MODELS = ("gru", "latent_ode", "mlp_stack")


@dataclass(frozen=True)
class StudyConfig:
    """What the study trains and evaluates (``presets/studies.yaml``'s ``observe.study`` overrides these)."""

    kinds: tuple[str, ...] = ("state", "angles")
    models: tuple[str, ...] = MODELS
    seeds: int = 3
    iterations: int = 6000
    # Adam's learning rate, the same for every model: chosen from {1e-3, 3e-3} by the validation loss of held-out training
    # episodes after 1,000 iterations on angles (benchmarks/observe_lr.py -> benchmarks/observe_lr.json), never on the test
    # episodes or the evaluation's
    lr: float = 3e-3
    copies: int = 4
    drop_max: float = 0.7  # angles models: each copy's drop probability is uniform in [0, drop_max]
    noise_max: float = 0.05  # [rad] and half the copies' angle-noise std uniform in [0, noise_max]
    arch: dict[str, dict[str, Any]] = field(default_factory=lambda: {
        "gru": {"context": 16}, "latent_ode": {"context": 16}, "mlp_stack": {"context": 4}, "estimator": {"context": 8}})
    predict_conditions: tuple[str, ...] = (
        "state", "angles", "angles-noise0.02", "angles-noise0.05", "angles-drop0.3", "angles-drop0.3-noise0.02", "angles-drop0.3-noise0.05",
        "angles-drop0.6", "angles-drop0.6-noise0.02", "angles-drop0.6-noise0.05")
    control_conditions: tuple[str, ...] = ("state", "angles", "angles-drop0.3", "angles-drop0.6", "angles-noise0.02")
    predict_steps: int = 60  # [steps] predicted from each start: 12 s, long enough that few starts stay valid throughout
    predict_every: int = 5
    predict_start: str = "energy_bounded"  # the held-out episodes predicted from: their start distribution (the pipeline's hard set)
    episodes: int = 20
    observation_seed: int = 7  # the observation draws' base seed (noise and gaps), the same for every controller
    speed_scale: float = 40.0

    def kind_models(self) -> list[tuple[str, str, int]]:
        return [(k, m, s) for k in self.kinds for m in self.models for s in range(self.seeds)]


def load_config(studies: Path = Path("presets/studies.yaml"), quick: bool = False) -> StudyConfig:
    spec = (yaml.safe_load(studies.read_text()) or {}).get("observe", {}).get("study", {}) if studies.is_file() else {}
    known = set(StudyConfig.__dataclass_fields__)
    unknown = sorted(set(spec) - known)
    if unknown:
        raise SystemExit(f"{studies}: observe.study: unknown keys {unknown}; known: {sorted(known)}")
    cfg = StudyConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()})
    _check(cfg, f"{studies}: observe.study")
    if quick:  # a smoke run: minutes, not hours; never the reported numbers
        cfg = replace(cfg, seeds=1, iterations=200, episodes=2, control_conditions=("angles",), predict_conditions=("angles", "angles-drop0.6"))
    return cfg


def _check(cfg: StudyConfig, where: str) -> None:
    """Raise SystemExit naming the first bad setting of ``cfg``."""
    bad = [k for k in cfg.kinds if k not in KINDS] or [m for m in cfg.models if m not in BELIEF_MODELS]
    if bad:
        raise SystemExit(f"{where}: unknown kind or model {bad[0]!r}; kinds {list(KINDS)}, models {sorted(BELIEF_MODELS)}")
    for key in ("seeds", "iterations", "copies", "episodes", "predict_steps", "predict_every"):
        if getattr(cfg, key) < 1:
            raise SystemExit(f"{where}.{key}: must be >= 1, got {getattr(cfg, key)}")
    if not (0.0 <= cfg.drop_max < 1.0 and cfg.noise_max >= 0.0 and cfg.lr > 0.0):
        raise SystemExit(f"{where}: drop_max in [0, 1), noise_max >= 0 and lr > 0 (got {cfg.drop_max}, {cfg.noise_max}, {cfg.lr})")
    for key in ("predict_conditions", "control_conditions"):
        for name in getattr(cfg, key):
            try:
                kind = ObservationModel.from_name(name).kind
            except ValueError as err:
                raise SystemExit(f"{where}.{key}: {err}") from None
            if kind not in cfg.kinds:
                raise SystemExit(f"{where}.{key}: {name!r} needs models trained on {kind!r}, not in kinds {list(cfg.kinds)}")


def _train_config(cfg: StudyConfig, kind: str) -> BeliefTrainConfig:
    aug = kind != "state"
    return BeliefTrainConfig(iterations=cfg.iterations, lr=cfg.lr, copies=cfg.copies, drop_max=cfg.drop_max if aug else 0.0,
                             noise_max=cfg.noise_max if aug else 0.0, eval_every=max(1, cfg.iterations // 12))


def digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


MODEL_CODE = ["src/nodempc/observation/model.py", "src/nodempc/models/base.py", "src/nodempc/models/belief.py", "src/nodempc/models/latent_ode.py",
              "src/nodempc/models/belief_training.py"]  # a cached model is reused only while these are unchanged


def model_path(cfg: StudyConfig, kind: str, name: str, seed: int, data_digest: str) -> Path:
    """The cache file of one trained model: keyed by its training settings, architecture, data and code."""
    key = {"train": asdict(_train_config(cfg, kind)), "arch": cfg.arch.get(name, {}), "data": data_digest,
           "code": provenance.digest(MODEL_CODE), "kernels": kernels.PINS if kernels.pinned() else "native"}
    return CACHE / kind / name / f"seed{seed}-{digest(key)}.pt"


def train_one(args: tuple[StudyConfig, str, str, int, str, str]) -> dict[str, Any]:
    """Train one (kind, model, seed) on the training split; returns its record."""
    cfg, kind, name, seed, train_path, data_digest = args
    path = model_path(cfg, kind, name, seed, data_digest)
    if path.is_file():
        return {"kind": kind, "model": name, "seed": seed, "path": str(path), "cached": True, **load_belief(path)[1]["meta"]}
    episodes = trajectories(read_table(train_path))
    rng = np.random.default_rng([seed, 99])
    val_idx = set(rng.permutation(len(episodes))[: max(1, round(0.1 * len(episodes)))].tolist())
    tc = _train_config(cfg, kind)
    length = min(len(a) for _, a in episodes)
    train = observe_episodes([e for i, e in enumerate(episodes) if i not in val_idx], kind, tc.copies, tc.drop_max, tc.noise_max, 1000 + seed, length)
    val = observe_episodes([e for i, e in enumerate(episodes) if i in val_idx], kind, tc.copies, tc.drop_max, tc.noise_max, 2000 + seed, length)
    gen = seed_everything(seed)
    model = build_belief_model(name, DIMS[kind], **cfg.arch.get(name, {}))
    result = train_belief(f"{kind}/{name}", model, train, val, tc, gen)
    meta = {"best_iteration": result.best_iteration, "best_val_loss": result.best_val_loss, "train_seconds": result.seconds,
            "val_curve": result.val_curve, "curve": result.curve}
    path.parent.mkdir(parents=True, exist_ok=True)
    save_belief(path, name, kind, model, cfg.arch.get(name, {}), meta)
    return {"kind": kind, "model": name, "seed": seed, "path": str(path), "cached": False, **meta}


def _load(cfg: StudyConfig, kind: str, name: str, seed: int, data_digest: str) -> Any:
    if name == REFERENCE:
        return build_belief_model(REFERENCE, DIMS[kind], **cfg.arch.get(REFERENCE, {}))
    return load_belief(model_path(cfg, kind, name, seed, data_digest))[0]


@functools.lru_cache(maxsize=2)
def _test_episodes(test_path: str, start: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """The held-out episodes that start from ``start``, read once per worker process."""
    table = read_table(test_path)
    episodes = [e for e, k in zip(trajectories(table), start_kinds(table), strict=True) if k == start]
    if not episodes:
        raise SystemExit(f"{test_path}: no held-out episode starts {start!r} (observe.study.predict_start)")
    return episodes


def _predict_one(args: tuple[StudyConfig, str, str, int, str, str, float]) -> dict[str, Any]:
    """One model seed's open-loop prediction under one condition; ``threshold`` [rad] is params' ``horizon.threshold``."""
    cfg, condition, name, seed, test_path, data_digest, threshold = args
    obs_model = ObservationModel.from_name(condition, cfg.observation_seed)
    episodes = _test_episodes(test_path, cfg.predict_start)
    context = max(int(a.get("context", 1)) for a in cfg.arch.values())
    starts = prediction_starts(episodes, context, cfg.predict_steps, cfg.predict_every)
    model = _load(cfg, obs_model.kind, name, seed, data_digest)
    err = angle_errors(model, episodes, observed_test(episodes, obs_model), starts, context, cfg.predict_steps)
    return {"condition": condition, "model": name, "seed": seed, "valid_horizon": valid_horizon(err, threshold).tolist(),
            **horizon_summary(err, threshold, model.dt, (0, 1, 5, 10, 20))}


def _control_one(args: tuple[StudyConfig, str, str, int, str, dict[str, Any], list[int]]) -> dict[str, Any]:
    cfg, condition, name, seed, data_digest, planner, episode_seeds = args
    obs_model = ObservationModel.from_name(condition, cfg.observation_seed)
    model = _load(cfg, obs_model.kind, name, seed, data_digest)
    optimizer = CEM(planner["samples"], planner["iterations"], planner["elite_fraction"], planner["smoothing"], planner["prob_floor"])
    controller = BeliefMPC(model, optimizer, planner["horizon"], planner["warm_start"], planner["keep_best"], speed_scale=cfg.speed_scale)
    tic = time.perf_counter()
    eps = run_episodes(Observed(controller, obs_model), episode_seeds)
    return {"condition": condition, "model": name, "seed": seed, "episodes": eps, "seconds": time.perf_counter() - tic,
            **latency(eps)}


def file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def run(cfg: StudyConfig, params: dict[str, Any], jobs: int, out: Path = SUMMARY, data: Path = Path("data/split")) -> dict[str, Any]:
    """Train what is missing, evaluate prediction and control, write the summary ``out``; returns it."""
    train_path, test_path = data / "train.parquet", data / "test.parquet"
    for p in (train_path, test_path):
        read_table(p)  # a missing or corrupt split stops here, naming the file
    data_digest = digest([file_digest(train_path), file_digest(test_path)])
    tic = time.perf_counter()
    trained = parallel.map(train_one, [(cfg, k, m, s, str(train_path), data_digest) for k, m, s in cfg.kind_models()], jobs, pin=True,
                           desc="observe: train")  # the train stage's pinned kernels
    seeded = lambda name: range(1) if name == REFERENCE else range(cfg.seeds)  # noqa: E731
    everyone = [*cfg.models, REFERENCE]
    threshold = params["horizon"]["threshold"]
    mpc = params["mpc"]
    episode_seeds = [mpc["seed"] + i for i in range(cfg.episodes)]
    with parallel.Executor(jobs) as workers:  # prediction and control on the native kernels, as their stages
        preds = workers.map(_predict_one, [(cfg, c, m, s, str(test_path), data_digest, threshold) for c in cfg.predict_conditions
                                           for m in everyone for s in seeded(m)], desc="observe: predict")
        controls = workers.map(_control_one, [(cfg, c, m, s, data_digest, mpc["planner"], episode_seeds) for c in cfg.control_conditions
                                              for m in everyone for s in seeded(m)], desc="observe: control")
    summary = summarize_study(cfg, params, trained, preds, controls)
    summary["seconds"] = time.perf_counter() - tic
    summary["provenance"] = provenance.record(ENTRY, {"study": asdict(cfg), "planner": params["mpc"]["planner"], "stats": params["stats"],
                                                      "threshold": params["horizon"]["threshold"],
                                                      "data": {"train": str(train_path), "test": str(test_path), "digest": data_digest}})
    write_json(out, summary)
    _figures(cfg, summary, test_path, data_digest, out.parent)
    log_run(params, cfg, summary, trained, [out, out.parent / "observe.png", out.parent / "observe-belief.png"])
    return summary


def log_run(params: dict[str, Any], cfg: StudyConfig, summary: dict[str, Any], trained: Sequence[dict[str, Any]], files: Sequence[Path]) -> None:
    """The study in MLflow: one run (tag ``nodempc.study: observe``, under the pipeline execution of these params) with the
    settings, each condition's control figures, the summary and figures as artifacts, a child run per trained model
    with its validation curve, and every model registered as a pyfunc that takes observation histories
    (``nodempc.tracking.pyfuncs``: ``nodempc-observe-<kind>-<model>``, one version per seed)."""
    from nodempc import tracking
    from nodempc.tracking.pyfuncs import HISTORY_CODE, Entry, history_example, register

    with tracking.stage_run("observe", params, run_name="observe study", tags={"nodempc.study": "observe"}) as run:
        run.log_params({f"observe.{k}": v for k, v in asdict(cfg).items()})
        for c in cfg.control_conditions:
            for m, e in summary.get(c, {}).items():
                if "success_rate" in e:
                    run.log_metrics({f"observe/{c}/{m}/{k}": e[k] for k in ("success_rate", "mean_steps") if e.get(k) is not None})
        for f in files:
            if Path(f).is_file():
                run.log_artifact(f)
        for r in trained:
            with run.child(f"{r['kind']}/{r['model']} seed {r['seed']}", {"nodempc.model": r["model"], "nodempc.seed": str(r["seed"]),
                                                                          "nodempc.observe": r["kind"]}) as child:
                for it, loss in r.get("val_curve", []):
                    child.log_metrics({"observe/val_loss": loss}, step=it)
        register(run.run_id, [Entry(f"nodempc-observe-{r['kind']}-{r['model']}", f"observe-{r['kind']}-{r['model']}-seed{r['seed']}",
                                    HISTORY_CODE, {"checkpoint": r["path"]}, history_example(DIMS[r["kind"]]),
                                    {"nodempc.seed": str(r["seed"]), "nodempc.model": r["model"], "nodempc.observe": r["kind"],
                                     "nodempc.val_loss": f"{r['best_val_loss']:.6g}"}) for r in trained])


def summarize_study(cfg: StudyConfig, params: dict[str, Any], trained: Sequence[dict[str, Any]], preds: Sequence[dict[str, Any]],
                    controls: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """observe.json: {condition: {controller: {...}}, ..., "valid_horizon_vs_latent_ode", "training", "targets"} (module
    docstring); ``run`` adds "seconds" and "provenance". ``report.observe.conditions`` reads the conditions back."""
    st = params["stats"]
    conditions: dict[str, dict[str, Any]] = {}
    horizons: dict[str, dict[str, np.ndarray]] = {}
    for c in cfg.predict_conditions:
        for m in [*cfg.models, REFERENCE]:
            rows = sorted((p for p in preds if p["condition"] == c and p["model"] == m), key=lambda p: p["seed"])
            vh = np.array([p["valid_horizon"] for p in rows])  # (S, N) steps
            horizons.setdefault(c, {})[m] = vh
            per_seed = [p["valid_horizon_s"] for p in rows]
            entry = conditions.setdefault(c, {}).setdefault(m, {})
            entry.update({"valid_horizon_s": float(np.mean(per_seed)), "valid_horizon_s_per_seed": per_seed, "seeds": len(rows),
                          "valid_horizon_censored": float(np.mean([p["censored"] for p in rows])),
                          "angle_error_rad": {k.removeprefix("angle_error_"): float(np.mean([p[k] for p in rows])) for k in rows[0]
                                              if k.startswith("angle_error_")}})
    vs = compare_models({c: {m: v for m, v in h.items() if m != REFERENCE} for c, h in horizons.items()}, "latent_ode",
                        margin_fraction=st["equivalence_margin"], alpha=st["alpha"], resamples=st["bootstrap"], seed=0)
    for c in cfg.control_conditions:
        by_model: dict[str, Any] = {}
        for m in [*cfg.models, REFERENCE]:
            rows = sorted((r for r in controls if r["condition"] == c and r["model"] == m), key=lambda r: r["seed"])
            if m == REFERENCE:
                by_model[m] = summarize(rows[0]["episodes"])
            else:
                by_model[m] = summarize_seeds([r["episodes"] for r in rows], [r["seed"] for r in rows])
            by_model[m]["knows"] = KNOWS
            by_model[m]["seconds"] = float(sum(r["seconds"] for r in rows))
            # planning time per action of the batch of episodes planned together (one process, one thread, beside another)
            by_model[m]["ms_per_plan"] = float(np.median([r["ms_per_plan"] for r in rows]))
        compare_entries(by_model, list(by_model), REFERENCE, list(cfg.models), "latent_ode", margin_fraction=st["equivalence_margin"],
                        alpha=st["alpha"], resamples=st["bootstrap"], seed=0)
        for m, e in by_model.items():
            e["seeds"] = e.pop("model_seeds", 1)
            conditions.setdefault(c, {}).setdefault(m, {}).update(e)
    training = [{k: r[k] for k in ("kind", "model", "seed", "best_iteration", "best_val_loss", "train_seconds", "cached")} for r in trained]
    return {**conditions, "valid_horizon_vs_latent_ode": vs, "training": training, "targets": targets(conditions, cfg)}


def targets(conditions: dict[str, dict[str, Any]], cfg: StudyConfig) -> dict[str, Any]:
    """The issue's targets, measured (None where the study did not run the condition)."""
    out: dict[str, Any] = {}
    a = conditions.get("angles", {})
    ref = a.get(REFERENCE, {}).get("mean_steps")
    if ref is not None:
        out["angles_swing_up"] = {m: {"success_rate": a[m]["success_rate"], "mean_steps": a[m]["mean_steps"], "estimator_steps": ref,
                                      "within_15pct": bool(a[m]["success_rate"] >= 0.95 and a[m]["mean_steps"] <= 1.15 * ref)}
                                  for m in ("gru", "latent_ode") if m in a and "success_rate" in a[m]}
    noisy = conditions.get("angles-noise0.02", {})
    learned = {m: noisy[m]["success_rate"] for m in cfg.models if "success_rate" in noisy.get(m, {})}
    if learned:
        best = max(learned, key=learned.get)
        out["noise0.02_best_learned"] = {"model": best, "success_rate": learned[best], "met": learned[best] >= 0.9}
    return out


BELIEF_CONDITION = "angles-drop0.3"  # the belief figure's condition, on the held-out episode whose tip travels highest and lowest


def _figures(cfg: StudyConfig, summary: dict[str, Any], test_path: Path, data_digest: str, folder: Path) -> None:
    from nodempc.report.observe import belief_figure, summary_figure

    summary_figure(summary, folder / "observe.png")
    condition = BELIEF_CONDITION if BELIEF_CONDITION in cfg.predict_conditions else cfg.predict_conditions[0]
    obs_model = ObservationModel.from_name(condition, cfg.observation_seed)
    episodes = trajectories(read_table(test_path))
    states, actions = max(episodes, key=lambda e: float(np.ptp(acrobot.tip_height(e[0]))))
    obs, mask = observed_test([(states, actions)], obs_model)[0]
    traces = {m: belief_trace(_load(cfg, obs_model.kind, m, 0, data_digest), actions, obs, mask) for m in [*cfg.models, REFERENCE]}
    belief_figure(traces, states[: len(actions)], condition, folder / "observe-belief.png")


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m nodempc.studies.observe", description=__doc__.split("\n")[0])
    parser.add_argument("command", choices=["run"])
    parser.add_argument("--jobs", type=int, default=2, help="processes (one torch thread each)")
    parser.add_argument("--quick", action="store_true", help="a smoke run (1 seed, 200 iterations, 2 episodes) into --out")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    logs("observe")
    from nodempc.config import load_params

    params = load_params("params.yaml").model_dump(mode="json")
    cfg = load_config(quick=args.quick)
    out = args.out or (Path("data/observe/quick.json") if args.quick else SUMMARY)
    summary = run(cfg, params, args.jobs, out)
    print(json.dumps(summary["targets"], indent=1))


if __name__ == "__main__":
    main()
