"""Stage rates' statistics: a controller's entry at one control rate and the family of comparisons across rates."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from nodempc import stats
from nodempc.config import StatsParams
from nodempc.planning.episodes import Episode
from nodempc.stats import episode_means, mean_ci95, wilson_interval


def entry(by_seed: Sequence[Sequence[Episode]], dt: float) -> dict[str, Any]:
    """rates.json's entry of one controller at one rate: success and seconds to the line, each episode averaged over
    the model seeds first (n = episodes), per seed, and every episode's seconds (model seeds, episodes)."""
    seconds = np.array([[e.seconds for e in eps] for eps in by_seed])
    success = np.array([[e.terminated for e in eps] for eps in by_seed], dtype=np.float64)
    per_episode, succ = episode_means(seconds), episode_means(success)
    reached = seconds[success.astype(bool)]
    return {
        "answers": True,
        "dt": dt,
        "episodes": len(per_episode),
        "model_seeds": len(by_seed),
        "success_rate": float(succ.mean()),
        "success_rate_ci95": list(wilson_interval(float(succ.sum()), len(succ))),
        "mean_seconds": float(per_episode.mean()),  # episodes that never reach the line count the cap
        "mean_seconds_ci95": list(mean_ci95(per_episode)[1:]),
        "mean_seconds_reached": float(reached.mean()) if len(reached) else None,
        "mean_steps": float(np.mean([e.steps for eps in by_seed for e in eps])),
        "per_seed_success_rate": [float(np.mean([e.terminated for e in eps])) for eps in by_seed],
        "per_seed_mean_seconds": [float(np.mean([e.seconds for e in eps])) for eps in by_seed],
        "episode_seeds": [e.seed for e in by_seed[0]],
        "episode_seconds": seconds.tolist(),  # (model seeds, episodes), for paired comparisons at seed level
    }


def compare_rates(results: dict[str, dict[str, dict]], models: Sequence[str], first: str, stats_params: StatsParams) -> None:
    """The comparisons of rates.json, one family (one cost), decided together (``stats.decide``): at each rate each learned
    controller against the oracle (over model seeds), the NODE against each other model (Welch over seeds), and each
    controller against itself at the first rate (each model seed with itself; the oracle over episodes)."""
    family = []
    margin_of = {key: stats_params.equivalence_margin * by["oracle"]["mean_seconds"] for key, by in results.items() if "oracle" in by}
    boot = {"resamples": stats_params.bootstrap}
    for i, (key, by) in enumerate(results.items()):
        answering = {n: np.array(r["episode_seconds"]) for n, r in by.items() if r.get("answers")}
        for j, (name, values) in enumerate(answering.items()):
            r, seeded = by[name], name in models
            if seeded and "oracle" in answering:
                c = stats.vs_reference(values, answering["oracle"][0], margin_of[key], seed=[0, i, j], **boot)
                r["paired_vs_oracle"] = c
                family.append(c)
            reference = results[first].get(name, {})
            if key != first and reference.get("answers"):
                c = stats.vs_reference(values, np.array(reference["episode_seconds"]), stats_params.equivalence_margin * reference["mean_seconds"],
                                       seed=[1, i, j], replicate="seeds" if seeded else "episodes", **boot)
                r[f"paired_vs_{first}s"] = c
                family.append(c)
        if "node" in answering:
            for j, other in enumerate(n for n in answering if n in models and n != "node"):
                c = stats.between(answering["node"], answering[other], margin_of[key], seed=[2, i, j], **boot)
                by["node"].setdefault("paired_vs", {})[other] = c
                family.append(c)
    stats.decide(family, stats_params.alpha)
    for c in family:
        c["mean_diff_seconds"] = c.pop("mean_diff")
