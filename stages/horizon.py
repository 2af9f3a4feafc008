"""Stage horizon: open-loop prediction of every model over the horizon from held-out starts (under partial observation,
of the observations from a history window: ``main_history``)."""

import _env  # noqa: F401

# isort: split
import argparse
import logging
from pathlib import Path

import numpy as np

from nodempc import tracking
from nodempc.cli import run_stage
from nodempc.config import Params, flatten
from nodempc.data import sample_starts
from nodempc.evaluation import belief_horizon, plant_horizon
from nodempc.evaluation import horizon as evaluation
from nodempc.io import write_json
from nodempc.models.belief_fit import load_history_models
from nodempc.models.belief_training import REFERENCE
from nodempc.models.training import load_trained, seed_files
from nodempc.planning import make_controller, plant_control
from nodempc.planning.episodes import closed_loop_true
from nodempc.report import plotting

log = logging.getLogger("nodempc.horizon")
PERTURBATIONS = (1e-2, 1e-4)  # [rad, rad/s] start errors of the exact-dynamics reference rows
SWING_UP_OFFSETS = (0, 5, 10, 15)  # [steps] starts along each swing-up after the history; it reaches the line after ~65


def eval_sets(params: Params, history: int) -> list[evaluation.EvalSet]:
    """The held-out sets, seeded apart from the training data (seed + 1_000_003 ...), each start after ``history`` true steps."""
    h, seed = params.horizon, params.seed + 1_000_003
    sets = []
    for i, name in enumerate(h.sets):
        if name in ("reset", "energy_bounded"):
            sets.append(evaluation.random_action_set(name, name, h.starts, h.steps, seed + i, params.collect.max_energy, history))
            continue
        starts = sample_starts("reset", h.swing_up_episodes, np.random.default_rng(seed + i))
        ctrl = make_controller("oracle", params.mpc.planner, params.mpc.cost)
        states, actions = closed_loop_true(ctrl, starts, history + h.steps + SWING_UP_OFFSETS[-1], [seed + i + k for k in range(len(starts))])
        sets.append(evaluation.windows_of(name, list(zip(states, actions, strict=True)), h.steps, SWING_UP_OFFSETS, history))
    return sets


def main_history(params: Params, args: argparse.Namespace) -> None:
    """Partial observation: each model filters the observed history window before a start, then predicts the observations
    under the true actions; scored on the true angles (evaluation only) by the larger wrapped error of the two links, as
    the full-state stage scores them (the observe study reports the mean of the two)."""
    h, om = params.horizon, params.observe.model()
    models = load_history_models(args.models, params.models, om.dim, params.observe.context_of(REFERENCE))
    context = max(m.context for seeds in models.values() for m in seeds)
    focus = "latent_ode" if "latent_ode" in models else params.models[0]
    with tracking.stage_run("horizon", params.model_dump()) as run:
        run.log_params(flatten({"seed": params.seed, "models": params.models, "horizon": h.model_dump(exclude={"dts", "seconds"}),
                                "stats": params.stats.model_dump(), "observe": params.observe.model_dump(),
                                "collect": {"max_energy": params.collect.max_energy}}))
        results: dict[str, dict] = {m: {} for m in models}
        curves: dict[str, dict[str, np.ndarray]] = {}
        horizons: dict[str, dict[str, np.ndarray]] = {}
        for i, name in enumerate(h.sets):
            es = evaluation.random_action_set(name, name, h.starts, h.steps, params.seed + 1_000_003 + i, params.collect.max_energy, context - 1)
            episodes, observed = belief_horizon.observed_set(es, om, i)
            starts = [(j, context - 1) for j in range(len(episodes))]
            curves[name], horizons[name] = {}, {}
            for m, seeds in models.items():
                errs = [belief_horizon.angle_errors(model, episodes, observed, starts, context, h.steps, links="max") for model in seeds]
                per_seed = [belief_horizon.horizon_summary(e, h.threshold, model.dt, h.report_steps) for e, model in zip(errs, seeds, strict=True)]
                results[m][name] = evaluation.aggregate_seeds(per_seed)
                curves[name][m] = np.stack([np.median(e, 0) for e in errs])
                horizons[name][m] = np.stack([evaluation.valid_horizon(e, h.threshold) for e in errs])
                log.info("%s on %s (%d starts, %s): valid horizon %.1f steps", m, name, len(starts), om.name, results[m][name]["valid_horizon_steps"])
        learned = {s: {m: v for m, v in by.items() if m != REFERENCE} for s, by in horizons.items()}
        if len(params.models) > 1:
            for set_name, by_other in evaluation.compare_models(learned, focus, margin_fraction=params.stats.equivalence_margin,
                                                                alpha=params.stats.alpha, resamples=params.stats.bootstrap, seed=params.seed).items():
                results[focus][set_name]["paired_vs"] = {m: {"mean_diff_steps": c.pop("mean_diff"), **c} for m, c in by_other.items()}
        write_json(args.metrics, {"observe": om.name, "error": "larger wrapped angle error of the two links [rad]", "models": results})
        plotting.error_vs_step(curves, h.threshold, Path(args.figures) / "error.png")
        for m, by_set in results.items():
            for set_name, metrics in by_set.items():
                run.log_metrics({f"horizon/{m}/{set_name}/{k}": v for k, v in metrics.items() if isinstance(v, int | float)})
        run.log_artifact(args.metrics)
        run.log_artifact(Path(args.figures) / "error.png", "figures")
        log.info("read %s; wrote %s and figures in %s", args.models, args.metrics, args.figures)


def main_plant(params: Params, args: argparse.Namespace) -> None:
    """Another plant: every model seed predicts open loop along the oracle's episodes (``plants.<plant>.predict_seed + i``)
    on their own actions, from every ``predict_every``-th step, until its largest position error passes ``threshold`` of
    the position's range (``evaluation.plant_horizon``); the NODE is compared with each other model over model seeds."""
    s = params.plant_settings()
    files = {m: seed_files(args.models, m) for m in params.models}
    with tracking.stage_run("horizon", params.model_dump()) as run:
        run.log_params(flatten({"seed": params.seed, "plant": params.plant, "models": params.models, "stats": params.stats.model_dump(),
                                "plants": {params.plant: {k: getattr(s, k) for k in PLANT_KEYS}}}))
        oracle = plant_horizon.oracle_episodes(params.plant, s)
        items = [(params.plant, s, m, params.seed + k, str(f), oracle) for m in params.models for k, f in enumerate(files[m])]
        preds = plant_control.run_all(plant_horizon.predict_one, items, 1, desc="predict")
        by_model = plant_horizon.by_model(preds, params.models)
        rows = plant_horizon.horizon_rows(params.plant, s, by_model)
        results: dict[str, dict[str, dict]] = {m: {"oracle_trajectories": {"plant": params.plant, **row}} for m, row in rows.items()}
        if "node" in by_model and len(by_model) > 1:
            vs = evaluation.compare_models({"oracle_trajectories": by_model}, "node", margin_fraction=params.stats.equivalence_margin,
                                           alpha=params.stats.alpha, resamples=params.stats.bootstrap, seed=params.seed)
            results["node"]["oracle_trajectories"]["paired_vs"] = vs["oracle_trajectories"]
        write_json(args.metrics, results)
        unit = "s" if params.plant != "mountain_car" else "steps"
        plotting.plant_horizons(rows, params.plant, unit, Path(args.figures) / "valid_horizon.png")
        for m, row in rows.items():
            log.info("%s %s: valid horizon %.1f steps (%.0f%% of %d starts at the %d-step cap)", params.plant, m, row["valid_horizon_steps"],
                     100 * row["censored"], row["starts"], s.predict_steps)
            run.log_metrics({f"horizon/{m}/{k}": v for k, v in row.items() if isinstance(v, int | float)})
        run.log_artifact(args.metrics)
        run.log_artifact(Path(args.figures) / "valid_horizon.png", "figures")
        log.info("read %s; wrote %s and figures in %s", args.models, args.metrics, args.figures)


PLANT_KEYS = ("predict_steps", "predict_every", "predict_episodes", "predict_seed", "threshold", "window")


def main(params: Params, args: argparse.Namespace) -> None:
    if params.plant != "acrobot":
        return main_plant(params, args)
    if params.observe.partial:
        return main_history(params, args)
    h = params.horizon
    models, _ = load_trained(args.models, params.models)
    with tracking.stage_run("horizon", params.model_dump()) as run:
        run.log_params(flatten({"seed": params.seed, "models": params.models, "horizon": h.model_dump(exclude={"dts", "seconds"}),
                                "stats": params.stats.model_dump(),
                                "collect": {"max_energy": params.collect.max_energy},
                                "mpc": {"planner": params.mpc.planner.model_dump(), "cost": params.mpc.cost.model_dump()}}))
        # Every model sees the same starts; a recurrent one reads its context from the true history first.
        sets = eval_sets(params, max(model.context for seeds in models.values() for model in seeds))
        results: dict[str, dict[str, dict]] = {m: {} for m in [*models, *[f"exact_{e:g}" for e in PERTURBATIONS]]}
        curves: dict[str, dict[str, np.ndarray]] = {}
        starts: dict[str, dict[str, np.ndarray]] = {}  # set -> model -> (seeds, starts) valid horizons
        for es in sets:
            curves[es.name] = {}
            first: dict[str, np.ndarray] = {}
            starts[es.name] = {}
            for m, seeds in models.items():
                per_seed, per_curve, per_start = [], [], []
                for k, model in enumerate(seeds):
                    pred = evaluation.predict(model, es)
                    if h.left_box == "error":
                        evaluation.check_in_box(pred, f"model {m} seed {k} on set {es.name}")
                    try:
                        per_seed.append(evaluation.horizon_metrics(pred, es.states, h.threshold, h.report_steps))
                    except FloatingPointError as err:
                        raise FloatingPointError(f"model {m} seed {k} on set {es.name}: {err}") from None
                    per_curve.append(evaluation.error_curve(pred, es.states))
                    per_start.append(evaluation.valid_horizon(evaluation.angle_error(pred, es.states), h.threshold))
                    first.setdefault(m, pred[0])
                starts[es.name][m] = np.stack(per_start)
                results[m][es.name] = evaluation.aggregate_seeds(per_seed)
                curves[es.name][m] = np.stack(per_curve)
                log.info("%s on %s (%d starts): valid horizon %.1f steps", m, es.name, len(es.states), results[m][es.name]["valid_horizon"])
            for eps in PERTURBATIONS:
                ref = evaluation.perturbed_truth(es, eps, params.seed)
                results[f"exact_{eps:g}"][es.name] = evaluation.horizon_metrics(ref, es.states, h.threshold, h.report_steps)
                curves[es.name][f"exact_{eps:g}"] = evaluation.error_curve(ref, es.states)[None]
            plotting.trajectories(es.states[0], first, f"100-step open-loop prediction, {es.name} start (seed 0 models)",
                                  Path(args.figures) / f"traj_{es.name}.png")
        plotting.error_vs_step(curves, h.threshold, Path(args.figures) / "error.png")
        for set_name, by_other in evaluation.compare_models(starts, "node", margin_fraction=params.stats.equivalence_margin,
                                                            alpha=params.stats.alpha, resamples=params.stats.bootstrap, seed=params.seed).items():
            results["node"][set_name]["paired_vs"] = {m: {"mean_diff_steps": c.pop("mean_diff"), **c} for m, c in by_other.items()}
        write_json(args.metrics, results)
        for m, by_set in results.items():
            for set_name, metrics in by_set.items():
                run.log_metrics({f"horizon/{m}/{set_name}/{k}": v for k, v in metrics.items()
                                 if isinstance(v, int | float) and (not k.startswith("angle_err_") or k.endswith("_50"))})
        run.log_artifact(args.metrics)
        for fig in sorted(Path(args.figures).glob("*.png")):
            run.log_artifact(fig, "figures")
        log.info("read %s; wrote %s and figures in %s", args.models, args.metrics, args.figures)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--metrics", default="metrics/horizon.json")
    parser.add_argument("--figures", default="metrics/figures/horizon")
    run_stage("horizon", main, parser)
