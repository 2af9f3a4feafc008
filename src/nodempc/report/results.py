"""The pipeline's results as read from its files, and the verdicts drawn from them.

Shared by the report (report.py, report/README.md) and the README's results block (readme.py), so that
both word a comparison the same way, from the verdict its metrics file holds (``nodempc.stats``, docs/statistics.md):
"better" or "worse" only when the seed-level test rejects no difference after Holm's correction, "equivalent"
only by two one-sided tests within the margin, "no detectable difference" otherwise.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from nodempc.config import PlannerParams, read_yaml
from nodempc.data import DataError

# What each swing-up cost computes (planning/costs.py), and which need the plant's masses and inertias.
COST_DOC = {
    "height": "the tip-height gap summed until the line",
    "energy": "the gap of the mechanical energy to upright rest, summed until the line",
    "hybrid": "one per step until the line plus the tip-height gap and the gap of the mechanical energy to upright rest",
    "tip_energy": "the `hybrid` cost with the tip's energy per unit mass, tip height plus the tip's speed squared / 2g, in place "
                  "of the mechanical energy",
    "time": "the steps until the line, the final height gap breaking ties",
    "report": "the report's L2 of (tip height - 1) over the horizon",
    "value": "the steps until the line plus a value learned from the reward alone (fitted Q iteration on the training split's"
             " transitions, stage value) at the horizon's end",
}
PLANT_COSTS = ("energy", "hybrid")  # costs whose energy term uses the plant's true masses and inertias
_PLANNER_NAMES = {"cem": "cross-entropy method", "icem": "iCEM", "random_shooting": "random shooting"}


def read_metrics(path: str | Path) -> dict[str, Any]:
    """A metrics JSON file; ``DataError`` naming the file when it is missing or corrupt."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise DataError(f"{path}: cannot read metrics ({err}); run dvc repro") from None


def read_presets(results: str | Path, names: Iterable[str]) -> dict[str, dict[str, Any]]:
    """The exported preset experiments among ``names`` (in that order): {name: {"params", "horizon", "mpc", "source"}}.

    ``source`` is the folder's ``SOURCE`` line: the experiment's ref, which names the commit it ran from.
    """
    runs = {}
    for name in names:
        d = Path(results) / name
        if (d / "metrics").is_dir():
            source = (d / "SOURCE").read_text().strip() if (d / "SOURCE").is_file() else "unknown"
            runs[name] = {"params": read_yaml((d / "params.yaml").read_text()), "horizon": read_metrics(d / "metrics/horizon.json"),
                          "mpc": read_metrics(d / "metrics/mpc.json"), "source": source}
    return runs


def read_study(results: str | Path, name: str) -> dict[str, Any] | None:
    """An exported stand-alone study (presets/studies.yaml): {"params", "horizon_dt", "rates", "source"}, or None if not exported."""
    d = Path(results) / name
    if not (d / "metrics" / "horizon_dt.json").is_file():
        return None
    rates = d / "metrics" / "rates.json"
    return {"params": read_yaml((d / "params.yaml").read_text()), "horizon_dt": read_metrics(d / "metrics/horizon_dt.json"),
            "rates": read_metrics(rates) if rates.is_file() else None,
            "source": (d / "SOURCE").read_text().strip() if (d / "SOURCE").is_file() else "unknown"}


def describe_planner(p: PlannerParams) -> str:
    """One phrase with every setting of a planner, e.g. "random shooting, 4 samples x 5 iterations of 50-step sequences, ..."."""
    flags = ["warm-started" if p.warm_start else "no warm start"]
    if p.keep_best:
        flags.append("keeps its best sequence")
    if p.stale_best:
        flags.append("the best cost never reset between steps")
    if p.method == "icem":
        flags.append(f"population decay {p.population_decay:g}, {p.keep_elites:.0%} of the elites kept, action runs sticking at {p.stick:g}")
    return (f"{_PLANNER_NAMES.get(p.method, p.method)}, {p.samples} samples x {p.iterations} iterations of {p.horizon}-step "
            f"sequences, {', '.join(flags)}")


def _p(p: float) -> str:
    return "< 0.0001" if p < 1e-4 else f"{p:.2g}"


def _num(x: float, digits: int) -> str:
    return f"{round(x, digits) + 0.0:+.{digits}f}"  # + 0.0: no "-0.0"


def verdict_text(c: Mapping[str, Any], reference: str, unit: str = "steps", digits: int = 1) -> str:
    """A comparison (``stats.vs_reference`` or ``stats.between``, decided) in words: the verdict, the difference and its 95%
    interval at the level that carries the verdict (model seeds, or episodes for a controller without model seeds), and the
    Holm-adjusted p of the test that decided. A file written before the seed-level protocol gives its interval, unjudged."""
    if "verdict" not in c:  # older files: a t interval over episodes only
        d = c.get("mean_diff_steps", c.get("mean_diff_seconds", c.get("mean_diff")))
        lo, hi = c["ci95"]
        return f"{_num(d, digits)} {unit} [{_num(lo, digits)}, {_num(hi, digits)}] vs `{reference}` (over episodes only: no seed-level test)"
    sl = c["seed_level"]
    by_seeds = c.get("replicate", "seeds") == "seeds"
    d = sl["mean_diff"] if by_seeds else c.get("mean_diff_steps", c.get("mean_diff_seconds", c.get("mean_diff")))
    ci = sl["ci95"] if by_seeds else c["ci95"]
    level = c.get("episode_level", {}) if not by_seeds else sl
    n = sl["n"]
    if isinstance(n, list):  # files written before n_other: [Sa, Sb]
        n, sl = n[0], {**sl, "n_other": n[1]}
    other = f" + {sl['n_other']}" if "n_other" in sl else ""
    over = f"{n}{other} model seeds" if by_seeds else f"{c['n']} episodes"
    if ci is None:
        return (f"no detectable difference from `{reference}` ({_num(d, digits)} {unit} on {c['n']} episodes of one model seed: "
                "no seed-level test)")
    diff = f"{_num(d, digits)} {unit} [{_num(ci[0], digits)}, {_num(ci[1], digits)}] over {over}"
    m = f"{c['margin']:.{digits}f} {unit}"
    v = c["verdict"]
    if v in ("better", "worse"):
        return f"{v} than `{reference}`: {diff} (Holm p {_p(level['p_holm'])})"
    if v == "equivalent":
        return f"equivalent to `{reference}` within ±{m}: {diff} (TOST, Holm p {_p(level['p_equivalence_holm'])})"
    p = f" (Holm p {_p(level['p_holm'])})" if level.get("p_holm") is not None else ""
    return f"no detectable difference from `{reference}`: {diff}{p}; not shown equivalent within ±{m}"


def paired_verdict(paired: Mapping[str, Any], reference: str) -> str:
    """The verdict on a controller's ``paired_vs_oracle`` (steps), in words: see ``verdict_text``."""
    return verdict_text(paired, reference)


def seed_spread(d: Mapping[str, Any], key: str) -> tuple[float, float] | None:
    """Mean and sd (ddof 1) over model seeds of ``per_seed[*][key]``; None without ``per_seed``."""
    vals = [s[key] for s in d.get("per_seed", []) if key in s]
    if not vals:
        return None
    return float(np.mean(vals)), float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0


def cost_variants(mpc: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    """Controllers that also ran under other costs (``<name>@<cost>`` keys), and those costs, in file order."""
    costs = list(dict.fromkeys(k.partition("@")[2] for k in mpc if "@" in k))
    bases = [c for c in mpc if "@" not in c and any(f"{c}@{k}" in mpc for k in costs)]
    return bases, costs
