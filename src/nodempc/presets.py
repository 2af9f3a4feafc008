"""Named params presets (presets/ablation.yaml) as `dvc exp run -S` overrides.

    python -m nodempc.presets list
    python -m nodempc.presets args as-reported     # the -S flags of one step (cumulative)
    python -m nodempc.presets check                # every step gives valid params; the last = defaults
    python -m nodempc.presets run as-reported      # dvc exp run -n as-reported <its -S flags>
    python -m nodempc.presets ablation [JOBS]      # queue every step as an experiment, run JOBS at once
    python -m nodempc.presets export NAME...       # copy an experiment's metrics/figures to presets/results/NAME
"""

from __future__ import annotations

import copy
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

from nodempc.config import Params, parse_params


def load(path: str | Path = "presets/ablation.yaml") -> dict[str, dict[str, Any]]:
    return yaml.safe_load(Path(path).read_text())


def overrides(steps: dict[str, dict[str, Any]], name: str) -> dict[str, Any]:
    """The cumulative overrides of step ``name``: its own and those of every step before it."""
    if name not in steps:
        raise KeyError(f"unknown preset {name!r}; choose one of {list(steps)}")
    out: dict[str, Any] = {}
    for step, spec in steps.items():
        out.update(spec["set"])
        if step == name:
            return out
    raise AssertionError("unreachable")


def apply(params: dict[str, Any], sets: dict[str, Any]) -> dict[str, Any]:
    """params.yaml as a dict with dotted-key overrides applied."""
    params = copy.deepcopy(params)
    for key, value in sets.items():
        node = params
        *parents, leaf = key.split(".")
        for p in parents:
            node = node[p]
        node[leaf] = value
    return params


def set_flags(sets: dict[str, Any]) -> list[str]:
    """-S flags in DVC's syntax (values as YAML/JSON literals)."""
    flags = []
    for key, value in sets.items():
        flags += ["-S", f"{key}={'null' if value is None else json.dumps(value, separators=(',', ':'))}"]
    return flags


RESULTS = Path("presets/results")
EXPORTED = ("params.yaml", "metrics", "report/figures")  # what the report needs of an experiment


def export(name: str, results: Path = RESULTS) -> Path:
    """Copy the metrics and figures of the latest DVC experiment called ``name`` into presets/results/<name>.

    DVC keeps each experiment as a git ref (refs/exps/...); its cache-less outputs (metrics/, the
    figures) are committed there, so `git archive` brings them back without touching the workspace.
    """
    refs = subprocess.run(
        ["git", "for-each-ref", "--sort=-committerdate", "--format=%(refname)", "refs/exps"], capture_output=True, text=True, check=True
    ).stdout.split()
    ref = next((r for r in refs if r.rsplit("/", 1)[-1] == name), None)
    if ref is None:
        raise SystemExit(f"no DVC experiment named {name!r}; run it first (python -m nodempc.presets run {name})")
    out = results / name
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    archive = subprocess.run(["git", "archive", ref, *EXPORTED], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(out)], input=archive, check=True)
    (out / "SOURCE").write_text(f"{ref}\n")
    return out


def main(argv: list[str]) -> None:
    steps = load()
    if argv[:1] == ["list"]:
        for name, spec in steps.items():
            print(f"{name}: {spec['doc']}")
    elif argv[:1] == ["args"] and len(argv) == 2:
        print(" ".join(f"'{f}'" for f in set_flags(overrides(steps, argv[1]))))
    elif argv[:1] == ["run"] and len(argv) == 2:
        # --temp: run in a temporary copy, leaving the workspace and its params.yaml as they are.
        subprocess.run(["dvc", "exp", "run", "--temp", "-n", argv[1], *set_flags(overrides(steps, argv[1]))], check=True)
    elif argv[:1] == ["ablation"]:
        for i, name in enumerate(steps):
            subprocess.run(["dvc", "exp", "run", "--queue", "-n", f"ablation-{i}-{name}", *set_flags(overrides(steps, name))], check=True)
        subprocess.run(["dvc", "queue", "start", "-j", argv[1] if len(argv) > 1 else "2"], check=True)
        print("queued; follow with `dvc queue status`, compare with `dvc exp show`")
    elif argv[:1] == ["export"] and len(argv) >= 2:
        for name in argv[1:]:
            print(f"{name}: exported to {export(name)}")
    elif argv[:1] == ["check"]:
        base = yaml.safe_load(Path("params.yaml").read_text())
        for name in steps:
            parse_params(apply(base, overrides(steps, name)), f"preset {name}")
        if parse_params(apply(base, overrides(steps, list(steps)[-1]))) != Params.model_validate(base):
            raise SystemExit("the last ablation step does not give the default params")
        print(f"{len(steps)} presets valid; the last equals params.yaml")
    else:
        raise SystemExit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
