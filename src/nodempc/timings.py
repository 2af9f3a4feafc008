"""Wall-clock timings of the last run of each stage, kept outside DVC's outputs.

A stage's outputs must be a function of its params and inputs, or `dvc repro --force` would change
``dvc.lock`` on every run. So the seconds a stage takes (training time, milliseconds per planned
action) are not in ``metrics/*.json``: every stage writes them to ``metrics/timings/<stage>.json``,
logs the same numbers to its MLflow run, and refreshes the table ``metrics/timings/README.md``.
Git tracks these files like the metrics; DVC does not, and no stage reads them.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from nodempc.io import write_json, write_text

ROOT = Path("metrics/timings")


def record(stage: str, values: Mapping[str, Any], root: Path = ROOT) -> None:
    """Write ``values`` as ``<root>/<stage>.json`` (stage ``train@mlp`` -> ``train_mlp.json``) and refresh the table."""
    write_json(root / f"{stage.replace('@', '_')}.json", dict(values))
    write_text(root / "README.md", render(root))


def _fmt(x: Any) -> str:
    return f"{x:.3g}" if isinstance(x, float) else str(x)


def render(root: Path = ROOT) -> str:
    """Markdown table of every timing file under ``root``."""
    lines = [
        "# Timings of the last run of each stage",
        "",
        "Written by the stages themselves (not DVC outputs: `dvc repro --force` changes these numbers, not `dvc.lock`).",
        "Medians of a shared 2-core machine are noisy; `benchmarks/results.md` holds the controlled latency benchmark.",
        "",
        "| stage | timing | value |",
        "|---|---|---|",
    ]
    for path in sorted(root.glob("*.json")):
        for key, value in json.loads(path.read_text()).items():
            lines.append(f"| {path.stem} | {key} | {_fmt(value) if not isinstance(value, list) else ', '.join(map(_fmt, value))} |")
    return "\n".join(lines) + "\n"
