"""The report's data-efficiency section: the data-size study (presets/results/datasize.json), then the model-based RL
loop beside the model-free agents (``report.loop``), each shown only once it has been run."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

from nodempc.report import loop
from nodempc.report.tables import table

MODELS = ("gru", "mlp", "node")


def _cell(rows: Sequence[Mapping[str, Any]]) -> str:
    """Success, the mean over the model seeds (min-max of the seeds), and mean steps."""
    if not rows:
        return "-"
    sr = [r["success_rate"] for r in rows]
    steps = sum(r["mean_steps"] for r in rows) / len(rows)
    spread = f" ({min(sr):.0%}-{max(sr):.0%})" if min(sr) != max(sr) else ""
    vh = f"{rows[0]['valid_horizon_energy_bounded']:.0f}/{rows[0]['valid_horizon_swing_up']:.0f}"
    return f"{sum(sr) / len(sr):.0%}{spread}, {steps:.0f} st, vh {vh}"


def smallest(rows: Sequence[Mapping[str, Any]], start: str, model: str) -> dict[str, int | None]:
    """The smallest dataset from which ``model`` passes at every larger size run too: every seed swinging up in all its
    episodes (``all_seeds_100pct``), and its mean steps over seeds within 10% of the oracle's (``steps_within_10pct``);
    None where the largest size run fails. (The first size that passes is no threshold when a larger one fails again.)"""
    sizes = sorted({r["transitions"] for r in rows if r["start"] == start and r["model"] == model})
    by_size = {n: [r for r in rows if r["start"] == start and r["model"] == model and r["transitions"] == n] for n in sizes}

    def threshold(passes: Any) -> int | None:
        found = None
        for n in reversed(sizes):  # from the largest down, while every size passes
            if not passes(by_size[n]):
                break
            found = n
        return found

    full = threshold(lambda mine: all(r["success_rate"] == 1.0 for r in mine))
    near = threshold(lambda mine: sum(r["mean_steps"] for r in mine) / len(mine) <= 1.1 * mine[0]["oracle_mean_steps"])
    return {"all_seeds_100pct": full, "steps_within_10pct": near}


def seed_level_vs_oracle(study: Sequence[Mapping[str, Any]], start: str, margin_fraction: float = 0.02,
                         alpha: float = 0.05) -> dict[int, dict[str, dict[str, Any]]]:
    """{size: {model: comparison}} of one start's rows: each model seed's mean steps minus the oracle's (the same episode
    seeds), tested over the seeds (``stats.vs_reference`` on one value per seed), decided as one family (Holm)."""
    from nodempc import stats

    out: dict[int, dict[str, dict[str, Any]]] = {}
    family = []
    for n in sorted({r["transitions"] for r in study if r["start"] == start}):
        for m in MODELS:
            mine = sorted((r for r in study if r["start"] == start and r["transitions"] == n and r["model"] == m), key=lambda r: r["seed"])
            if not mine:
                continue
            oracle = mine[0]["oracle_mean_steps"]
            c = stats.vs_reference([[r["mean_steps"]] for r in mine], [oracle], margin_fraction * oracle, seed=[n, MODELS.index(m)])
            out.setdefault(n, {})[m] = c
            family.append(c)
    stats.decide(family, alpha)
    return out


def _verdict_cell(c: Mapping[str, Any] | None) -> str:
    if not c:
        return "-"
    sl = c["seed_level"]
    if sl["ci95"] is None:
        return f"{sl['mean_diff']:+.1f} (one seed)"
    lo, hi = sl["ci95"]
    return f"{sl['mean_diff']:+.1f} [{lo:+.1f}, {hi:+.1f}]: {c['verdict']}"


def _replicates(study: Sequence[Mapping[str, Any]], summary: Mapping[str, Any]) -> str:
    """What a replicate is in the rows read, and which commits the experiments ran on."""
    shared = sorted({r.get("experiment", "?") for r in study if r.get("data", "shared") == "shared"} - {"default"})
    commits = sorted({(p or {}).get("commit") or "unknown" for p in (summary.get("experiments") or {}).values()})
    made = f" The experiments ran at commit{'s' if len(commits) > 1 else ''} {', '.join(f'`{c[:8]}`' for c in commits)}." if commits else ""
    if not shared:
        return "each replicate is the pipeline at its own seed: its own dataset and model, so the intervals hold the data's variance." + made
    return (f"**{len(shared)} of its experiments share one dataset among their model seeds** (the older layout): their seed-level "
            "intervals hold the training's variance only, not the data's; `python -m nodempc.studies.datasize run` reruns the study "
            "with a dataset per replicate." + made)


def datasize_section(summary: Mapping[str, Any] | None, figure: str | None, margin_fraction: float = 0.02, alpha: float = 0.05) -> list[str]:
    if not summary or not summary.get("rows"):
        return []
    study = summary["rows"]
    out = [
        "## Data efficiency: how few random transitions each model needs",
        "",
        "The data-size study (`python -m nodempc.studies.datasize run`): the whole pipeline at each dataset size as a DVC experiment, "
        f"every model with its seeds, episode length {summary['rules']['episode_length']} and "
        f"{summary['rules']['iterations']} iterations (validation picks the checkpoint), evaluated by the pipeline's own "
        "horizon and MPC stages (20 Gymnasium episodes from reset with each model seed). Each cell: MPC success, the mean over "
        "the model seeds (their range), mean steps, and the valid horizon [steps] on `energy_bounded` / `swing_up` (mean over seeds).",
        "",
        loop.source_line("presets/results/datasize.json", summary).removesuffix(".") + " for the oldest experiment it reads; "
        + _replicates(study, summary),
        "",
    ]
    for start in sorted({r["start"] for r in study}):
        sizes = sorted({r["transitions"] for r in study if r["start"] == start})
        rows = []
        for n in sizes:
            mine = [r for r in study if r["start"] == start and r["transitions"] == n]
            oracle = mine[0]["oracle_mean_steps"]
            rows.append([str(n), f"{oracle:.0f} st", *[_cell([r for r in mine if r["model"] == m]) for m in MODELS]])
        out += [f"`{start}` random data:", "", table(["transitions", "oracle", *MODELS], rows), ""]
        paired = seed_level_vs_oracle(study, start, margin_fraction, alpha)
        if paired:
            out += ["Mean steps against the oracle's at seed level (`docs/statistics.md`): each model seed's mean steps minus the "
                    "oracle's on the same 20 episode seeds, a 95% t interval over the model seeds, and the verdict with Holm's "
                    f"correction over this table's {sum(len(by) for by in paired.values())} comparisons and two one-sided tests "
                    f"within ±{margin_fraction:.0%} of the oracle's steps for equivalence: which model needs fewer transitions for "
                    "near-oracle control.", "",
                    table(["transitions", *MODELS], [[f"{int(n):,}", *[_verdict_cell(by.get(m)) for m in MODELS]] for n, by in paired.items()]),
                    ""]
        small = {m: smallest(study, start, m) for m in MODELS}  # from the rows: the rule of this code, not the file's
        largest = max(r["transitions"] for r in study if r["start"] == start)
        out += [f"Smallest dataset from which every larger size run (up to {largest:,}) also has every seed swinging up in all 20 "
                "episodes / mean steps within 10% of the oracle's: "
                + "; ".join(f"{m} {_n(small[m]['all_seeds_100pct'], largest)} / {_n(small[m]['steps_within_10pct'], largest)}"
                            for m in MODELS) + ".", ""]
    if figure:
        out += [f"![data-size study]({figure})", ""]
    return out


def _diff(p: Mapping[str, Any] | None) -> str:
    if not p:
        return "-"
    lo, hi = p["ci95"]
    return f"{p['mean_diff_steps']:+.1f} [{lo:+.1f}, {hi:+.1f}]"


def _n(x: int | None, largest: int | None = None) -> str:
    if x is None:
        return "none" if largest is None else f"not by {largest:,}"
    return f"{x:,}"


def section(summary: Mapping[str, Any] | None, dqn: Mapping[str, Any] | None, results_rel: str,
            mbrl: Mapping[str, Any] | None = None, loop_figure: str | None = None, stats: Mapping[str, Any] | None = None) -> list[str]:
    """The data-efficiency section: the data-size study, then the loop beside the model-free agents (``report.loop``);
    ``stats``: params.yaml's ``stats`` (the equivalence margin and alpha of the verdicts)."""
    fig = os.path.join(results_rel, "datasize.png") if summary and summary.get("rows") else None
    st = stats or {"equivalence_margin": 0.02, "alpha": 0.05}
    return [*datasize_section(summary, fig, st["equivalence_margin"], st["alpha"]), *loop.section(mbrl, dqn, loop_figure, st),
            *loop.model_free_section(dqn)]
