"""report/README.md: every table and figure of the pipeline, from its metrics files."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import yaml

from nodempc.config import PlannerParams
from nodempc.models.node import ADAPTIVE_METHODS
from nodempc.planning import REPORT_COST, REPORT_PLANNER, paired_reference
from nodempc.report.results import (
    COST_DOC,
    PLANT_COSTS,
    cost_variants,
    describe_planner,
    paired_verdict,
    seed_spread,
    verdict_text,
)
from nodempc.report.tables import ci_cell, table

# Published Acrobot-v1 mean returns (RL Baselines3 Zoo benchmark), for scale.
RL_ZOO = {"QR-DQN": (-69.1, 10.0), "PPO": (-73.5, 18.2), "DQN": (-76.6, 11.8), "A2C": (-83.4, None)}

def _f(x: Any, digits: int = 3) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _pm(d: Mapping[str, Any], key: str, digits: int = 3) -> str:
    std = d.get(f"{key}_std")
    return f"{_f(d.get(key), digits)} ± {_f(std, 2)}" if std else _f(d.get(key), digits)


def _img(rel: str, alt: str) -> str:
    return f"![{alt}]({rel})"


def findings(
    train: Mapping[str, Mapping[str, Any]],
    horizon: Mapping[str, Mapping[str, Mapping[str, Any]]],
    mpc: Mapping[str, Mapping[str, Any]],
    node_method: str | None = None,
) -> list[str]:
    """Plain statements computed from the metrics (no number here is typed by hand); ``node_method``: its ODE solver."""
    out = []
    models = [m for m in train if m in horizon]
    for set_name in next(iter(horizon.values())):
        vh = {m: horizon[m][set_name]["valid_horizon"] for m in models if set_name in horizon[m]}
        if not vh:
            continue
        best = ", ".join(m for m in vh if vh[m] == max(vh.values()))
        parts = ", ".join(f"{m} {vh[m]:.3g} ± {horizon[m][set_name].get('valid_horizon_std', 0):.2g}" for m in models)
        ref = {e: horizon[e][set_name]["valid_horizon"] for e in horizon if e.startswith("exact_") and set_name in horizon[e]}
        ref_s = "; reference, not a floor (exact dynamics from starts perturbed by e): " + ", ".join(
            f"e = {e.removeprefix('exact_')} -> {v:.3g}" for e, v in ref.items())
        seeds = horizon[models[0]][set_name].get("seeds", 1)
        out.append(f"- **Prediction, `{set_name}`**: valid horizon (steps, mean ± sd over {seeds} seeds) {parts}; longest: {best}"
                   f"{ref_s if ref else ''}.")
    if "oracle" in mpc:
        out += [_control_finding(m, mpc) for m in models if m in mpc]
    out += _cost_findings(mpc)
    out += _node_verdict(models, horizon, mpc)
    if "oracle_report" in mpc and "oracle" in mpc:
        r, o = mpc["oracle_report"], mpc["oracle"]
        out.append(
            f"- **Why the report's MPC failed**: with the true dynamics, the report's planner ({describe_planner(REPORT_PLANNER)}; "
            f"{COST_DOC[REPORT_COST.kind]}) reaches the line in {r['success_rate']:.0%} of "
            f"{r['episodes']} episodes within {r['median_steps'] if r['success_rate'] < 0.5 else r['mean_steps']:.0f} "
            f"{'median' if r['success_rate'] < 0.5 else 'mean'} steps, against {o['success_rate']:.0%} in {o['mean_steps']:.1f} "
            "mean steps for this CEM planner with the same dynamics: the planner failed, whatever the models."
        )
    if "node" in train and "mlp" in train and "macs_per_step" in train["node"]:
        n, m = train["node"], train["mlp"]
        cost = (f"- **Cost of the NODE**: {n['macs_per_step']:,.0f} multiply-accumulates per prediction step, "
                f"{n['macs_per_step'] / m['macs_per_step']:.1f}x the MLP's {m['macs_per_step']:,.0f}")
        if "gru" in train and "macs_per_step" in train["gru"]:
            cost += f" and {n['macs_per_step'] / train['gru']['macs_per_step']:.1f}x the GRU's"
        cost += f"; {n['parameters']} parameters against {m['parameters']}."
        if node_method in _SOLVER_STAGES:
            cost += (f" Its {node_method} solver evaluates the network {_SOLVER_STAGES[node_method]} times in sequence per step, the"
                     " MLP once: on a CPU, where matmuls this small are bound by latency, the sequential evaluations count more than"
                     " the multiply-accumulates.")
        elif node_method in ADAPTIVE_METHODS:
            cost += f" Its adaptive {node_method} solver evaluates the network as often as its tolerances demand."
        out.append(cost + " Measured seconds of training and milliseconds per planned action: `metrics/timings/` (this run) and"
                   " `benchmarks/results.md` (the controlled benchmark).")
    return out


_SOLVER_STAGES = {"euler": 1, "midpoint": 2, "rk4": 4, "rk4_classic": 4}  # network evaluations per fixed step


def _control_finding(m: str, mpc: Mapping[str, Mapping[str, Any]]) -> str:
    """One controller against the oracle: the paired difference when the file has it, else the relative mean steps."""
    d, ref = mpc[m], mpc["oracle"]["mean_steps"]
    sr, steps = seed_spread(d, "success_rate"), seed_spread(d, "mean_steps")
    pooled = f"success {d['success_rate']:.0%} of {d['episodes']} episodes"
    if sr and steps:
        pooled += (f" ({len(d['per_seed'])} model seeds; over seeds {sr[0]:.0%} ± {sr[1]:.0%}, "
                   f"mean steps {steps[0]:.1f} ± {steps[1]:.2g})")
    line = (f"- **Control, {m}**: {pooled}, mean steps {d['mean_steps']:.1f}, mean return {d['mean_return']:.1f} "
            f"(the RL Zoo's QR-DQN: {RL_ZOO['QR-DQN'][0]}, knowing only the reward, from its own reset episodes; this controller's "
            "cost knows the plant's masses, `knows: physics`, and its model's data hold simulator-set starts)")
    if "paired_vs_oracle" in d:
        return f"{line}; on {d['paired_vs_oracle']['n']} paired episodes: {paired_verdict(d['paired_vs_oracle'], paired_reference(m))}."
    return f"{line}; {100 * (d['mean_steps'] - ref) / ref:+.1f}% mean steps vs the oracle's {ref:.1f}."


def _success_steps(d: Mapping[str, Any] | None) -> str:
    return "-" if d is None else f"{d['success_rate']:.0%} in {d['mean_steps']:.1f} steps"


def _cost_findings(mpc: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Each learned controller under each other cost, against itself under the default cost."""
    bases, costs = cost_variants(mpc)
    out = []
    for cost in costs:
        parts = [f"{c} {_success_steps(mpc.get(f'{c}@{cost}'))} (default cost: {_success_steps(mpc[c])})" for c in bases]
        needs = "the plant's masses and inertias" if cost in PLANT_COSTS else "no masses or inertias"
        out.append(f"- **Planning with `{cost}`**, {COST_DOC.get(cost, cost)}, which needs {needs}: " + "; ".join(parts) + ".")
    return out


def _node_verdict(models: Sequence[str], horizon: Mapping[str, Any], mpc: Mapping[str, Any]) -> list[str]:
    """Does the NODE beat the GRU and the MLP? The verdicts the horizon and mpc stages drew (``paired_vs``: Welch over
    model seeds, Holm over each file's family, TOST for equivalence), in words."""
    others = [m for m in models if m != "node"]
    if "node" not in models or not others:
        return []
    out = []
    parts = [f"`{set_name}`: " + "; ".join(verdict_text(c, m, "steps") for m, c in n["paired_vs"].items())
             for set_name, n in horizon["node"].items() if n.get("paired_vs")]
    if parts:
        out.append("- **Does the NODE predict better?** Its valid horizon (median over starts per model seed) against each other "
                   "model's, Welch over model seeds, Holm over the file's comparisons: " + " — ".join(parts) + ".")
    if mpc.get("node", {}).get("paired_vs"):
        out.append(f"- **Does the NODE control better?** Its steps to the line against each other model's on the same {mpc['node']['episodes']} "
                   "episodes (fewer is better; Welch over model seeds, Holm over the file's comparisons under the default cost): "
                   + "; ".join(verdict_text(c, m, "steps") for m, c in mpc["node"]["paired_vs"].items()) + ".")
    return out


def _vh(horizon: Mapping[str, Any], model: str, set_name: str) -> float | None:
    """A model's mean valid horizon on a set, None where the run has none."""
    return horizon.get(model, {}).get(set_name, {}).get("valid_horizon")


def _cell_vh(horizon: Mapping[str, Any], model: str, set_name: str) -> str:
    d = horizon.get(model, {}).get(set_name)
    return "-" if d is None else _pm(d, "valid_horizon")


def _cell_mpc(mpc: Mapping[str, Any], name: str) -> str:
    d = mpc.get(name)
    return "-" if d is None else f"{d['success_rate']:.0%} / {d['mean_steps']:.1f}"


def _step_effects(runs: Mapping[str, Mapping[str, Any]], models: Sequence[str]) -> list[str]:
    """A table row per ablation step: its change of each valid horizon, MPC success and mean steps."""

    def delta(a: Any, b: Any, scale: float, fmt: str) -> str:
        return "-" if a is None or b is None else format(scale * (b - a), fmt)

    names, rows = list(runs), []
    for prev, cur in zip(names[:-1], names[1:], strict=True):
        a, b = runs[prev], runs[cur]
        row = [f"`{cur}`"]
        for set_name in ("reset", "energy_bounded"):
            row.append(" / ".join(delta(_vh(a["horizon"], m, set_name), _vh(b["horizon"], m, set_name), 1, "+.3g") for m in models))
        for key, scale, fmt in (("success_rate", 100, "+.0f"), ("mean_steps", 1, "+.3g")):
            row.append(" / ".join(delta(a["mpc"].get(c, {}).get(key), b["mpc"].get(c, {}).get(key), scale, fmt) for c in ("oracle", *models)))
        rows.append(row)
    who = " / ".join(models)
    return [table(["step", f"valid horizon, reset ({who})", f"valid horizon, energy-bounded ({who})",
                    f"MPC success [pp] (oracle / {who})", f"MPC mean steps (oracle / {who})"], rows)]


def presets_section(runs: Mapping[str, Mapping[str, Any]], docs: Mapping[str, str], root: str) -> list[str]:
    """The ablation table (one row per exported preset, then this run) and the as-reported figures.

    Args:
        runs: {step name: {"params", "horizon", "mpc"}} in ablation order, "default (this run)" last.
        docs: one-line description of each step.
        root: path of presets/results relative to the report.
    """
    models = ["gru", "mlp", "node"]
    controllers = ["oracle", *models, "oracle_report", "random"]
    rows_h, rows_c = [], []
    for name, r in runs.items():
        rows_h.append([f"`{name}`", *[_cell_vh(r["horizon"], m, s) for s in ("reset", "energy_bounded") for m in models]])
        rows_c.append([f"`{name}`", *[_cell_mpc(r["mpc"], c) for c in controllers],
                       f"{r['params']['mpc']['start']}, {r['params']['mpc']['max_steps']} steps, {r['params']['mpc']['episodes']} episodes"])
    out = [
        "## The report's setup, and the steps from it to this one",
        "",
        "Each row is a DVC experiment of `presets/ablation.yaml` (its changes add to those above it), exported with",
        "`python -m nodempc.studies.presets export`; the last row is this run. " + " ".join(f"`{n}`: {d}." for n, d in docs.items() if n in runs),
        "",
        "Where each row comes from (its `SOURCE`; an experiment's ref names the commit it ran from). Two rows from different "
        "commits also differ in code, so the change between them mixes the step with that code change: "
        + "; ".join(f"`{n}`: `{r.get('source', 'unknown')}`" for n, r in runs.items()) + ".",
        "",
        "Valid horizon [steps] (mean ± sd over seeds):",
        "",
        table(["step", *[f"{m} {s}" for s in ("reset", "energy-bounded") for m in models]], rows_h),
        "",
        "MPC success rate / mean steps per episode:",
        "",
        table(["step", *controllers, "episodes"], rows_c),
        "",
        "What each step changed, against the row above it:",
        "",
        *_step_effects(runs, models),
        "",
    ]
    if "as-reported" in runs:
        base = os.path.join(root, "as-reported")
        out += [
            "### The report's figures, regenerated from the `as-reported` preset",
            "",
            "Learning curves (the report's Fig. 7), 100-step predictions from a reset start (its Fig. 8), error against",
            "step, and the swing-up attempts (from uniform random starts over the whole state box, 100 steps, as the",
            "report's MPC; such starts often carry enough energy to cross the line by themselves).",
            "",
            _img(os.path.join(base, "report/figures/learning_curves.png"), "as-reported learning curves"),
            "",
            _img(os.path.join(base, "metrics/figures/horizon/traj_reset.png"), "as-reported predictions"),
            "",
            _img(os.path.join(base, "metrics/figures/horizon/error.png"), "as-reported error against step"),
            "",
            _img(os.path.join(base, "metrics/figures/mpc/tip_height.png"), "as-reported MPC"),
            "",
        ]
    return out


def _over_seeds(d: Mapping[str, Any]) -> str:
    sr, steps = seed_spread(d, "success_rate"), seed_spread(d, "mean_steps")
    return "-" if not (sr and steps) else f"{sr[0]:.0%} ± {sr[1]:.0%}, {steps[0]:.1f} ± {steps[1]:.2g}"


def _vs_oracle(name: str, d: Mapping[str, Any]) -> str:
    return paired_verdict(d["paired_vs_oracle"], paired_reference(name)) if "paired_vs_oracle" in d else "-"


def mpc_section(m: Mapping[str, Any], mpc: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The swing-up section: protocol, one row per controller, the known-reward assumption and the costs side by side.

    Args:
        m: the ``mpc`` params (``tuning_seed``, ``tuning_episodes`` and ``extra_costs`` are optional).
        mpc: metrics/mpc.json (``per_seed`` and ``paired_vs_oracle`` entries are optional).
    """
    seeds = max((len(d.get("per_seed", [])) for d in mpc.values()), default=0)
    who = (f"each learned controller runs them with each of its {seeds} model seeds" if seeds else
           "each learned controller plans with its seed-0 model")
    tuning = ""
    if "tuning_seed" in m:
        last = f" to {m['tuning_seed'] + m['tuning_episodes'] - 1}" if "tuning_episodes" in m else " on"
        tuning = (f" The planner settings were tuned (`benchmarks/`) on episode seeds {m['tuning_seed']}{last}, which this "
                  "evaluation never uses.")
    co = m["cost"]["kind"]
    out = [
        "## Swing-up MPC",
        "",
        f"Plant: Gymnasium's Acrobot-v1 (500-step limit), {m['episodes']} episodes per controller from `{m['start']}` starts, "
        f"episode seeds {m['seed']} to {m['seed'] + m['episodes'] - 1}, the same for every controller (paired); {who}. "
        f"Planner: {describe_planner(PlannerParams(**m['planner']))}; cost `{co}` ({COST_DOC.get(co, co)}).{tuning}",
        "",
        "Intervals are 95% (the protocol: `docs/statistics.md`). Success, mean steps and mean return average each episode over"
        " the controller's model seeds first, so each interval counts each episode once (Wilson for success rates, Student t"
        " for means); *over model seeds* is the mean ± sd of each seed's own success rate and mean steps. *vs oracle* is the"
        " architecture claim: each model seed's mean paired difference of steps to the oracle's (under the same cost) over the"
        " shared episodes, with a t interval over model seeds; its verdict is \"better\" or \"worse\" only when that test rejects"
        " no difference after Holm's correction over the file's comparisons under one cost, \"equivalent\" only by two"
        " one-sided tests within the margin, and \"no detectable difference\" otherwise. The hierarchical bootstrap interval"
        " (model seeds, then episodes) is in `metrics/mpc.json` beside it.",
        "",
        table(
            ["controller", "knows", "episodes", "success", "over model seeds: success, mean steps", "mean steps", "median steps",
             "mean return", "vs oracle (paired steps)"],
            [[n, d.get("knows", "?"), str(d["episodes"]), ci_cell(d, "success_rate", ".0%"), _over_seeds(d), ci_cell(d, "mean_steps", ".1f"),
              _f(d["median_steps"]), ci_cell(d, "mean_return", ".1f"), _vs_oracle(n, d)] for n, d in mpc.items()],
        ),
        "",
    ]
    if co in PLANT_COSTS:
        out += [f"**A known reward.** The cost `{co}` computes its energy term with the plant's true masses and inertias, for every"
                " controller, the learned ones included: they learn the dynamics, not the reward, so the swing-up results"
                " assume the reward is known. `tip_energy` needs only the link lengths, gravity and the velocities (tip height"
                " plus the tip's speed squared / 2g).", ""]
    out += ["*knows*: what a controller's cost knows beyond the env's own termination and -1 per step (`physics`: the plant's"
            " masses, inertias or g; `shaping`: hand-made terms of the predicted angles; `reward`: nothing more, the rest learned;"
            " src/nodempc/planning/knowledge.py). The dynamics are the oracle's true ones or a model learned from the data.", ""]
    if "value" in m.get("extra_costs", []):
        out += ["**A value learned from the reward.** `@value` plans the steps to the line plus V at the horizon's end, where V is"
                " fitted by Q iteration on the training split's transitions (stage `value`, `metrics/value.json`). Its data are"
                " the collected episodes (`collect.start`; the default mixes Gymnasium's resets with `energy_bounded` starts that"
                " the simulator sets: privileged starts a real agent could not choose). The figure"
                " [`mpc/value.png`](../metrics/figures/mpc/value.png) sets V against the steps the oracle's episodes still took from"
                " each state. Costs, samplers (CEM, iCEM) and horizons chosen on the tuning episodes, then measured on 100 evaluation"
                " episodes beside DQN and QR-DQN: [`benchmarks/planners.md`](../benchmarks/planners.md) (made outside the pipeline,"
                " with its own provenance; `docs/planning.md`).", ""]
    bases, costs = cost_variants(mpc)
    if bases:
        out += [f"The same controllers under each cost of `mpc.extra_costs` ({', '.join(f'`{c}`' for c in costs)}), side by side"
                " (success, mean steps; and against the oracle under the same cost):", "",
                table(["controller", *[h for c in (co, *costs) for h in (f"`{c}`", f"`{c}` vs oracle")]],
                       [[b, *[cell for key in (b, *[f"{b}@{c}" for c in costs])
                              for cell in (_success_steps(mpc.get(key)), _vs_oracle(key, mpc.get(key, {})))]] for b in bases]),
                ""]
    return out + [
        "Milliseconds per planned action and training seconds depend on the machine, so they are not in this report"
        " (which `dvc repro --force` must reproduce byte for byte): each stage writes them to"
        " [`metrics/timings/`](../metrics/timings/README.md); the controlled benchmark is"
        " [`benchmarks/results.md`](../benchmarks/results.md) (`make bench`).",
        "",
        "For scale, published Acrobot-v1 mean returns (RL Baselines3 Zoo): "
        + ", ".join(f"{k} {v[0]}" + (f" ± {v[1]}" if v[1] else "") for k, v in RL_ZOO.items())
        + (f"; the random controller here: {mpc['random']['mean_return']:.1f}." if "random" in mpc else "."),
    ]


def render(
    params: Mapping[str, Any],
    train: Mapping[str, Mapping[str, Any]],
    horizon: Mapping[str, Mapping[str, Mapping[str, Any]]],
    mpc: Mapping[str, Mapping[str, Any]],
    figures: str,
    report_figures: str = "figures",
    presets: list[str] | None = None,
    continuous: list[str] | None = None,
) -> str:
    """Render the report as Markdown.

    Args:
        params: the validated params.yaml as a dict.
        train: {model: metrics/train/<model>.json}.
        horizon: metrics/horizon.json.
        mpc: metrics/mpc.json.
        figures: path of metrics/figures relative to the report.
        report_figures: path of the report's own figures relative to the report.
        presets: lines of ``presets_section``, placed before the findings.
        continuous: lines of ``report_continuous.section``, placed after the swing-up section.
    """
    fig = lambda name: os.path.join(figures, name)  # noqa: E731
    c, t = params["collect"], params["train"]["common"]
    out = [
        f"# {params['report']['title']}",
        "",
        "Generated by `dvc repro`. Every number and figure below comes from the pipeline's metrics files (`metrics/`),",
        "the params it ran with are at the end, and nothing in it depends on the machine or the git commit, so",
        "`dvc repro --force` rewrites it byte for byte. The MLflow runs of the stages record the commit (tag `nodempc.git_commit`).",
        "",
        "## Data",
        "",
        f"{c['samples']} random-action transitions of Gymnasium's Acrobot-v1 in trajectories of {c['episode_length']} steps, "
        f"starts `{c['start']}`" + (f" {c['mixture']}" if c["start"] == "mixture" else "") +
        f"; split by episode, test fraction {params['split']['test_fraction']}.",
        "",
        "## Training",
        "",
        f"Same data and step budget for every model: {t['iterations']} iterations, batch {t['batch_size']}, "
        f"{t['optimizer']} lr {t['lr']} ({t['lr_schedule']}), {t['seeds']} seed(s). Test MSE is the standardised "
        "one-step error on held-out episodes (teacher-forced over its training window for the GRU). Training variants,",
        "ranked on the validation episodes (never on this test split), are compared in",
        "[`benchmarks/tuning.md`](../benchmarks/tuning.md) (`python benchmarks/tune.py`).",
        "",
        table(
            ["model", "parameters", "MACs per step", "test MSE (mean ± sd over seeds)", "reset starts", "energy-bounded starts", "best iteration"],
            [[m, _f(d["parameters"]), _f(d.get("macs_per_step")), _pm(d, "test_mse"), _f(d.get("test_mse_reset")),
              _f(d.get("test_mse_energy_bounded")), ", ".join(map(str, d["best_iteration"]))] for m, d in train.items()],
        ),
        "",
        _img(os.path.join(report_figures, "learning_curves.png"), "learning curves"),
        "",
        "## Open-loop prediction",
        "",
        f"Error: the median over starts of the larger wrapped angle error [rad] at a step. Valid horizon: the median over "
        f"starts of the time [steps] at which each start's error first passes {params['horizon']['threshold']} rad, the crossing "
        f"interpolated between the last step below and the first above (capped at the horizon, {params['horizon']['steps']}). "
        "Mean ± sd over model seeds. The `exact_<e>` rows are a "
        "reference (the exact dynamics from starts perturbed by N(0, e²)), not a floor: a model that learned the dynamics "
        "well, from the unperturbed start, can outlast them.",
        "",
    ]
    steps = params["horizon"]["report_steps"]
    for set_name in params["horizon"]["sets"]:
        rows = []
        for m, by_set in horizon.items():
            if set_name in by_set:
                d = by_set[set_name]
                rows.append([m, _pm(d, "valid_horizon"), *[_pm(d, f"angle_err_{k}", 2) for k in steps]])
        out += [f"### Set `{set_name}`", "", table(["model", "valid horizon [steps]", *[f"error @{k}" for k in steps]], rows), "",
                _img(fig(f"horizon/traj_{set_name}.png"), f"trajectories {set_name}"), ""]
    out += [_img(fig("horizon/error.png"), "error against step"), "", *mpc_section(params["mpc"], mpc), ""]
    out += [
        _img(fig("mpc/tip_height.png"), "tip height"),
        "",
        _img(fig("mpc/summary.png"), "MPC summary"),
        "",
        " ".join(_img(fig(f"mpc/{n}.gif"), f"{n} swing-up") for n in mpc if params["mpc"]["gif"] and "@" not in n),
        "",
        *(continuous or []),
        *(presets or []),
        "## Findings",
        "",
        *findings(train, horizon, mpc, params["train"]["node"]["method"]),
        "",
        "## Params",
        "",
        "```yaml",
        yaml.safe_dump(dict(params), sort_keys=False).rstrip(),
        "```",
        "",
    ]
    return "\n".join(out)
