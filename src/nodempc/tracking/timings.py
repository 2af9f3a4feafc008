"""Wall-clock timings of the last run of each stage, kept outside DVC's outputs.

A stage's outputs must be a function of its params and inputs, or `dvc repro --force` would change
``dvc.lock`` on every run. So the seconds a stage takes (training time, milliseconds per planned
action, the stage's own wall time) are not in ``metrics/*.json``: every stage writes them to
``metrics/timings/<stage>.json``, logs the same numbers to its MLflow run, and refreshes the table
``metrics/timings/README.md``. Git tracks these files like the metrics; DVC does not, and no stage
reads them.

One stage run writes its file in several calls (its own numbers, then ``cli.run_stage``'s
``STAGE_SECONDS``): the first call of a process replaces the file left by the previous run, and
later calls of the same process merge into it, whatever their order.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from nodempc.io import write_json, write_text

ROOT = Path("metrics/timings")
STAGE_SECONDS = "stage_seconds"  # key of a stage's total wall time, written by cli.run_stage

_WRITTEN: set[Path] = set()  # timing files this process has written: later records merge into them


def path_of(stage: str, root: Path = ROOT) -> Path:
    """The timing file of a stage: ``train@mlp`` -> ``<root>/train_mlp.json``."""
    return root / f"{stage.replace('@', '_')}.json"


def record(stage: str, values: Mapping[str, Any], root: Path = ROOT) -> None:
    """Write ``values`` to the stage's timing file and refresh the table.

    The first record of a stage in this process replaces the file (no number of an earlier run
    survives); later ones update it key by key.
    """
    path = path_of(stage, root)
    key = path.resolve()
    merged = {**_read(path), **values} if key in _WRITTEN else dict(values)
    write_json(path, merged)
    _WRITTEN.add(key)
    write_text(root / "README.md", render(root))


def _read(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.is_file() else {}


def load(root: Path = ROOT) -> dict[str, dict[str, Any]]:
    """Every timing file under ``root``: {file stem (``train_mlp``): its values}, sorted by stem."""
    return {path.stem: _read(path) for path in sorted(root.glob("*.json"))}


def _fmt(x: Any) -> str:
    if isinstance(x, list):
        return ", ".join(map(_fmt, x))
    return f"{x:.3g}" if isinstance(x, float) else str(x)


def render(root: Path = ROOT) -> str:
    """Markdown: the wall time of each stage, then every other timing of each file under ``root``."""
    files = load(root)
    walls = {stem: v[STAGE_SECONDS] for stem, v in files.items() if STAGE_SECONDS in v}
    lines = [
        "# Timings of the last run of each stage",
        "",
        "Written by the stages themselves (not DVC outputs: `dvc repro --force` changes these numbers, not `dvc.lock`).",
        "Medians of a shared 2-core machine are noisy; `benchmarks/results.md` holds the controlled latency benchmark.",
        "",
        f"Wall time of each stage, from its start to its outputs written (`{STAGE_SECONDS}`; without the",
        "interpreter's start-up and imports before it):",
        "",
        "| stage | wall time [s] |",
        "|---|---|",
        *[f"| {stem} | {_fmt(float(s))} |" for stem, s in walls.items()],
        "",
        "What the stages measured inside that time:",
        "",
        "| stage | timing | value |",
        "|---|---|---|",
    ]
    for stem, values in files.items():
        lines += [f"| {stem} | {key} | {_fmt(value)} |" for key, value in values.items() if key != STAGE_SECONDS]
    return "\n".join(lines) + "\n"
