"""The report's cross-plant section: the plants study (presets/results/plants.json), shown once run.

One table across the plants (Acrobot's row from the root pipeline's own metrics, the others from the study): each
controller's success on its plant's own test, its return and steps, its valid horizon, the RL Baselines3 Zoo's
published score beside, and the transitions each used; then, per plant, where the NODE's continuous-time prior pays
against the MLP and the GRU (seed-level comparisons), and the study's targets (docs/plants.md), met or short by how much. Not
imported by the study, so that the report can change without staling its result.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

from nodempc.provenance import is_stale
from nodempc.report.tables import ci_cell, table
from nodempc.report.tables import fmt_or_dash as _f
from nodempc.report.tables import verdict as _verdict

PLANTS = ("acrobot", "pendulum", "cartpole", "mountain_car")
TITLES = {"acrobot": "Acrobot-v1", "pendulum": "Pendulum-v1", "cartpole": "CartPole-v1", "mountain_car": "MountainCar-v0"}
CONTROLLERS = ("oracle", "gru", "mlp", "node", "node_free")
LABELS = {"oracle": "oracle", "gru": "GRU", "mlp": "MLP", "node": "NODE", "node_free": "NODE without the prior"}
DT = {"acrobot": 0.2, "pendulum": 0.05, "cartpole": 0.02, "mountain_car": None}  # [s] a step; MountainCar's map has no time unit
SUCCESS = {"acrobot": "the tip above the line within 500 steps", "pendulum": "within 0.1 rad of upright for the last 50 of 200 steps",
           "cartpole": "500 steps balanced", "mountain_car": "the goal within 200 steps"}


def _horizon(plant: str, h: Mapping[str, Any]) -> str:
    """A valid horizon in seconds (in steps for MountainCar, whose map has no time unit), with the share of starts at the cap."""
    if not h:
        return "-"
    cens = f", {h['censored']:.0%} at the cap" if h.get("censored") else ""
    if DT.get(plant) is None:
        return f"{h.get('valid_horizon_steps', h['valid_horizon_s']):.0f} steps{cens}"
    return f"{h['valid_horizon_s']:.2f} s{cens}"


def _zoo(plants: Mapping[str, Any], plant: str) -> str:
    rows = plants.get("rl_zoo", {}).get(plant, [])
    return "; ".join(f"{r['agent'] or 'the zoo'} {r['mean_return']:g}" + (f" at {r['transitions'] // 1000}k" if r.get("transitions") else "")
                     for r in rows) or "-"


def _rows(plants: Mapping[str, Any], plant: str) -> list[list[str]]:
    entries = plants.get(plant, {})
    horizon = plants.get("horizon", {}).get(plant, {})
    out = []
    for key, e in entries.items():
        model, _, cost = key.partition("@")
        if model not in CONTROLLERS:
            continue
        h = horizon.get(model, {})
        label = LABELS[model] + (f" ({cost})" if cost else "")
        out.append([TITLES[plant] if not out else "", label, e.get("knows", "-"), ci_cell(e, "success_rate", ".0%"),
                    ci_cell(e, "mean_return", ".1f"), _f(e.get("mean_steps"), ".1f"), _horizon(plant, h),
                    f"{e.get('seeds', 1)} x {e.get('episodes', '?')}", _zoo(plants, plant) if not out else ""])
    return out


def prior(plants: Mapping[str, Any], plant: str) -> str:
    """Where the NODE stands against the MLP and the GRU on one plant: control (minus the return) and valid horizon."""
    node = plants.get(plant, {}).get("node", {})
    control = node.get("paired_vs", {})
    horizon = plants.get("horizon_vs_node", {}).get(plant, {})
    dt = DT.get(plant)
    parts = []
    for other in [m for m in ("mlp", "gru", "node_free") if m in control or m in horizon]:
        c = _verdict(control.get(other), "in return", -1.0)  # the comparison is of minus the return: lower is better
        h = _verdict(horizon.get(other), "s of valid horizon", dt, "+.2f") if dt else _verdict(horizon.get(other), "steps of valid horizon")
        parts.append(f"vs the {LABELS[other]}: control {c}; prediction {h}")
    return f"**{TITLES[plant]}**, the NODE " + "; ".join(parts) + "."


def targets(plants: Mapping[str, Any]) -> list[str]:
    lines = []
    for plant, rows in plants.get("targets", {}).items():
        short = [f"{LABELS.get(m, m)} {r['success_rate']:.0%}" for m, r in rows.items() if not r["success_met"]]
        gaps = [f"{LABELS.get(m, m)} {r['return_gap_to_oracle']:.1%}" for m, r in rows.items() if m != "oracle" and not r["within_10pct"]]
        ret = [f"{LABELS.get(m, m)} {r['mean_return']:.1f}" for m, r in rows.items() if r.get("return_met") is False]
        lines.append(f"- {TITLES[plant]}: success >= 95% " + ("met by every controller" if not short else "short: " + ", ".join(short))
                     + "; within 10% of the oracle's return " + ("met by every model" if not gaps else "short: " + ", ".join(gaps))
                     + ("" if plant != "pendulum" else "; return >= -160 " + ("met" if not ret else "short: " + ", ".join(ret))) + ".")
    secs = {p: s.get("total") for p, s in plants.get("seconds", {}).items() if isinstance(s, Mapping)}
    if secs:
        lines.append("- Each plant's study <= 45 minutes on 2 cores: " + ", ".join(
            f"{TITLES[p]} {t / 60:.0f} min ({'met' if t <= 45 * 60 else 'short'})" for p, t in secs.items() if t is not None) + ".")
    return lines


def _source(plants: Mapping[str, Any], folder: str) -> str:
    prov = plants.get("provenance", {})
    stale = is_stale(prov)
    state = f"**stale**: {stale}" if stale else "current"
    return (f"Source: [`presets/results/plants.json`]({os.path.join(folder, 'plants.json')}) (`{prov.get('entry')}` at "
            f"`{str(prov.get('commit'))[:8]}`{', uncommitted changes' if prov.get('dirty') else ''}; {state}); Acrobot's rows: "
            f"{', '.join(f'`{s}`' for s in plants.get('acrobot_source', []))} as they stood when the study ran.")


def section(plants: Mapping[str, Any] | None, folder: str) -> list[str]:
    """The section's Markdown lines ([] before the study has run); ``folder``: presets/results relative to the report."""
    if not plants:
        return []
    present = [p for p in PLANTS if p in plants]
    data = plants.get("data", {})
    lines = ["## More plants: Pendulum, CartPole and MountainCar through the same models and planner", "",
             "The plants study (`make plants`, `presets/results/plants.json`, docs/plants.md) collects random-action episodes "
             "of each plant, trains the GRU, MLP and NODE (the mechanical prior) on them, and plans with the same sampling MPC "
             "(categorical CEM; a Gaussian CEM for Pendulum's torque) on the real Gymnasium environments, every controller on "
             "the same episode seeds. The root pipeline runs the same steps on one plant with `plant: <name>` in params.yaml "
             "(its preset in presets/studies.yaml; on tiny settings the two give the same weights and returns, "
             "tests/test_plant_pipeline.py). Success is each plant's own test (" + "; ".join(f"{TITLES[p]}: {SUCCESS[p]}" for p in present)
             + "). The valid horizon: open-loop prediction along the oracle's evaluation trajectories until the largest position "
             "error passes 8% of its range (Acrobot's: the energy-bounded set, 0.5 rad). \"knows\": what the cost reads beyond "
             "the reward (physics: the true dynamics or its energy).", "",
             table(["plant", "controller", "knows", "success", "mean return", "mean steps", "valid horizon", "seeds x episodes",
                    "RL Zoo (return, transitions)"], [r for p in present for r in _rows(plants, p)]), ""]
    if data:
        lines += ["Transitions each learned model trained on (random actions, 80/20 split by episode): "
                  + ", ".join(f"{TITLES[p]} {d['train_transitions']:,} of {d['transitions']:,}" for p, d in data.items()) + ".", ""]
    lines += ["**Where the NODE's prior pays** (the NODE's return or valid horizon minus the other model's, over model seeds, "
              "[95% CI], Holm over each plant's family; \"better\": the NODE plans to a higher return or predicts longer; a horizon at "
              "the cap is censored, so two models both there compare as equal without saying how far either would go):", ""]
    lines += [f"- {prior(plants, p)}" for p in present if p != "acrobot"] + [""]
    met = targets(plants)
    if met:
        lines += ["**Targets** (the study's, [docs/plants.md](../docs/plants.md)):", "", *met, ""]
    return [*lines, _source(plants, folder), ""]


def run_report(params: Mapping[str, Any], train: Mapping[str, Any], horizon: Mapping[str, Any], mpc: Mapping[str, Any], figures: str) -> str:
    """report/README.md of a pipeline run on another plant (``plant: pendulum`` and the like): its controllers, valid
    horizons and the NODE against the other models, from this run's own metrics files."""
    plant = params["plant"]
    as_study = {plant: dict(mpc), "horizon": {plant: {m: h["oracle_trajectories"] for m, h in horizon.items()}},
                "horizon_vs_node": {plant: horizon.get("node", {}).get("oracle_trajectories", {}).get("paired_vs", {})}}
    s = params["plants"][plant]
    lines = [f"# nodempc on {TITLES[plant]} (plant: {plant})", "",
             f"This run's pipeline (`dvc repro` with `plant: {plant}`): random-action episodes of {TITLES[plant]}, the models "
             f"{', '.join(LABELS.get(m, m) for m in params['models'])} ({params['train']['common']['seeds']} seeds each), "
             f"MPC on the real environment ({params['mpc']['episodes']} paired episodes, seeds {params['mpc']['seed']}+i) and the valid "
             f"horizon along the oracle's episodes. Success: {SUCCESS[plant]}. The plant's settings: params.yaml's `plants.{plant}` "
             f"over its defaults (`nodempc.plants.settings`){'; overrides: ' + ', '.join(f'`{k}`' for k in s) if s else ', none overridden'}. "
             "Acrobot's stages value, horizon_dt, rates and tasks are off.", "",
             table(["plant", "controller", "knows", "success", "mean return", "mean steps", "valid horizon", "seeds x episodes"],
                   [r[:-1] for r in _rows(as_study, plant)]), "",
             f"- {prior(as_study, plant)}", ""]
    mse = [f"{LABELS.get(m, m)} {t['test_mse']:.3g}" for m, t in train.items() if t and "test_mse" in t]
    if mse:
        lines += ["One-step held-out MSE (standardised, mean over seeds): " + ", ".join(mse) + ".", ""]
    lines += [f"![controllers]({figures}/mpc/summary.png)", "", f"![valid horizon]({figures}/horizon/valid_horizon.png)", ""]
    return "\n".join(lines)
