"""The tasks.json entry of a controller on a task: statistics with each episode counted once, per model seed, every
episode's outcome, and the family of comparisons of one task (``stats``, docs/statistics.md)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from nodempc import stats
from nodempc.planning.episodes import Episode
from nodempc.planning.tasks.base import Task
from nodempc.plants import acrobot
from nodempc.stats import episode_means, mean_ci95, wilson_interval


def _summary(task: Task, rows: Sequence[Sequence[dict[str, float]]]) -> dict[str, Any]:
    """Statistics of (S, N) measured episodes (``Task.measure``), each episode averaged over the S model seeds first."""
    keys = ("success", "steps", "effort", *([task.figure] if task.figure else []))
    by_episode = {k: episode_means([[r[k] for r in seed] for seed in rows]) for k in keys}
    n = len(by_episode["steps"])
    succ = float(by_episode["success"].sum())
    out: dict[str, Any] = {"episodes": n, "model_seeds": len(rows), "success_rate": succ / n, "success_rate_ci95": list(wilson_interval(succ, n))}
    for key in keys[1:]:
        name = key if key == "fraction_up" else f"mean_{key}"  # stay_up's contract names its figure fraction_up
        mean, lo, hi = mean_ci95(by_episode[key])
        out[name], out[f"{name}_ci95"] = mean, [lo, hi]
    out["median_steps"] = float(np.median(by_episode["steps"]))
    out["mean_seconds"] = out["mean_steps"] * acrobot.DT
    return out


def summarize(task: Task, by_seed: Sequence[Sequence[Episode]], seeds: Sequence[int] | None = None) -> dict[str, Any]:
    """The tasks.json entry of one controller on one task, its S model ``seeds`` (None: a controller without) on the same episodes.

    Each episode is averaged over the model seeds first: ``episodes`` (N), success rate with its Wilson interval,
    mean steps (to the goal, or the cap), effort and the task's own figure (``Task.figure``) with 95% t intervals,
    all over the N episodes. With model ``seeds``: ``per_seed`` entries. ``outcomes``: the task's merit
    (``Task.merit``), success and steps of every (model seed, episode).
    """
    episode_seeds = [e.seed for e in by_seed[0]]
    if any([e.seed for e in eps] != episode_seeds for eps in by_seed):
        raise ValueError("tasks.summarize: the model seeds ran other episode seeds; a paired summary needs the same")
    measured = [[task.measure(e) for e in eps] for eps in by_seed]  # each episode once
    out = _summary(task, measured)
    if seeds is not None:
        out["per_seed"] = [{"seed": int(s), **{k: v for k, v in _summary(task, [rows]).items() if k in ("episodes", "success_rate", "mean_steps",
                            "fraction_up")}} for s, rows in zip(seeds, measured, strict=True)]
    out["outcomes"] = {"episode_seeds": episode_seeds, "model_seeds": None if seeds is None else [int(s) for s in seeds],
                       **{k: [[r[k] for r in rows] for rows in measured] for k in dict.fromkeys([task.merit, "success", "steps"])}}
    return out


def compare(task: Task, entries: Mapping[str, dict[str, Any]], models: Sequence[str], focus: str, *, margin_fraction: float,
            alpha: float, resamples: int, seed: int) -> None:
    """Add ``paired_vs_oracle`` to each learned controller's entry and ``paired_vs`` to the ``focus`` model's, on the task's
    merit, as one family (``stats.compare``): the comparisons of one task, which has one cost."""
    learned = [c for c in entries if c in models]
    if "oracle" not in entries or not learned:
        return
    values = {c: np.array(entries[c]["outcomes"][task.merit], dtype=np.float64) for c in ["oracle", *learned]}
    result = stats.compare(values, "oracle", focus if focus in learned else None, margin_fraction=margin_fraction, alpha=alpha,
                           resamples=resamples, seed=seed, higher_is_better=task.merit_higher_is_better, seeded=set(learned))
    for c in learned:
        entries[c]["paired_vs_oracle"] = {"figure": task.merit, **result[c]["vs_reference"]}  # of steps or fraction up
        for other, d in result[c].get("vs", {}).items():
            entries[c].setdefault("paired_vs", {})[other] = {"figure": task.merit, **d}
