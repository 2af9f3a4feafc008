"""The report's data-efficiency section: the data-size study (presets/results/datasize.json) and the model-free
peer (benchmarks/dqn.json), each shown only once it has been run."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

MODELS = ("gru", "mlp", "node")


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def _cell(rows: Sequence[Mapping[str, Any]]) -> str:
    """Success over the seeds' pooled episodes (min-max of the seeds) and mean steps."""
    if not rows:
        return "-"
    sr = [r["success_rate"] for r in rows]
    steps = sum(r["mean_steps"] for r in rows) / len(rows)
    spread = f" ({min(sr):.0%}-{max(sr):.0%})" if min(sr) != max(sr) else ""
    vh = f"{rows[0]['valid_horizon_energy_bounded']:.0f}/{rows[0]['valid_horizon_swing_up']:.0f}"
    return f"{sum(sr) / len(sr):.0%}{spread}, {steps:.0f} st, vh {vh}"


def datasize_section(summary: Mapping[str, Any] | None, figure: str | None) -> list[str]:
    if not summary or not summary.get("rows"):
        return []
    table = summary["rows"]
    out = [
        "## Data efficiency: how few random transitions each model needs",
        "",
        "The data-size study (`python -m nodempc.datasize run`): the whole pipeline at each dataset size as a DVC experiment, "
        f"every model with its seeds, episode length {summary['rules']['episode_length']} and "
        f"{summary['rules']['iterations']} iterations (validation picks the checkpoint), evaluated by the pipeline's own "
        "horizon and MPC stages (20 Gymnasium episodes from reset with each model seed). Each cell: MPC success pooled over "
        "the seeds (their range), mean steps, and the valid horizon [steps] on `energy_bounded` / `swing_up` (mean over seeds).",
        "",
    ]
    for start in sorted({r["start"] for r in table}):
        sizes = sorted({r["transitions"] for r in table if r["start"] == start})
        rows = []
        for n in sizes:
            mine = [r for r in table if r["start"] == start and r["transitions"] == n]
            oracle = mine[0]["oracle_mean_steps"]
            rows.append([str(n), f"{oracle:.0f} st", *[_cell([r for r in mine if r["model"] == m]) for m in MODELS]])
        out += [f"`{start}` random data:", "", _table(["transitions", "oracle", *MODELS], rows), ""]
        paired = summary.get("vs_oracle", {}).get(start, {})
        if paired:
            out += ["Mean steps against the oracle's, paired over the same episode seeds (each model's seeds averaged first; 95% t "
                    "interval): the interval-based answer to which model needs fewer transitions for near-oracle control.", "",
                    _table(["transitions", *MODELS], [[f"{int(n):,}", *[_diff(by.get(m)) for m in MODELS]] for n, by in paired.items()]), ""]
        small = summary["smallest"].get(start, {})
        out += ["Smallest dataset at which every seed swings up in all 20 episodes / mean steps within 10% of the oracle's: "
                + "; ".join(f"{m} {_n(small.get(m, {}).get('all_seeds_100pct'))} / {_n(small.get(m, {}).get('steps_within_10pct'))}"
                            for m in MODELS) + ".", ""]
    if figure:
        out += [f"![data-size study]({figure})", ""]
    return out


def _diff(p: Mapping[str, Any] | None) -> str:
    if not p:
        return "-"
    lo, hi = p["ci95"]
    return f"{p['mean_diff_steps']:+.1f} [{lo:+.1f}, {hi:+.1f}]"


def _n(x: int | None) -> str:
    return "none of the sizes" if x is None else f"{x:,}"


def dqn_section(dqn: Mapping[str, Any] | None) -> list[str]:
    if not dqn or "dqn" not in dqn:
        return []
    d = dqn["dqn"]
    seeds = [s["seed"] for s in d["per_seed"]]
    lo, hi = d["protocol"]["eval_seeds"]
    rows = [[f"{r['transitions']:,}", f"{r['success_rate']:.0%}", f"{r['mean_return']:.1f}", f"{r['mean_steps']:.0f}"] for r in d["rounds"]]
    return [
        "### The model-free peer: DQN",
        "",
        f"`python benchmarks/dqn.py` ([`benchmarks/dqn.json`](../benchmarks/dqn.json)): Stable-Baselines3 DQN with the RL Zoo's "
        f"Acrobot-v1 hyperparameters, agent seeds {', '.join(map(str, seeds))}; its greedy policy evaluated at each checkpoint on "
        f"episode seeds {lo}-{hi} (the MPC evaluation's), mean over agent seeds. First checkpoint at >= 95% success: "
        f"{_n(d['transitions_to_95'])} env transitions.",
        "",
        _table(["env transitions", "success", "mean return", "mean steps"], rows),
        "",
    ]


def section(summary: Mapping[str, Any] | None, dqn: Mapping[str, Any] | None, results_rel: str) -> list[str]:
    fig = os.path.join(results_rel, "datasize.png") if summary and summary.get("rows") else None
    return [*datasize_section(summary, fig), *dqn_section(dqn)]
