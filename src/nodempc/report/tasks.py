"""The report's task-suite section (stage tasks, metrics/tasks.json): the same models on other goals."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

from nodempc.planning.tasks import task_class
from nodempc.report.tables import ci_cell, table

SUCCESS_TARGET = 0.9  # a learned model's success (stay_up: fraction up) against the oracle's
STEPS_TARGET = 0.15  # its mean steps at most this much above the oracle's
BASE = ("oracle", "random")
BEYOND_DATA = 0.01  # a task takes the oracle beyond the training data's energy when at least this share of its states are


def verdict(task: str, d: Mapping[str, Any], oracle: Mapping[str, Any]) -> dict[str, Any] | None:
    """A learned controller against the oracle on one task: its success (or fraction-up) ratio and steps ratio, and
    whether both meet the target (>= 90% of the oracle's; <= 15% more steps, not asked of fixed-length tasks).
    None where the oracle itself never succeeds: a task or planner problem, no yardstick for a model."""
    cls = task_class(task)
    key = cls.score
    if oracle[key] <= 0:
        return None
    ratio = d[key] / oracle[key]
    steps = None if cls.fixed_length() else d["mean_steps"] / oracle["mean_steps"]
    return {"ratio": ratio, "steps_ratio": steps, "met": ratio >= SUCCESS_TARGET and (steps is None or steps <= 1 + STEPS_TARGET)}


def _definitions(params: Mapping[str, Any]) -> list[list[str]]:
    t, mpc = params["tasks"], params["mpc"]
    rows = []
    for name in t["suite"]:
        success, start, episode, cost = task_class(name).describe(t[name], mpc)
        rows.append([f"`{name}`", success, start, episode, str(t[name]["horizon"] or mpc["planner"]["horizon"]), cost])
    return rows


def _result_rows(tasks: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> tuple[list[list[str]], list[str], list[str]]:
    rows, misses, unsolved = [], [], []
    for task, by_ctrl in tasks.items():
        oracle = by_ctrl.get("oracle")
        cls = task_class(task)
        if oracle is not None and oracle[cls.score] <= 0:
            unsolved.append(f"`{task}`")
        for c, d in by_ctrl.items():
            fixed = cls.fixed_length()
            steps = ci_cell(d, "fraction_up", ".2f") + " up" if fixed else ci_cell(d, "mean_steps", ".1f")
            vs = ""
            v = verdict(task, d, oracle) if oracle is not None and c not in BASE else None
            if v is not None:
                vs = f"{v['ratio']:.2f}" + ("" if v["steps_ratio"] is None else f", {v['steps_ratio']:.2f}") + (" ✓" if v["met"] else " ✗")
                if not v["met"]:
                    misses.append(f"`{c}` on `{task}`")
            elif oracle is not None and c not in BASE:
                vs = "n/a: the oracle fails"
            diff = _pair_cell(d.get("paired_vs_oracle"), 2 if fixed else 1)
            above = f"{d['share_beyond_data']:.0%}" if "share_beyond_data" in d else ""
            rows.append([f"`{task}`", c, ci_cell(d, "success_rate", ".0%"), steps, f"{d['mean_effort']:.1f}", cls.figure_text(d), above, diff, vs])
    return rows, misses, unsolved


def _pair_cell(pair: Mapping[str, Any] | None, digits: int) -> str:
    """A learned controller against the oracle on a task: the seed-level difference, its interval over model seeds and the
    verdict (with one model seed: the difference over episodes, no seed-level test)."""
    if not pair:
        return ""
    sl = pair.get("seed_level")
    if sl is None:  # a file from before the seed-level protocol
        return f"{pair['mean_diff']:+.{digits}f} [{pair['ci95'][0]:+.{digits}f}, {pair['ci95'][1]:+.{digits}f}] (episodes only)"
    if sl["ci95"] is None:
        return f"{sl['mean_diff']:+.{digits}f} (one model seed: no seed-level test)"
    return f"{sl['mean_diff']:+.{digits}f} [{sl['ci95'][0]:+.{digits}f}, {sl['ci95'][1]:+.{digits}f}]: {pair['verdict']}"


def _beyond_data(tasks: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> str:
    """Which tasks take the oracle beyond the training data (>= ``BEYOND_DATA`` of its states), and which models fall
    behind it on those tasks, over whole episodes (paired)."""
    parts = []
    for task, by in tasks.items():
        share = by.get("oracle", {}).get("share_beyond_data", 0.0)
        if share < BEYOND_DATA:
            continue
        worse = [c for c, d in by.items() if c not in BASE and d.get("paired_vs_oracle", {}).get("verdict") == "worse"]
        parts.append(f"`{task}` takes the oracle there in {share:.0%} of its states" +
                     (f", and {', '.join(worse)} do{'es' if len(worse) == 1 else ''} worse than it on that task, over whole episodes "
                      "(the seed-level verdict, Holm over the task's comparisons)" if worse else ""))
    return ("Beyond the training data: " + "; ".join(parts) + ".") if parts else ""


def _data_energy(tasks: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> str:
    values = {d["data_energy_p99"] for by in tasks.values() for d in by.values() if "data_energy_p99" in d}
    return f"{values.pop():.1f} J" if len(values) == 1 else "n/a"


def _dense(params: Mapping[str, Any], task: str) -> int:
    p = params["mpc"]["planner"]
    return p["samples"] * p["iterations"] * (params["tasks"][task]["horizon"] or p["horizon"])


def _cost_rows(params: Mapping[str, Any], tasks: Mapping[str, Mapping[str, Mapping[str, Any]]], models: Sequence[str]) -> list[list[str]]:
    rows = []
    for task, by_ctrl in tasks.items():
        cells = [f"`{task}`", f"{_dense(params, task):,}"]
        if "oracle" in by_ctrl:
            cells.append(f"{by_ctrl['oracle']['predictions_per_action']:,.0f}")
        for m in models:
            d = by_ctrl.get(m)
            cells.append(f"{d['predictions_per_action']:,.0f} x {d['macs_per_action'] / d['predictions_per_action']:,.0f} = "
                         f"{d['macs_per_action'] / 1e6:.1f}M" if d else "")
        rows.append(cells)
    return rows


def _tradeoff(params: Mapping[str, Any], tasks: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> list[str]:
    if "swing_up" not in tasks or "low_effort" not in tasks:
        return []
    t, mpc = params["tasks"], params["mpc"]
    cap = t["swing_up"]["max_steps"] or mpc["max_steps"]
    horizons = {t[n]["horizon"] or mpc["planner"]["horizon"] for n in ("swing_up", "low_effort")}
    if cap != t["low_effort"]["max_steps"] or len(horizons) > 1:
        return ["`swing_up` and `low_effort` run with different caps or horizons here: their effort is not compared.", ""]
    rows = []
    for c, low in tasks["low_effort"].items():
        base = tasks["swing_up"].get(c)
        if base is None or c == "random":
            continue
        de = low["mean_effort"] / base["mean_effort"] - 1 if base["mean_effort"] else math.nan
        ds = low["mean_steps"] / base["mean_steps"] - 1
        rows.append([c, f"{base['success_rate']:.0%} / {low['success_rate']:.0%}", f"{base['mean_steps']:.1f} / {low['mean_steps']:.1f} ({ds:+.0%})",
                     f"{base['mean_effort']:.1f} / {low['mean_effort']:.1f} ({de:+.0%})"])
    return ["Effort against time (`swing_up` / `low_effort`, same episodes): effort is the summed |torque| [N m x steps], "
            "the steps with torque -1 or +1.", "",
            table(["controller", "success", "mean steps", "mean effort"], rows), ""]


def _dqn(dqn: Mapping[str, Any] | None, samples: int) -> str:
    """What the model-free agents saw and knew, beside the models' random data with its privileged starts."""
    agents = {k: v for k, v in (dqn or {}).items() if isinstance(v, dict) and "per_seed" in v}
    if not agents:
        return ""
    parts = []
    for k, d in sorted(agents.items()):
        first = d.get("transitions_to_95")
        reached = f"first reaching 95% success at {first:,} transitions" if first else "never reaching 95% success"
        parts.append(f"`{k}` trained on {d['protocol']['steps']:,} env steps of its own, {reached}")
    return (" A model-free policy learns one reward and knows nothing else ([`benchmarks/dqn.json`](../benchmarks/dqn.json): "
            + "; ".join(parts) + "), from its own episodes from Gymnasium's reset; each task above would need a run of its own. "
            f"The models above were trained once, on {samples:,} random-action transitions of which the `energy_bounded` half start "
            "from simulator-set states no agent on Acrobot-v1 can reset to (privileged starts), and took no further env step or "
            "training for any task; their planners' costs know what the task's cost uses (the swing-up's `hybrid`: the plant's "
            "masses, `knows: physics`). Their cost per task is the planning below, paid per action.")


def section(params: Mapping[str, Any], tasks: Mapping[str, Mapping[str, Mapping[str, Any]]] | None, figures: str,
            dqn: Mapping[str, Any] | None = None) -> list[str]:
    """Markdown lines of the task suite: definitions, results against the oracle, the effort trade-off, planning cost, figures."""
    if not tasks:
        return []
    t = params["tasks"]
    models = [c for c in t["controllers"] if c not in BASE]
    mpc = params["mpc"]
    rows, misses, unsolved = _result_rows(tasks)
    seeds = t["model_seeds"] or params["train"]["common"]["seeds"]
    which = (f"the seed-{params['seed']} model (one seed: the differences below describe that model, not its architecture)" if seeds == 1
             else f"all {seeds} model seeds" if seeds == params["train"]["common"]["seeds"] else f"the first {seeds} model seeds")
    any_files = next((d["model_files"] for by in tasks.values() for d in by.values() if "model_files" in d), {})
    out = [
        "## Other tasks, same models",
        "",
        "Stage `tasks` (`src/nodempc/planning/tasks/`): each task is a cost, a success test, a start distribution and an episode length, "
        "set in `params.yaml` under `tasks`. The trained checkpoints plan for every task unchanged: no retraining (each learned entry of "
        f"`metrics/tasks.json` names the model files it read with their SHA-256, e.g. `{next(iter(any_files), '')}`). "
        f"{t['episodes']} episodes per task on Acrobot-v1, seeds {mpc['seed']}-{mpc['seed'] + t['episodes'] - 1} for every controller "
        f"(paired), {which} of each architecture; planner `{mpc['planner']['method']}`, "
        f"{mpc['planner']['samples']} samples x {mpc['planner']['iterations']} iterations. Costs and horizons were chosen on the tuning "
        f"episodes (seeds {mpc['tuning_seed']}+), never these. A task whose goal lies beyond the line runs the same Gymnasium environment "
        "through it (its step is a function of the state; tests/test_tasks.py checks it equals `acrobot.step` there).",
        "",
        table(["task", "success test", "start", "episode [steps]", "horizon", "cost"], _definitions(params)),
        "",
        "Each episode is averaged over the model seeds first, so every interval counts each episode once: success with its 95% Wilson "
        "interval; mean steps to the goal (the cap where missed) or, for `stay_up`, the mean fraction of steps with the tip above the "
        f"line, with 95% t intervals. vs oracle: success ratio (`stay_up`: fraction-up ratio) and steps ratio; ✓ where >= "
        f"{SUCCESS_TARGET:.0%} and <= {1 + STEPS_TARGET:.2f}. Paired diff (`docs/statistics.md`): each model seed's mean over the episodes "
        "of its steps (`stay_up`: fraction up) minus the oracle's on the same episode, a 95% t interval over the model seeds, and the "
        "verdict with Holm's correction over the task's comparisons (and two one-sided tests within the margin for \"equivalent\"). "
        "States beyond the "
        f"data: the share of the states the episodes visit with more mechanical energy than 99% of the train split's states "
        f"({_data_energy(tasks)}), where the data thins out and the models extrapolate.",
        "",
        table(["task", "controller", "success", "steps / fraction up", "effort", "task figure", "states beyond the data", "paired diff vs oracle",
                "vs oracle"], rows),
        "",
        ("Every learned model meets both targets on every task the oracle solves." if not misses else
         f"Short of a target: {', '.join(misses)}.")
        + (f" The oracle itself never succeeds on {', '.join(unsolved)}: a cost or horizon to fix (params `tasks`), no test of the models."
           if unsolved else ""),
        "",
        *([_beyond_data(tasks), ""] if _beyond_data(tasks) else []),
        *_tradeoff(params, tasks),
        "Planning cost per action: one-step predictions computed (after sharing action prefixes, `planning/fused.py`) against "
        "the dense count (samples x iterations x horizon), and the model's multiply-accumulates (predictions x MACs per prediction). "
        "Milliseconds per plan are in `metrics/timings/tasks.json` (wall time, not a pipeline output)." + _dqn(dqn, params["collect"]["samples"]),
        "",
        table(["task", "dense", "oracle", *[f"{m}: predictions x MACs" for m in models]], _cost_rows(params, tasks, models)),
        "",
        f"![task traces]({os.path.join(figures, 'tasks/traces.png')})",
        "",
    ]
    if t["gif"]:
        out += [" ".join(f"![{n}]({os.path.join(figures, f'tasks/{n}.gif')})" for n in tasks), ""]
    return out
