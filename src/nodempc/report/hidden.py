"""The report of a pipeline run under partial observation (params.yaml ``observe``): what the models were shown,
their training, open-loop prediction from a history window and control from observations, with the reference beside."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from nodempc.report.observe import LABELS, control_cell
from nodempc.report.tables import table


def _label(name: str) -> str:
    return LABELS.get(name, name)


def _vs_reference(d: Mapping[str, Any]) -> str:
    c = d.get("paired_vs_estimator")  # the comparison with the reference (stages/mpc.py main_history)
    if not c:
        return "-"
    lo, hi = c["seed_level"]["ci95"] or (float("nan"), float("nan"))
    return f"{c['verdict']} ({c['seed_level']['mean_diff']:+.1f} steps [{lo:+.1f}, {hi:+.1f}], n = {c['seed_level']['n']})"


def render(params: Mapping[str, Any], train: Mapping[str, Any], horizon: Mapping[str, Any], mpc: Mapping[str, Any], figures: str) -> str:
    """report/README.md of a partial-observation run."""
    name = horizon.get("observe", "?")
    h, models = params["horizon"], horizon.get("models", {})
    lines = [f"# {params['report']['title']}", "",
             f"**Partial observation: `{name}`** (params.yaml `observe`). The models saw the observations only; the true state "
             "stayed beside them in the data for evaluation. The full-state stages (value, horizon_dt, rates, tasks) were off. "
             "Every controller planned from predicted angles (`knows: shaping`); the reference is the true dynamics with a "
             "least-squares state estimate (`estimator`). docs/hidden-state.md says how each model infers the state.", "",
             "## Training", "",
             table(["model", "parameters", "best validation loss (mean over seeds)", "per seed", "best iteration per seed"],
                   [[_label(m), str(d.get("parameters", "-")), f"{d['best_val_loss']:.4f}",
                     ", ".join(f"{v:.4f}" for v in d["best_val_loss_per_seed"]), ", ".join(map(str, d["best_iteration_per_seed"]))]
                    for m, d in train.items()]), "",
             "![learning curves](figures/learning_curves.png)", "",
             "## Open-loop prediction from a history window", "",
             f"Fresh random-action starts of each set, {h['starts']} per set; each model filters the observed window before the "
             f"start, then predicts {h['steps']} steps under the true actions. Valid horizon: until the larger angle error of the two "
             f"links passes {h['threshold']:g} rad (median over starts; mean ± sd over model seeds; \"at the cap\": starts still "
             "valid at the last step).", ""]
    sets = list(h["sets"])
    rows = []
    for m, by_set in models.items():
        cells = []
        for s in sets:
            d = by_set.get(s)
            cells.append("-" if not d else f"{d['valid_horizon_s']:.1f} ± {d['valid_horizon_s_std']:.1f} s, {d['censored']:.0%} at the cap")
        rows.append([_label(m), *cells])
    lines += [table(["model", *sets], rows), ""]
    for m, by_set in models.items():
        for s, d in by_set.items():
            for other, c in d.get("paired_vs", {}).items():
                lines.append(f"- {_label(m)} vs {_label(other)} on {s}: {c['verdict']} ({c['seed_level']['mean_diff']:+.1f} steps, seed level, "
                             f"n = {c['seed_level']['n']} and {c['seed_level'].get('n_other', '?')})")
    lines += ["", f"![angle error against step]({figures}/horizon/error.png)", "",
              "## Control from observations", "",
              f"Acrobot-v1, episodes {params['mpc']['seed']}..{params['mpc']['seed'] + params['mpc']['episodes'] - 1} for every "
              "controller and model seed (the same observation draws for each); success, mean steps [95% CI over episodes, each "
              "averaged over the model seeds]; against the estimator at seed level (Holm, TOST for equivalence).", "",
              table(["controller", "knows", "success, mean steps", "vs the estimator", "seeds"],
                    [[_label(c), d.get("knows", "-"), control_cell(d), _vs_reference(d), str(d.get("model_seeds", 1))] for c, d in mpc.items()]), "",
              f"![control summary]({figures}/mpc/summary.png) ![tip heights]({figures}/mpc/tip_height.png)", ""]
    return "\n".join(lines)
