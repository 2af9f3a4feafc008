"""The pipeline's results as read from its files, and the verdicts drawn from them.

Shared by the report (report.py, report/README.md) and the README's results block (readme.py), so that
both word a comparison the same way: a controller "ties" with the oracle only when the 95% interval of
their paired difference contains 0.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from nodempc.config import PlannerParams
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
}
PLANT_COSTS = ("energy", "hybrid")  # costs whose energy term uses the plant's true masses and inertias
_PLANNER_NAMES = {"cem": "cross-entropy method", "random_shooting": "random shooting"}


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
            runs[name] = {"params": yaml.safe_load((d / "params.yaml").read_text()), "horizon": read_metrics(d / "metrics/horizon.json"),
                          "mpc": read_metrics(d / "metrics/mpc.json"), "source": source}
    return runs


def read_study(results: str | Path, name: str) -> dict[str, Any] | None:
    """An exported stand-alone study (presets/studies.yaml): {"params", "horizon_dt", "rates", "source"}, or None if not exported."""
    d = Path(results) / name
    if not (d / "metrics" / "horizon_dt.json").is_file():
        return None
    rates = d / "metrics" / "rates.json"
    return {"params": yaml.safe_load((d / "params.yaml").read_text()), "horizon_dt": read_metrics(d / "metrics/horizon_dt.json"),
            "rates": read_metrics(rates) if rates.is_file() else None,
            "source": (d / "SOURCE").read_text().strip() if (d / "SOURCE").is_file() else "unknown"}


def describe_planner(p: PlannerParams) -> str:
    """One phrase with every setting of a planner, e.g. "random shooting, 4 samples x 5 iterations of 50-step sequences, ..."."""
    flags = ["warm-started" if p.warm_start else "no warm start"]
    if p.keep_best:
        flags.append("keeps its best sequence")
    if p.stale_best:
        flags.append("the best cost never reset between steps")
    return (f"{_PLANNER_NAMES.get(p.method, p.method)}, {p.samples} samples x {p.iterations} iterations of {p.horizon}-step "
            f"sequences, {', '.join(flags)}")


def paired_verdict(paired: Mapping[str, Any], reference: str) -> str:
    """The verdict on a paired difference (``paired_vs_oracle``): "ties with" the reference only when its 95% interval
    contains 0, else "slower than" / "faster than" it by the mean difference, with the interval of that magnitude."""
    d, (lo, hi) = paired["mean_diff_steps"], paired["ci95"]
    if lo <= 0.0 <= hi:
        return f"ties with `{reference}` ({d:+.1f} steps [{lo:+.1f}, {hi:+.1f}])"
    word, (a, b) = ("slower", (lo, hi)) if d > 0 else ("faster", (-hi, -lo))
    return f"{word} than `{reference}` by {abs(d):.1f} steps [{a:.1f}, {b:.1f}]"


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
