"""Which study results are stale: made by code other than the code now (``make status``).

The default pipeline's outputs are DVC's to judge (``dvc status``). The study results made outside it are judged
here, each by its own record:

* ``metrics/mbrl.json`` (per entry), ``benchmarks/dqn.json`` (per entry), ``benchmarks/dqn_tuning.json``,
  ``benchmarks/loop_tuning.json``, ``presets/results/datasize.json`` and ``benchmarks/planners.json``: their ``provenance``
  (``nodempc.provenance.is_stale``: the digest of the code their entry point imports, now against then);
* the exported DVC experiments (``presets/results/<name>/SOURCE``): the pipeline's code at the commit their ref
  names (``provenance.record_at``: dvc.yaml and every code file its stages depend on; ``params.yaml`` aside, an
  experiment sets its own) against the code now.

    python -m nodempc.studies.status            # every result, current or stale and why
    python -m nodempc.studies.status --stale    # the stale ones only; exit 1 if any
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from nodempc.provenance import PIPELINE, ROOT, is_stale, record_at
from nodempc.studies.presets import export_commit

# The result files with provenance, and whether their top level is a map of entries each with its own.
RECORDED = {
    "metrics/mbrl.json": True,
    "benchmarks/dqn.json": True,
    "benchmarks/dqn_tuning.json": False,
    "benchmarks/loop_tuning.json": False,
    "presets/results/datasize.json": False,
    "benchmarks/planners.json": False,
    "presets/results/observe.json": False,
    "presets/results/pixels.json": False,
    "benchmarks/pixels_latency.json": False,
    "benchmarks/pixels_horizon.json": False,
    "benchmarks/observe_lr.json": False,
    "presets/results/plants.json": False,
    "benchmarks/cpu_dependence.json": False,
    "benchmarks/plant_presets.json": False,
}
# The entry points those records name: the report's stage depends on their code (it says which results are stale).
ENTRIES = ("nodempc.studies.mbrl", "benchmarks/dqn.py", "benchmarks/loop_tuning.py", "nodempc.studies.datasize",
           "benchmarks/planners.py", "nodempc.studies.observe", "nodempc.studies.pixels",
           "benchmarks/observe_lr.py", "benchmarks/pixels_latency.py", "benchmarks/pixels_horizon.py", "nodempc.studies.plants",
           "benchmarks/cpu_dependence.py", "benchmarks/plant_presets.py")
EXPORTS = Path("presets/results")


@dataclass(frozen=True)
class Result:
    path: str
    entry: str | None  # the entry inside a file merged by key
    commit: str | None
    stale: str | None  # why, or None while current

    @property
    def name(self) -> str:
        return f"{self.path} [{self.entry}]" if self.entry else self.path


def recorded(root: Path = ROOT) -> Iterator[Result]:
    """The results that carry ``provenance``, one per file or per entry of a file merged by key."""
    for rel, by_entry in RECORDED.items():
        path = root / rel
        if not path.is_file():
            continue
        data = json.loads(path.read_text())
        items = [(k, v) for k, v in data.items() if isinstance(v, dict)] if by_entry else [(None, data)]
        for key, item in items:
            prov = item.get("provenance")
            yield Result(rel, key, prov.get("commit") if isinstance(prov, dict) else None, is_stale(prov))


def exports(root: Path = ROOT) -> Iterator[Result]:
    """The exported experiments under presets/results: stale once the pipeline's code differs from their commit's."""
    for source in sorted((root / EXPORTS).glob("*/SOURCE")):
        commit = export_commit(source.read_text())
        rel = str(source.parent.relative_to(root))
        prov = record_at(commit, PIPELINE, None) if commit else None
        if prov is None:
            yield Result(rel, None, commit, "its SOURCE names no commit of this clone's history")
        else:
            yield Result(rel, None, commit, is_stale(prov))


def results(root: Path = ROOT) -> list[Result]:
    return [*recorded(root), *exports(root)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--stale", action="store_true", help="list only the stale results; exit 1 if there are any")
    args = parser.parse_args(argv)
    found = results()
    shown = [r for r in found if r.stale] if args.stale else found
    width = max((len(r.name) for r in shown), default=0)
    for r in shown:
        print(f"{r.name:<{width}}  {'stale: ' + r.stale if r.stale else 'current'}")
    stale = sum(bool(r.stale) for r in found)
    print(f"{stale} of {len(found)} study results stale")
    return 1 if args.stale and stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
