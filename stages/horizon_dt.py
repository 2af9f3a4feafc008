"""Stage horizon_dt: open-loop prediction at every step of horizon.dts, over the same seconds, by every model that answers there."""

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
from nodempc.evaluation import continuous
from nodempc.evaluation.horizon import aggregate_seeds, check_in_box, compare_models
from nodempc.io import write_json
from nodempc.models.training import load_trained
from nodempc.planning import make_controller
from nodempc.planning.episodes import closed_loop_true
from nodempc.plants import acrobot
from nodempc.report import plotting

log = logging.getLogger("nodempc.horizon_dt")
SWING_UP_OFFSETS = (0, 5, 10, 15)  # [0.2 s steps] starts along each true swing-up, as stage horizon
REPORT_SECONDS = (1.0, 5.0, 10.0)
PLANT = "plant"  # the plant at each dt against the exact flow: how far the reference itself is from physics


def pre_starts(params: Params, history: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per set: (N, 4) states and (N, S) 0.2 s action signals, seeded apart from the data (seed + 2_000_003 ...)."""
    h, seed = params.horizon, params.seed + 2_000_003
    need = continuous.signal_steps(h.seconds, history, h.dts)
    out = {}
    for i, name in enumerate(h.sets):
        rng = np.random.default_rng(seed + i)
        if name in ("reset", "energy_bounded"):
            out[name] = (sample_starts(name, h.starts, rng, params.collect.max_energy), rng.integers(0, acrobot.N_ACTIONS, size=(h.starts, need)))
            continue
        starts = sample_starts("reset", h.swing_up_episodes, rng)
        ctrl = make_controller("oracle", params.mpc.planner, params.mpc.cost)
        states, actions = closed_loop_true(ctrl, starts, need + SWING_UP_OFFSETS[-1], [seed + i + k for k in range(len(starts))])
        out[name] = (np.concatenate([states[:, o] for o in SWING_UP_OFFSETS]), np.concatenate([actions[:, o : o + need] for o in SWING_UP_OFFSETS]))
    return out


def main(params: Params, args: argparse.Namespace) -> None:
    h = params.horizon
    if not h.dts:  # switched off (as under partial observation): nothing to predict at
        write_json(args.metrics, {})
        Path(args.figures).mkdir(parents=True, exist_ok=True)
        (Path(args.figures) / "OFF").write_text("stage horizon_dt is off: horizon.dts is []\n")
        log.info("horizon.dts is []: stage horizon_dt is off; wrote {} to %s", args.metrics)
        return
    models, _ = load_trained(args.models, params.models)
    history = max(model.context for seeds in models.values() for model in seeds)
    results: dict[str, dict[str, dict[str, dict]]] = {m: {} for m in [*models, PLANT]}
    curves: dict[str, dict[str, dict[str, np.ndarray]]] = {}  # set -> "<model>@<dt>" -> (2, P)
    exact: dict[str, dict[str, np.ndarray]] = {}  # "<set>@<dt>" -> model -> (seeds, starts) valid horizons [s] against the exact flow
    with tracking.stage_run("horizon_dt", params.model_dump()) as run:
        run.log_params(flatten({"seed": params.seed, "models": params.models, "stats": params.stats.model_dump(),
                                "horizon": h.model_dump(exclude={"steps", "report_steps"})}))
        for i, (set_name, (starts, signal)) in enumerate(pre_starts(params, history).items()):
            for m in results:
                results[m][set_name] = {}
            curves[set_name] = {}
            for dt in h.dts:
                key = f"{dt:g}"
                queries = continuous.make_queries(set_name, starts, signal, dt, h.seconds, history, params.seed + 2_000_003 + i)
                plant: dict[str, float] = {"answers": True}
                for q in queries:
                    plant.update(continuous.signal_keys(continuous.plant_metrics(q, h.threshold, REPORT_SECONDS), q.signal))
                results[PLANT][set_name][key] = plant
                curves[set_name][f"{PLANT}@{key}"] = continuous.error_curve(queries[0].states, queries[0].exact, dt)
                for m, seeds in models.items():
                    if not seeds[0].answers_at(dt):
                        results[m][set_name][key] = {"answers": False}
                        continue
                    entry: dict[str, float] = {}
                    for q in queries:
                        per_seed, per_curve = [], []
                        for k, model in enumerate(seeds):
                            pred = continuous.predict_at(model, q)
                            label = f"model {m} seed {k} on set {set_name} at dt {dt:g} s ({q.signal} actions)"
                            if h.left_box == "error":
                                check_in_box(pred, label)
                            try:
                                per_seed.append(continuous.query_metrics(pred, q, h.threshold, REPORT_SECONDS))
                            except FloatingPointError as err:
                                raise FloatingPointError(f"{label}: {err}") from None
                            if q.signal == "random":
                                per_curve.append(continuous.error_curve(pred, q.states, dt))
                                group = exact.setdefault(f"{set_name}@{key}", {})
                                group.setdefault(m, []).append(continuous.valid_horizons_exact(pred, q, h.threshold))
                        entry.update(continuous.signal_keys(aggregate_seeds(per_seed), q.signal))
                        if per_curve:
                            curves[set_name][f"{m}@{key}"] = np.mean(per_curve, 0)
                    results[m][set_name][key] = {"answers": True, **entry}
                    log.info("%s on %s at %g s: valid horizon %.2f s (plant), %.2f s (exact flow)", m, set_name, dt,
                             entry["valid_horizon_s"], entry["valid_horizon_s_exact"])
        groups = {g: {m: np.stack(v) for m, v in by.items()} for g, by in exact.items()}
        for group, by_other in compare_models(groups, "node", margin_fraction=params.stats.equivalence_margin, alpha=params.stats.alpha,
                                              resamples=params.stats.bootstrap, seed=params.seed).items():
            set_name, _, key = group.partition("@")
            results["node"][set_name][key]["paired_vs"] = {m: {"mean_diff_seconds": c.pop("mean_diff"), **c} for m, c in by_other.items()}
        write_json(args.metrics, results)
        figures = Path(args.figures)
        plotting.error_vs_time(curves, h.threshold, figures / "error.png")
        plotting.valid_horizon_vs_dt(results, figures / "valid_horizon.png")
        for m, by_set in results.items():
            for set_name, by_dt in by_set.items():
                for key, metrics in by_dt.items():
                    if "valid_horizon_s" in metrics:
                        run.log_metrics({f"horizon_dt/{m}/{set_name}/{key}/{k}": v for k, v in metrics.items()
                                         if k.startswith("valid_horizon_s") and not k.endswith("_std")})
        run.log_artifact(args.metrics)
        for fig in sorted(figures.glob("*.png")):
            run.log_artifact(fig, "figures")
        log.info("read %s; wrote %s and figures in %s", args.models, args.metrics, args.figures)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--metrics", default="metrics/horizon_dt.json")
    parser.add_argument("--figures", default="metrics/figures/horizon_dt")
    run_stage("horizon_dt", main, parser)
