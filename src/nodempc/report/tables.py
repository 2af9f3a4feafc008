"""The one Markdown table writer of the report and the README block, and the cell with a 95% interval."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub Markdown table: the header, its rule and one line per row (cells as given)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join([*lines, *("| " + " | ".join(r) + " |" for r in rows)])


def ci_cell(d: Mapping[str, Any], key: str, fmt: str, ci: str | None = None) -> str:
    """``d[key]`` with its 95% interval ``d[ci or key + "_ci95"]`` as "x [lo, hi]" (just "x" where none is recorded)."""
    lo, hi = d.get(ci or f"{key}_ci95", (None, None))
    return f"{d[key]:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]" if lo is not None else f"{d[key]:{fmt}}"
