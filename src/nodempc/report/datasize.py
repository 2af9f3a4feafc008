"""The report's data-efficiency section: the data-size study (presets/results/datasize.json), the model-based RL
loop (metrics/mbrl.json) and the model-free peer (benchmarks/dqn.json), each shown only once it has been run."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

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
        table(["env transitions", "success", "mean return", "mean steps"], rows),
        "",
    ]


BUDGETS = (500, 1000, 2000)  # env transitions at which the loop's targets are read


def at_budget(rounds: Sequence[Mapping[str, Any]], budget: int) -> Mapping[str, Any] | None:
    """The last evaluation of one seed's curve taken with at most ``budget`` env transitions (None if none)."""
    within = [r for r in rounds if r["transitions"] <= budget]
    return within[-1] if within else None


def first_reaching(rounds: Sequence[Mapping[str, Any]], success: float, ret: float) -> int | None:
    """Env transitions of the first evaluation with success >= ``success`` and mean return >= ``ret``."""
    return next((int(r["transitions"]) for r in rounds if r["success_rate"] >= success and r["mean_return"] >= ret), None)


def budget_cell(per_seed: Sequence[Sequence[Mapping[str, Any]]], budget: int) -> str:
    got = [at_budget(rs, budget) for rs in per_seed]
    if any(g is None for g in got):
        return "-"
    sr = sum(g["success_rate"] for g in got) / len(got)
    ret = sum(g["mean_return"] for g in got) / len(got)
    at = sum(g["transitions"] for g in got) / len(got)
    return f"{sr:.0%}, {ret:.1f} (at {at:,.0f})"


def firsts(per_seed: Sequence[Sequence[Mapping[str, Any]]], success: float, ret: float) -> str:
    hits = [first_reaching(rs, success, ret) for rs in per_seed]
    return " / ".join("never" if h is None else f"{h:,}" for h in hits)


def loop_curves(mbrl: Mapping[str, Any] | None, dqn: Mapping[str, Any] | None) -> dict[str, list[list[Mapping[str, Any]]]]:
    """Each controller's per-seed curves: the loops' rounds (random-data-only entries, ``<key>@<n>``, left out) and DQN's."""
    curves = {k: [s["rounds"] for s in v["per_seed"]] for k, v in sorted((mbrl or {}).items()) if "@" not in k}
    if dqn and "dqn" in dqn:
        curves["dqn"] = [s["rounds"] for s in dqn["dqn"]["per_seed"]]
    return curves


def mbrl_section(mbrl: Mapping[str, Any] | None, dqn: Mapping[str, Any] | None, figure: str | None) -> list[str]:
    if not mbrl:
        return []
    curves = loop_curves(mbrl, dqn)
    any_cfg = next(v["per_seed"][0]["config"] for k, v in mbrl.items() if "@" not in k)
    rows = [[k, str(len(c)), *[budget_cell(c, b) for b in BUDGETS], firsts(c, 0.95, -80), firsts(c, 0.95, -70)] for k, c in curves.items()]
    out = [
        "## The model-based RL loop beside DQN",
        "",
        "`python -m nodempc.studies.mbrl` ([`metrics/mbrl.json`](../metrics/mbrl.json)): each loop gets only what an agent on Acrobot-v1 gets, "
        f"episodes from Gymnasium's reset and its own actions. It starts from {any_cfg['initial_transitions']} random transitions "
        f"(episodes of {any_cfg['initial_episode_length']} steps); each round trains on everything so far (warm-started), is evaluated "
        f"with MPC on the {any_cfg['eval_episodes']} episode seeds from {any_cfg['eval_seed']} (the mpc stage's and DQN's, never used to "
        f"collect), then collects {any_cfg['episodes_per_round']} MPC episodes of at most {any_cfg['collect_max_steps']} steps with "
        f"epsilon = {any_cfg['epsilon']} random actions. `<model>_x<K>`: an ensemble of K bootstrapped members, planned with "
        "trajectory sampling over them. DQN: `benchmarks/dqn.py`, evaluated the same way at its checkpoints.",
        "",
        "Cells: success and mean return at the last evaluation within the budget of env transitions, and the transitions it was "
        "taken at (mean over seeds; `-`: a seed has no evaluation that early; a loop that stopped earlier shows its last); "
        "then, per seed, the env transitions of its first evaluation with >= 95% success and mean "
        "return >= -80 (the target: <= 1,000), and with >= -70 (target: <= 2,000).",
        "",
        table(["controller", "seeds", *[f"<= {b:,}" for b in BUDGETS], ">= 95% and >= -80 at", ">= 95% and >= -70 at"], rows),
        "",
    ]
    if figure:
        out += [f"![return and success against env transitions]({figure})", ""]
    random_only = {k: v for k, v in mbrl.items() if "@" in k}
    if random_only:
        cells = [[k.partition("@")[2], k.partition("@")[0], str(len(v["per_seed"])), f"{v['rounds'][0]['success_rate']:.0%}",
                  f"{v['rounds'][0]['mean_return']:.1f}", f"{v['rounds'][0]['mean_steps']:.0f}", _vs_single(k, mbrl)]
                 for k, v in sorted(random_only.items(), key=lambda kv: (int(kv[0].partition("@")[2]), kv[0]))]
        out += ["Random data alone (the loop's round 0 at other sizes, `--rounds 0 --initial N`): the ensemble against the single "
                "model on the same reset-only random transitions (the same seed draws the same data), mean over seeds. Last column: "
                "the ensemble's steps minus the single model's, paired over the same seeds and episode seeds, 95% t interval.", "",
                table(["random transitions", "controller", "seeds", "success", "mean return", "mean steps", "vs single [steps]"], cells), ""]
    return out


def ensemble_vs_single(ensemble: Mapping[str, Any], single: Mapping[str, Any]) -> dict[str, Any] | None:
    """Round 0's steps of an ensemble minus the single model's, paired by seed and episode seed (None without episodes):
    ``stats.vs_reference`` of the per-seed differences (the seed is the replicate; no equivalence margin)."""
    from nodempc.stats import vs_reference

    by_seed = {s["config"]["seed"]: s["rounds"][0].get("episode_steps") for s in single["per_seed"]}
    pairs = [(s["rounds"][0].get("episode_steps"), by_seed.get(s["config"]["seed"])) for s in ensemble["per_seed"]]
    if not pairs or any(a is None or b is None or len(a) != len(b) for a, b in pairs):
        return None
    import numpy as np

    diffs = np.array([np.subtract(a, b) for a, b in pairs], dtype=np.float64)  # (seeds, episodes)
    out = vs_reference(diffs, np.zeros(diffs.shape[1]), margin=0.0)
    return {"mean_diff_steps": out.pop("mean_diff"), **out}


def _vs_single(key: str, mbrl: Mapping[str, Any]) -> str:
    name, _, n = key.partition("@")
    if "_x" not in name:
        return ""
    single = mbrl.get(f"{name.split('_x')[0]}@{n}")
    p = ensemble_vs_single(mbrl[key], single) if single else None
    return f"{_diff(p)}: {p['verdict']}" if p else "-"


def section(summary: Mapping[str, Any] | None, dqn: Mapping[str, Any] | None, results_rel: str,
            mbrl: Mapping[str, Any] | None = None, loop_figure: str | None = None, stats: Mapping[str, Any] | None = None) -> list[str]:
    """The data-efficiency section; ``stats``: params.yaml's ``stats`` (the equivalence margin and alpha of the verdicts)."""
    fig = os.path.join(results_rel, "datasize.png") if summary and summary.get("rows") else None
    st = stats or {"equivalence_margin": 0.02, "alpha": 0.05}
    return [*datasize_section(summary, fig, st["equivalence_margin"], st["alpha"]), *mbrl_section(mbrl, dqn, loop_figure), *dqn_section(dqn)]
