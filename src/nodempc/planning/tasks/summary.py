"""The tasks.json entry of a controller on a task: pooled statistics, per model seed, paired against the oracle."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from nodempc.planning.episodes import Episode
from nodempc.planning.tasks.base import Task
from nodempc.plants import acrobot
from nodempc.stats import mean_ci95, paired_difference, wilson_interval


def _summary(task: Task, rows: Sequence[dict[str, float]]) -> dict[str, Any]:
    """Statistics of the measured episodes (``Task.measure`` of each)."""
    n = len(rows)
    succ = int(sum(r["success"] for r in rows))
    out: dict[str, Any] = {"episodes": n, "success_rate": succ / n, "success_rate_ci95": list(wilson_interval(succ, n))}
    for key in ("steps", "effort", *([task.figure] if task.figure else [])):
        name = key if key == "fraction_up" else f"mean_{key}"  # stay_up's contract names its figure fraction_up
        mean, lo, hi = mean_ci95([r[key] for r in rows])
        out[name], out[f"{name}_ci95"] = mean, [lo, hi]
    out["median_steps"] = float(np.median([r["steps"] for r in rows]))
    out["mean_seconds"] = out["mean_steps"] * acrobot.DT
    return out


def summarize(task: Task, by_seed: Sequence[Sequence[Episode]], seeds: Sequence[int] | None = None,
              reference: Sequence[Episode] | None = None) -> dict[str, Any]:
    """The tasks.json entry of one controller on one task.

    Pooled over every (model seed, episode) pair: episodes, success rate with its Wilson interval, mean steps
    (to the goal, or the cap), effort and the task's own figure (``Task.figure``) with 95% intervals. With model
    ``seeds``: ``per_seed`` entries; with the oracle's episodes on the same seeds as ``reference``:
    ``paired_vs_oracle`` on the task's merit (``Task.merit``: steps, or stay_up's fraction up; see ``stats.paired_difference``).
    """
    measured = [[task.measure(e) for e in eps] for eps in by_seed]  # each episode once
    out = _summary(task, [r for rows in measured for r in rows])
    if seeds is not None:
        out["per_seed"] = [{"seed": int(s), **{k: v for k, v in _summary(task, rows).items() if k in ("episodes", "success_rate", "mean_steps",
                            "fraction_up")}} for s, rows in zip(seeds, measured, strict=True)]
    if reference is not None:
        if any([e.seed for e in reference] != [e.seed for e in eps] for eps in by_seed):
            raise ValueError("tasks.summarize: the reference ran other episode seeds; a paired comparison needs the same")
        key = task.merit
        values = np.array([[r[key] for r in rows] for rows in measured])
        pair = paired_difference(values, np.array([task.measure(e)[key] for e in reference]))
        out["paired_vs_oracle"] = {"figure": key, "mean_diff": pair.pop("mean_diff_steps"), **pair}  # of steps or fraction up
    return out
