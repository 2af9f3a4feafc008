"""The report's section on the model-based loop (metrics/mbrl.json) beside the model-free agents (benchmarks/dqn.json).

Every curve is read against training transitions: the env steps an agent learned from (the loop's data; DQN's and
QR-DQN's replay), never its evaluation episodes. A budget cell is the last evaluation taken with at most that many
training transitions; it stays empty where a run stopped short of the budget before its protocol's end (an ensemble
that ran fewer rounds than the single models, a model-free run trained for fewer steps). Intervals are over the
replicates, the loop or agent seeds (each with its own data), never over episodes; loop against model-free agent is
Welch's t over those seeds (``stats.between``), one Holm family per table.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nodempc import stats
from nodempc.provenance import PIPELINE, is_stale
from nodempc.report.plotting import COLORS, _save, plt
from nodempc.report.tables import table

# The entry points of the results this report judges current or stale (its stage depends on their code: dvc.yaml).
JUDGED = ("nodempc.studies.mbrl", "benchmarks/dqn.py", "nodempc.studies.observe", "nodempc.studies.pixels",
          "benchmarks/pixels_latency.py", "benchmarks/pixels_horizon.py", "nodempc.studies.plants", PIPELINE)
BUDGETS = (250, 500, 1000, 2000, 5000, 10_000)  # training transitions at which the curves are read
VERSUS_BUDGETS = (500, 1000, 2000)
MAX_STEPS = 500  # Acrobot-v1's episode cap: returns lie in [-500, 0]  # where the loop is held against the low-budget model-free agents
MODEL_FREE = {
    "dqn": "DQN, the RL Zoo's settings (tuned by the Zoo for 100k steps)",
    "dqn_low": "DQN, exploration, target updates and replay ratio tuned for 10k steps",
    "qrdqn": "QR-DQN (sb3-contrib), the RL Zoo's settings (its best on Acrobot-v1)",
    "qrdqn_low": "QR-DQN with DQN's 10k-step settings",
}
KNOWS_TEXT = {
    "physics": "the plant's masses and inertias (the energy term of `hybrid`)",
    "shaping": "tip height and tip speed from the predicted angles, no masses or g",
    "reward": "the env's -1 per step and termination only",
}


def curves(mbrl: Mapping[str, Any] | None, dqn: Mapping[str, Any] | None) -> dict[str, dict[str, Any]]:
    """{controller: {"per_seed": [rounds], "reach": [budget each seed's run stands for], "knows", "entry", "kind"}}:
    the loops (random-data-only entries, ``<key>@<n>``, left out) and the model-free agents."""
    loops = {k: v for k, v in sorted((mbrl or {}).items()) if "@" not in k}
    full = max((s["config"]["rounds"] for v in loops.values() for s in v["per_seed"]), default=0)
    out: dict[str, dict[str, Any]] = {}
    for k, v in loops.items():
        reach = [math.inf if s["config"]["rounds"] >= full else s["rounds"][-1]["transitions"] for s in v["per_seed"]]
        out[k] = {"per_seed": [s["rounds"] for s in v["per_seed"]], "reach": reach, "knows": v.get("knows", "physics"),
                  "entry": v, "kind": "loop"}
    for k, v in sorted((dqn or {}).items()):
        if isinstance(v, dict) and "per_seed" in v:
            steps = v.get("protocol", {}).get("steps", v["rounds"][-1]["transitions"])
            out[k] = {"per_seed": [s["rounds"] for s in v["per_seed"]], "reach": [steps] * len(v["per_seed"]),
                      "knows": v.get("knows", "reward"), "entry": v, "kind": "model-free"}
    return out


def at_budget(rounds: Sequence[Mapping[str, Any]], budget: int, reach: float = math.inf) -> Mapping[str, Any] | None:
    """The last evaluation of one seed's curve taken with at most ``budget`` training transitions; None if there is
    none, or if the run stopped (at ``reach`` transitions) before the budget and before its protocol's end."""
    within = [r for r in rounds if r["transitions"] <= budget]
    return within[-1] if within and reach >= budget else None


def budget_cell(curve: Mapping[str, Any], budget: int) -> str:
    got = [at_budget(rs, budget, reach) for rs, reach in zip(curve["per_seed"], curve["reach"], strict=True)]
    if any(g is None for g in got):
        return ""
    sr = np.mean([g["success_rate"] for g in got])
    ret, lo, hi = stats.mean_ci95([g["mean_return"] for g in got])
    lo, hi = max(lo, -MAX_STEPS), min(hi, 0.0)  # a t interval over few seeds can leave the returns' range: clipped to it
    at = np.mean([g["transitions"] for g in got])
    ci = f" [{lo:.0f}, {hi:.0f}]" if len(got) > 1 else ""
    return f"{sr:.0%}, {ret:.0f}{ci} @{at:,.0f}"


def first_reaching(rounds: Sequence[Mapping[str, Any]], success: float, ret: float) -> int | None:
    """Training transitions of the first evaluation with success >= ``success`` and mean return >= ``ret``."""
    return next((int(r["transitions"]) for r in rounds if r["success_rate"] >= success and r["mean_return"] >= ret), None)


def firsts(curve: Mapping[str, Any], success: float, ret: float) -> str:
    hits = [first_reaching(rs, success, ret) for rs in curve["per_seed"]]
    return " / ".join("never" if h is None else f"{h:,}" for h in hits)


def budget_rows(cs: Mapping[str, Mapping[str, Any]]) -> list[list[str]]:
    return [[f"`{k}`", c["knows"], str(len(c["per_seed"])), *[budget_cell(c, b) for b in BUDGETS], firsts(c, 0.95, -80)]
            for k, c in cs.items()]


BUDGET_HEADER = ["controller", "knows", "seeds", *[f"<= {b:,}" for b in BUDGETS], ">= 95% and >= -80 at (per seed)"]


def _steps_at(curve: Mapping[str, Any], budget: int) -> np.ndarray | None:
    """(seeds, episodes) steps of each evaluation episode at the budget (None where a seed has none)."""
    got = [at_budget(rs, budget, reach) for rs, reach in zip(curve["per_seed"], curve["reach"], strict=True)]
    if any(g is None or "episode_steps" not in g for g in got):
        return None
    rows = [g["episode_steps"] for g in got]
    return np.array(rows, dtype=np.float64) if len({len(r) for r in rows}) == 1 else None


def versus_model_free(cs: Mapping[str, Mapping[str, Any]], margin_fraction: float, alpha: float,
                      resamples: int = 2000) -> list[dict[str, Any]]:
    """Each loop against each low-budget model-free agent at ``VERSUS_BUDGETS``: steps on the same evaluation episodes,
    Welch over the seeds of each side (``stats.between``), decided as one family (Holm)."""
    family = []
    peers = [k for k in cs if cs[k]["kind"] == "model-free" and k.endswith("_low")]
    for b in VERSUS_BUDGETS:
        for loop in (k for k in cs if cs[k]["kind"] == "loop"):
            mine = _steps_at(cs[loop], b)
            for peer in peers:
                theirs = _steps_at(cs[peer], b)
                if mine is None or theirs is None or mine.shape[1] != theirs.shape[1]:
                    continue
                c = stats.between(mine, theirs, margin_fraction * float(theirs.mean()), resamples=resamples, seed=[b, len(family)])
                family.append({"budget": b, "loop": loop, "peer": peer, **c})
    stats.decide(family, alpha)
    return family


def _versus_row(c: Mapping[str, Any]) -> list[str]:
    sl = c["seed_level"]
    diff = f"{sl['mean_diff']:+.1f}" + (f" [{sl['ci95'][0]:+.1f}, {sl['ci95'][1]:+.1f}]" if sl["ci95"] else " (one seed)")
    return [f"{c['budget']:,}", f"`{c['loop']}`", f"`{c['peer']}`", f"{sl['n']} / {sl['n_other']}", diff, c["verdict"]]


def is_current(entry: Mapping[str, Any] | None) -> bool:
    """Whether a result records provenance and the code it names is the code now."""
    prov = (entry or {}).get("provenance")
    return isinstance(prov, dict) and "code_digest" in prov and is_stale(prov) is None


def made_by(entry: Mapping[str, Any] | None) -> str:
    """Where one result came from and whether its code has changed since: a table cell."""
    prov = (entry or {}).get("provenance")
    if not isinstance(prov, dict) or "code_digest" not in prov:
        return "**older code** (no provenance)"
    why = is_stale(prov)
    commit = f"`{(prov.get('commit') or 'unknown')[:8]}`{' (dirty)' if prov.get('dirty') else ''}"
    return f"{commit}, current" if why is None else f"{commit}, **stale**: {why}"


def source_line(path: str, entry: Mapping[str, Any] | None) -> str:
    """The source sentence of a study section: the file, its entry point and commit, and whether its code has changed since."""
    prov = (entry or {}).get("provenance")
    where = f"`{prov['entry']}`, " if isinstance(prov, dict) and "entry" in prov else ""
    return f"Source: [`{path}`](../{path}) ({where}{made_by(entry)})."


def _knowledge_rows(cs: Mapping[str, Mapping[str, Any]]) -> list[list[str]]:
    rows = []
    for k, c in cs.items():
        e = c["entry"]
        if c["kind"] == "loop":
            cfg = e["per_seed"][0]["config"]
            digests = {s.get("initial_data_digest") for s in e["per_seed"]}
            own = "own data per seed" if None not in digests and len(digests) == len(e["per_seed"]) else "**seeds share their data**"
            seen = f"{cfg['initial_transitions']} random transitions from resets, then its own episodes ({own}); {cfg['rounds']} rounds"
        else:
            seen = f"its own episodes from resets, {e['protocol']['steps']:,} steps; {MODEL_FREE.get(k, k)}"
        rows.append([f"`{k}`", c["knows"], seen, made_by(e)])
    return rows


def section(mbrl: Mapping[str, Any] | None, dqn: Mapping[str, Any] | None, figure: str | None,
            st: Mapping[str, Any] | None = None) -> list[str]:
    """The loop beside the model-free agents; nothing before the loop has run."""
    if not mbrl:
        return []
    st = st or {"equivalence_margin": 0.02, "alpha": 0.05, "bootstrap": 2000}
    cs = curves(mbrl, dqn)
    loop_cfg = next((c["entry"]["per_seed"][0]["config"] for c in cs.values() if c["kind"] == "loop"), None)
    out = ["## The model-based RL loop beside DQN and QR-DQN", ""]
    if loop_cfg:
        out += [
            "`python -m nodempc.studies.mbrl` ([`metrics/mbrl.json`](../metrics/mbrl.json)): each loop starts from "
            f"{loop_cfg['initial_transitions']} random transitions in episodes of {loop_cfg['initial_episode_length']} steps from "
            "Gymnasium's reset, its reset seeds drawn from the loop seed; each round trains through the pipeline's `fit_seeds` "
            "(the pipeline's codec and optimiser params, warm-started, validation episodes assigned once as they arrive), is "
            f"evaluated with MPC on the {loop_cfg['eval_episodes']} episodes from {loop_cfg['eval_seed']} (the mpc stage's, DQN's "
            f"too, never used to collect), then collects {loop_cfg['episodes_per_round']} MPC episodes of at most "
            f"{loop_cfg['collect_max_steps']} steps with epsilon = {loop_cfg['epsilon']} random actions. Its settings were chosen "
            "on the tuning episodes by `benchmarks/loop_tuning.py` ([`benchmarks/loop_tuning.json`](../benchmarks/loop_tuning.json)); "
            "DQN's low-budget ones by `benchmarks/dqn.py --tune` ([`benchmarks/dqn_tuning.json`](../benchmarks/dqn_tuning.json)).",
            "",
        ]
    out += [
        "What each controller knows beyond what Acrobot-v1 gives every agent, the data it saw, and the code that made it "
        "(`make status` lists every stale study result). "
        + "; ".join(f"`{k}`: {v}" for k, v in KNOWS_TEXT.items()) + ". No agent here saw a simulator-set start.",
        "",
        table(["controller", "knows", "data", "made by"], _knowledge_rows(cs)),
        "",
        "Cells: success and mean return at the last evaluation within the budget of training transitions (mean over seeds, the "
        "return's 95% t interval over seeds, clipped to the returns' range [-500, 0]), and the transitions it was taken at; "
        "empty where a run stopped before the budget and before its protocol's end. Last column: each seed's first evaluation "
        "with >= 95% success and mean return >= -80.",
        "",
        table(BUDGET_HEADER, budget_rows(cs)),
        "",
    ]
    if figure:
        out += [f"![return and success against training transitions]({figure})", ""]
    family = versus_model_free(cs, st["equivalence_margin"], st["alpha"], st.get("bootstrap", 2000))
    if family:
        out += [f"Each loop against each low-budget model-free agent at the same budget: mean steps on the same evaluation "
                f"episodes, loop minus agent (negative: the loop swings up sooner), a 95% Welch interval over the two sides' seeds; "
                f"verdicts with Holm's correction over these {len(family)} comparisons, equivalence within ±"
                f"{st['equivalence_margin']:.0%} of the agent's mean steps (`docs/statistics.md`).", "",
                table(["budget", "loop", "agent", "seeds", "steps, loop - agent", "verdict"], [_versus_row(c) for c in family]), ""]
    out += random_data_alone(mbrl)
    return out


MODEL_FREE_STYLE = {"dqn": ("black", ":"), "dqn_low": ("black", "-"), "qrdqn": ("dimgray", ":"), "qrdqn_low": ("dimgray", "-")}


def figure(curves: Mapping[str, Mapping[str, Any]], path: str | Path) -> None:
    """Mean return and success of the evaluation episodes against training transitions, log x: one line per controller
    (mean over its seeds, round by round; band: the seeds' range), the model-based loops beside the model-free agents.

    ``curves``: ``curves``. Loops: the model's colour, solid when it knows ``shaping``, dashed with
    ``physics``, dotted with ``reward``, dash-dotted for an ensemble; the model-free agents in black and gray."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, c in curves.items():
        per_seed = c["per_seed"]
        n = min(len(s) for s in per_seed)
        x = np.mean([[r["transitions"] for r in s[:n]] for s in per_seed], 0)
        if name in MODEL_FREE_STYLE:
            color, ls = MODEL_FREE_STYLE[name]
        else:
            color = COLORS.get(name.split("_x")[0].split("-")[0], "tab:purple")
            ls = "--" if c.get("knows") == "physics" else ":" if c.get("knows") == "reward" else "-." if "_x" in name else "-"
        for ax, key in zip(axes, ("mean_return", "success_rate"), strict=True):
            y = np.array([[r[key] for r in s[:n]] for s in per_seed])
            ax.plot(x, y.mean(0), marker="o", ms=3, label=f"{name} ({c.get('knows', '?')})", color=color, ls=ls)
            if len(per_seed) > 1:
                ax.fill_between(x, y.min(0), y.max(0), color=color, alpha=0.10, lw=0)
    for level in (-80, -100):
        axes[0].axhline(level, color="gray", lw=0.6, ls="--")
    label = "training transitions (evaluation episodes not counted)"
    axes[0].set(xscale="log", xlabel=label, ylabel="mean return (evaluation episodes)", title="Return against training transitions",
                ylim=(-510, -50))
    axes[1].set(xscale="log", xlabel=label, ylabel="success rate", title="Swing-up success", ylim=(-0.03, 1.03))
    axes[0].legend(fontsize=7)
    _save(fig, path)


def random_data_alone(mbrl: Mapping[str, Any]) -> list[str]:
    random_only = {k: v for k, v in mbrl.items() if "@" in k}
    if not random_only:
        return []
    cells = [[k.partition("@")[2], f"`{k.partition('@')[0]}`", str(len(v["per_seed"])), f"{v['rounds'][0]['success_rate']:.0%}",
              f"{v['rounds'][0]['mean_return']:.1f}", f"{v['rounds'][0]['mean_steps']:.0f}", _vs_single(k, mbrl), made_by(v)]
             for k, v in sorted(random_only.items(), key=lambda kv: (int(kv[0].partition("@")[2]), kv[0]))]
    return ["Random data alone (the loop's round 0 at other sizes, `--rounds 0 --initial N`): the ensemble against the single "
            "model on the same reset-only random transitions (the same loop seed draws the same data), mean over seeds. "
            "`vs single`: the ensemble's steps minus the single model's, paired over the same seeds and episode seeds, 95% t "
            "interval over seeds.", "",
            table(["random transitions", "controller", "seeds", "success", "mean return", "mean steps", "vs single [steps]", "made by"], cells),
            ""]


def ensemble_vs_single(ensemble: Mapping[str, Any], single: Mapping[str, Any]) -> dict[str, Any] | None:
    """Round 0's steps of an ensemble minus the single model's, paired by seed and episode seed (None without episodes):
    ``stats.vs_reference`` of the per-seed differences (the seed is the replicate; no equivalence margin)."""
    by_seed = {s["config"]["seed"]: s["rounds"][0].get("episode_steps") for s in single["per_seed"]}
    pairs = [(s["rounds"][0].get("episode_steps"), by_seed.get(s["config"]["seed"])) for s in ensemble["per_seed"]]
    if not pairs or any(a is None or b is None or len(a) != len(b) for a, b in pairs):
        return None
    diffs = np.array([np.subtract(a, b) for a, b in pairs], dtype=np.float64)  # (seeds, episodes)
    out = stats.vs_reference(diffs, np.zeros(diffs.shape[1]), margin=0.0)
    return {"mean_diff_steps": out.pop("mean_diff"), **out}


def _vs_single(key: str, mbrl: Mapping[str, Any]) -> str:
    name, _, n = key.partition("@")
    if "_x" not in name:
        return ""
    single = mbrl.get(f"{name.split('_x')[0]}@{n}")
    p = ensemble_vs_single(mbrl[key], single) if single else None
    if not p:
        return "-"
    lo, hi = p["ci95"]
    return f"{p['mean_diff_steps']:+.1f} [{lo:+.1f}, {hi:+.1f}]: {p['verdict']}"


def model_free_section(dqn: Mapping[str, Any] | None) -> list[str]:
    """Each model-free agent's curve at its checkpoints (the loop section's budget table holds them beside the loops)."""
    agents = {k: v for k, v in sorted((dqn or {}).items()) if isinstance(v, dict) and "per_seed" in v}
    if not agents:
        return []
    out = ["### The model-free peers: DQN and QR-DQN", "",
           "`python benchmarks/dqn.py`: Stable-Baselines3 DQN and sb3-contrib QR-DQN, each agent's greedy policy evaluated at "
           "training-transition checkpoints on the MPC evaluation's episode seeds, in an env of its own (evaluation steps are not "
           "training transitions); mean over agent seeds. They know the env's reward and termination only and see their own "
           "episodes from Gymnasium's reset.", ""]
    for k, d in agents.items():
        seeds = [s["seed"] for s in d["per_seed"]]
        rows = [[f"{r['transitions']:,}", f"{r['success_rate']:.0%}", f"{r['mean_return']:.1f}", f"{r['mean_steps']:.0f}"] for r in d["rounds"]]
        first = d.get("transitions_to_95")
        out += [f"`{k}`: {MODEL_FREE.get(k, k)}; agent seeds {', '.join(map(str, seeds))}; first checkpoint at >= 95% success: "
                f"{'none' if first is None else f'{first:,}'}. {source_line('benchmarks/dqn.json', d)}", "",
                table(["training transitions", "success", "mean return", "mean steps"], rows), ""]
    return out
