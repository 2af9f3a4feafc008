"""Named params presets as `dvc exp run -S` overrides: the ablation steps (presets/ablation.yaml, cumulative)
and stand-alone studies (presets/studies.yaml, each on the defaults alone).

    python -m nodempc.studies.presets list
    python -m nodempc.studies.presets args as-reported     # the -S flags of one step (cumulative)
    python -m nodempc.studies.presets check                # every step gives valid params, also through DVC's -S; the last = defaults
    python -m nodempc.studies.presets run as-reported      # dvc exp run --temp -n as-reported <its -S flags>, then export
    python -m nodempc.studies.presets run as-reported --name as-reported-80-20 split.test_fraction=0.2   # a variant
    python -m nodempc.studies.presets queue irregular      # dvc exp run --queue -n irregular <its -S flags> (then: dvc queue start)
    python -m nodempc.studies.presets ablation [JOBS] [STEP...]   # queue every step (or these), run JOBS at once, wait, export each
    python -m nodempc.studies.presets export NAME...       # copy an experiment's metrics/figures to presets/results/NAME
"""

from __future__ import annotations

import copy
import json
import logging
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from nodempc.config import Params, ParamsError, load_params, parse_params, read_yaml
from nodempc.studies import logs

log = logging.getLogger(__name__)

STUDIES = Path("presets/studies.yaml")  # stand-alone experiments (not cumulative)


def load(path: str | Path = "presets/ablation.yaml") -> dict[str, dict[str, Any]]:
    return yaml.safe_load(Path(path).read_text())


def load_studies(path: str | Path = STUDIES) -> dict[str, dict[str, Any]]:
    return yaml.safe_load(Path(path).read_text()) if Path(path).is_file() else {}


def overrides(steps: dict[str, dict[str, Any]], name: str, studies: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """The cumulative overrides of step ``name``: its own and those of every step before it; or, for a
    stand-alone study of ``studies``, its own only."""
    if studies and name in studies:
        if name in steps:
            raise KeyError(f"preset {name!r} is both an ablation step and a study")
        if "module" in studies[name]:
            raise KeyError(f"study {name!r} is not a DVC experiment: run it with python -m {studies[name]['module']} run")
        return dict(studies[name]["set"])
    if name not in steps:
        raise KeyError(f"unknown preset {name!r}; choose one of {[*steps, *(studies or {})]}")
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


def through_dvc(sets: dict[str, Any], params: str | Path = "params.yaml") -> Params:
    """The params an experiment with these overrides gets: ``params`` rewritten by DVC's own ``-S`` path
    (``dvc.utils.hydra.apply_overrides``, a ruamel round trip) in a temporary copy, then read and validated as stage
    validate reads it. A layout of params.yaml that the round trip breaks, or an override the schema refuses, fails here
    with ``ParamsError`` naming it, before DVC starts an experiment that would fail on it."""
    import tempfile

    from dvc.exceptions import DvcException
    from dvc.utils.hydra import apply_overrides

    with tempfile.TemporaryDirectory() as tmp:
        copy_ = Path(tmp) / "params.yaml"
        shutil.copy(params, copy_)
        try:
            apply_overrides(copy_, set_flags(sets)[1::2])
        except DvcException as err:
            raise ParamsError(f"dvc exp run -S: {err}{': ' + str(err.__cause__) if err.__cause__ else ''}") from None
        text = copy_.read_text()
        try:
            read_yaml(text)
        except yaml.YAMLError as err:
            raise ParamsError(f"{params} through dvc exp run -S is no longer valid YAML: {str(err).splitlines()[0]}"
                              " (a list whose key has a comment after its colon? see docs/pipeline.md)") from None
        return load_params(copy_)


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
        raise SystemExit(f"no DVC experiment named {name!r}; run it first (python -m nodempc.studies.presets run {name})")
    out = results / name
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    archive = subprocess.run(["git", "archive", ref, *EXPORTED], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(out)], input=archive, check=True)
    (out / "SOURCE").write_text(f"{ref}\n")
    return out


def export_commit(source: str) -> str | None:
    """The commit a DVC experiment ref (refs/exps/<2>/<38>/<name>) was run on, or a workspace run's named commit."""
    parts = source.strip().split()
    ref = parts[0] if parts else ""
    if ref.startswith("refs/exps/") and ref.count("/") >= 4:
        _, _, a, b, _ = ref.split("/", 4)
        return a + b
    named = [w for w in parts if len(w) == 40 and all(c in "0123456789abcdef" for c in w)]
    return named[0] if named else None


def run_command(
    steps: dict[str, dict[str, Any]], step: str, rest: list[str], studies: dict[str, dict[str, Any]] | None = None, mode: str = "--temp"
) -> tuple[str, list[str]]:
    """The experiment name and `dvc exp run --temp` (or ``--queue``) command of ``step``; ``rest``: [--name EXP] [key=value ...]."""
    name = rest[rest.index("--name") + 1] if "--name" in rest else step
    extra = {k: yaml.safe_load(v) for k, v in (kv.split("=", 1) for kv in rest if "=" in kv)}
    return name, ["dvc", "exp", "run", mode, "-n", name, *set_flags({**overrides(steps, step, studies), **extra})]


_ACTIVE = ("Queued", "Running")
_STATES = (*_ACTIVE, "Success", "Failed")


def queue_states(names: list[str]) -> dict[str, str]:
    """State of each named task in `dvc queue status` (Queued, Running, Success or Failed)."""
    return parse_queue_status(subprocess.run(["dvc", "queue", "status"], capture_output=True, text=True, check=True).stdout, names)


def parse_queue_status(out: str, names: list[str]) -> dict[str, str]:
    """The state column of each named task in the table `dvc queue status` prints.

    A name listed twice (an earlier task of the same name) counts as Running or Queued if either is,
    else as its last line.
    """
    states: dict[str, str] = {}
    for line in out.splitlines():
        cols = line.split()
        for name in names:
            if name in cols and states.get(name) not in _ACTIVE:
                states[name] = next((w for w in cols if w in _STATES), "unknown")
    return states


def ablation(steps: dict[str, dict[str, Any]], jobs: int, only: list[str] | None = None, poll: float = 30.0) -> None:
    """Queue every step (or those in ``only``, in that order) as a DVC experiment, run ``jobs`` at once, wait,
    then export each one that succeeded.

    Experiments of the same name on this commit are replaced. Afterwards `dvc repro` puts the
    exported steps into report/README.md.
    """
    for name in only or []:
        overrides(steps, name)  # an unknown step fails here, before anything is queued
    names = only or list(steps)
    subprocess.run(["dvc", "exp", "remove", *names], capture_output=True, check=False)  # earlier runs on this commit
    subprocess.run(["dvc", "queue", "remove", "--success", "--failed"], capture_output=True, check=False)  # finished tasks
    for name in names:
        _check_through_dvc(set_flags(overrides(steps, name)), f"preset {name}")
    for name in names:
        subprocess.run(["dvc", "exp", "run", "--queue", "-n", name, *set_flags(overrides(steps, name))], check=True)
    subprocess.run(["dvc", "queue", "start", "-j", str(jobs)], check=True)
    tic = time.monotonic()
    while True:
        states = queue_states(names)
        if not any(states.get(n) in _ACTIVE for n in names):
            break
        running = sum(states.get(n) == "Running" for n in names)
        if running < jobs and any(states.get(n) == "Queued" for n in names):
            # DVC's workers sometimes exit after a task with others still queued (treeverse/dvc#10562; its
            # "Worker status" line is unreliable too, #8614): `dvc queue start -j N` tops the pool up to N.
            subprocess.run(["dvc", "queue", "start", "-j", str(jobs)], capture_output=True, check=False)
        log.info("%5.1f min: %s", (time.monotonic() - tic) / 60, ", ".join(f"{n} {states.get(n, '?')}" for n in names))
        time.sleep(poll)
    failed = [n for n in names if states.get(n) != "Success"]
    for name in names:
        if name not in failed:
            log.info("%s: exported to %s", name, export(name))
    if failed:
        raise SystemExit(f"ablation steps failed: {failed}; see `dvc queue logs NAME`")


def _check_through_dvc(cmd: list[str], name: str) -> None:
    """Stop with one line if the -S flags in ``cmd`` would give DVC an invalid params.yaml."""
    sets = {cmd[i + 1].split("=", 1)[0]: yaml.safe_load(cmd[i + 1].split("=", 1)[1]) for i, a in enumerate(cmd) if a == "-S"}
    try:
        through_dvc(sets)
    except ParamsError as err:
        raise SystemExit(f"error: {name}: {err}") from None


def main(argv: list[str]) -> None:
    if argv[:1] in (["-h"], ["--help"]):  # asked for: the usage, exit status 0
        print(__doc__)
        return
    logs("presets")
    steps, studies = load(), load_studies()
    if argv[:1] == ["list"]:
        for name, spec in {**steps, **studies}.items():
            print(f"{name}: {spec['doc']}")
    elif argv[:1] == ["args"] and len(argv) == 2:
        print(" ".join(f"'{f}'" for f in set_flags(overrides(steps, argv[1], studies))))
    elif argv[:1] in (["run"], ["queue"]) and len(argv) >= 2:
        # run|queue STEP [--name EXP] [key=value ...]: a step or study, optionally with extra overrides as a variant.
        # run: in a temporary copy (--temp), leaving the workspace and its params.yaml as they are, then exported;
        # queue: a queued experiment of this commit (start it with `dvc queue start`, export it when it is done).
        name, cmd = run_command(steps, argv[1], argv[2:], studies, "--temp" if argv[0] == "run" else "--queue")
        _check_through_dvc(cmd, f"preset {name}")
        subprocess.run(["dvc", "exp", "remove", name], capture_output=True, check=False)  # an earlier run on this commit
        subprocess.run(cmd, check=True)
        if argv[0] == "run":  # a study may name another folder (smoke: not under presets/results, which the report reads)
            target = Path(studies.get(argv[1], {}).get("export_to", RESULTS))
            log.info("%s: exported to %s", name, export(name, target))
    elif argv[:1] == ["ablation"]:
        ablation(steps, int(argv[1]) if len(argv) > 1 else 2, argv[2:] or None)
    elif argv[:1] == ["export"] and len(argv) >= 2:
        for name in argv[1:]:
            log.info("%s: exported to %s", name, export(name))
    elif argv[:1] == ["check"]:
        base = read_yaml(Path("params.yaml").read_text())
        for name in steps:
            parse_params(apply(base, overrides(steps, name)), f"preset {name}")
            _check_through_dvc(set_flags(overrides(steps, name)), f"preset {name}")  # and through the path `dvc exp run -S` takes
        for name in (n for n, spec in studies.items() if "module" not in spec):  # a module's study validates its own settings
            parse_params(apply(base, overrides(steps, name, studies)), f"study {name}")
            _check_through_dvc(set_flags(overrides(steps, name, studies)), f"study {name}")
        if parse_params(apply(base, overrides(steps, list(steps)[-1]))) != Params.model_validate(base):
            raise SystemExit("the last ablation step does not give the default params")
        print(f"{len(steps)} presets and {len(studies)} studies valid; the last preset equals params.yaml")
    else:
        raise SystemExit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
