"""The one Markdown table writer of the report and the README block, the cell with a 95% interval, and the cells of a
missing number and of a seed-level comparison."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any


def fmt_or_dash(x: Any, fmt: str) -> str:
    """``x`` formatted, or "-" where the file holds none (null, or NaN written as null)."""
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:{fmt}}"


def verdict(d: Mapping[str, Any] | None, unit: str, scale: float = 1.0, fmt: str = "+.1f") -> str:
    """A seed-level comparison (``stats.between``/``stats.compare``): its verdict, the difference and its seed-level 95% CI,
    each times ``scale`` (a negative scale turns a difference of minus the return into one of the return, the interval's
    ends swapped)."""
    if not d or "verdict" not in d:
        return "-"
    seed = d.get("seed_level", {})
    diff = seed.get("mean_diff", d.get("mean_diff", d.get("mean_diff_steps")))
    lo, hi = sorted(scale * x for x in seed["ci95"]) if seed.get("ci95") else (None, None)
    ci = f" [{lo:{fmt}}, {hi:{fmt}}]" if lo is not None else ""
    return f"{d['verdict']}: {scale * diff:{fmt}} {unit}{ci}" if diff is not None else d["verdict"]


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub Markdown table: the header, its rule and one line per row (cells as given)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join([*lines, *("| " + " | ".join(r) + " |" for r in rows)])


def ci_cell(d: Mapping[str, Any], key: str, fmt: str, ci: str | None = None) -> str:
    """``d[key]`` with its 95% interval ``d[ci or key + "_ci95"]`` as "x [lo, hi]" (just "x" where none is recorded)."""
    lo, hi = d.get(ci or f"{key}_ci95", (None, None))
    return f"{d[key]:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]" if lo is not None else f"{d[key]:{fmt}}"
