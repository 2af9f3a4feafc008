"""The house's shape: wings that import only downwards, no cycles, dvc.yaml deps that are the stages' real imports,
one plant interface and one task registry (docs/architecture.md describes them)."""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import get_args

import pytest
import yaml
from conftest import ROOT

import nodempc.config as config
from nodempc.planning.tasks import TASKS
from nodempc.plants import PLANTS, Plant
from nodempc.provenance import closure, code_files, imports_of, module_name, modules
from nodempc.report.loop import JUDGED

SRC = ROOT / "src"
PACKAGE = SRC / "nodempc"
# Each wing's rank: a module imports from wings of a lower rank, or its own, never upwards. The top-level utilities
# (rank 0) read nothing of ours (the package itself only pins the kernels); config validates names of the plant and the
# models; cli runs the stages; the registry shim only forwards to its new home.
RANKS = {
    "plants": 0, "observation": 0, "io": 0, "stats": 0, "seeding": 0, "kernels": 0, "provenance": 0, "__init__": 1, "parallel": 1,
    "data": 1, "models": 2, "config": 3, "planning": 4, "evaluation": 5, "tracking": 5, "pixels": 5, "report": 6, "studies": 7, "cli": 8,
    "registry": 9, "__main__": 10,
}


def _wing(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_the_package_has_few_top_level_modules_and_wings_by_responsibility():
    top = sorted(p.stem for p in PACKAGE.glob("*.py") if p.stem not in ("__init__", "__main__"))  # the package and its command
    wings = sorted(p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file())
    assert len(top) <= 9, top  # the ninth: parallel, the one executor of every pool (issue any-machine)
    assert len(wings) >= 6 and {"plants", "data", "models", "evaluation", "planning", "studies", "report", "tracking"} <= set(wings)
    assert set(top) | set(wings) <= set(RANKS), f"give each new module or wing its rank in RANKS: {set(top) | set(wings) - set(RANKS)}"


def test_imports_run_only_downwards_and_the_plant_reads_nothing_of_ours():
    upward = []
    for mod, path in modules().items():
        for dep in imports_of(path):
            if _wing(dep) != _wing(mod) and RANKS[_wing(dep)] >= RANKS[_wing(mod)]:
                upward.append(f"{mod} -> {dep}")
        if _wing(mod) == "plants":
            assert all(_wing(d) == "plants" for d in imports_of(path)), f"{mod} imports {imports_of(path)}"
    assert not upward, "imports that run up or sideways between wings:\n" + "\n".join(sorted(upward))


def test_the_import_graph_has_no_cycle():
    graph = {mod: imports_of(path) - {mod} for mod, path in modules().items()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(mod: str, path: list[str]) -> None:
        state[mod] = 1
        for dep in graph[mod]:
            if state.get(dep) == 1:
                raise AssertionError("import cycle: " + " -> ".join([*path[path.index(dep):], dep]))
            if dep not in state:
                visit(dep, [*path, dep])
        state[mod] = 2

    for mod in graph:
        if mod not in state:
            visit(mod, [mod])


def _expand(dep: str) -> set[str]:
    path = ROOT / dep
    files = sorted(path.rglob("*.py")) if path.is_dir() else [path]
    return {module_name(f) for f in files if f.suffix == ".py"}


PIPELINES = ("dvc.yaml", "stages/pixels/dvc.yaml")  # the root pipeline and the pixels study's frames


def _stage_names() -> list[str]:
    return [name if f == "dvc.yaml" else f"{f}:{name}" for f in PIPELINES for name in yaml.safe_load((ROOT / f).read_text())["stages"]]


@cache
def _stages() -> dict[str, dict]:
    out = {}
    for f in PIPELINES:
        for name, stage in yaml.safe_load((ROOT / f).read_text())["stages"].items():
            out[name if f == "dvc.yaml" else f"{f}:{name}"] = stage.get("do", stage)
    return out


def judges_staleness(mods: set[str]) -> bool:
    """Whether one of these modules (other than provenance itself) calls ``provenance.is_stale``."""
    return any("is_stale(" in modules()[m].read_text() for m in mods if m != "nodempc.provenance")


@pytest.mark.parametrize("stage", _stage_names())
def test_each_stage_depends_on_exactly_the_library_code_it_runs(stage):
    """A module a stage imports but does not list would not rerun it when changed (stale results); one it lists
    but never imports reruns it for nothing."""
    spec = _stages()[stage]
    script = next(d for d in spec["deps"] if d.startswith("stages/") and d != "stages/_env.py")
    listed = set().union(*(_expand(d) for d in spec["deps"] if d.startswith("src/")))
    runs = closure(ROOT / script)
    if judges_staleness(runs):  # it says which study results are stale: it reads their code too
        judged = {f for e in JUDGED for f in code_files(e)}
        runs |= {module_name(ROOT / f) for f in judged if f.startswith("src/")}
        covered = {f for d in spec["deps"] for f in ([str(p.relative_to(ROOT)) for p in (ROOT / d).rglob("*")] if (ROOT / d).is_dir() else [d])}
        # dvc.yaml itself cannot be a DVC dependency: a changed stage definition shows in the stages' own code
        missing = sorted(f for f in judged if not f.startswith("src/") and f not in covered and f != "dvc.yaml")
        assert not missing, f"{stage}: judges study results made by code it does not list in dvc.yaml: {missing}"
    assert not runs - listed, f"{stage}: add to its deps in dvc.yaml: {sorted(modules()[m].relative_to(ROOT).as_posix() for m in runs - listed)}"
    assert not listed - runs, f"{stage}: its deps in dvc.yaml list code it never imports: {sorted(listed - runs)}"


def test_every_plant_fulfils_the_plant_interface():
    for name, plant in PLANTS.items():
        assert isinstance(plant, Plant) and plant.NAME == name


def test_the_task_registry_params_and_params_yaml_name_the_same_tasks():
    names = list(TASKS)
    assert names == list(get_args(config.TaskName))
    sections = [k for k, f in config.TasksParams.model_fields.items() if isinstance(f.default, config._TaskParams)]
    assert names == sections
    for name, cls in TASKS.items():
        assert cls.name == name and cls.params is type(getattr(config.TasksParams(), name))
        assert cls.merit in ("steps", "fraction_up") and cls.score in ("success_rate", "fraction_up")
        if cls.figure not in (None, "fraction_up"):  # the report words the task's own figure
            assert cls.figure_text({f"mean_{cls.figure}": 1.0})


def test_dvc_hashes_the_library_without_its_bytecode():
    """A folder dep's hash in dvc.lock covers its source files only: Python's __pycache__ (written by any import) would
    otherwise change it, and DVC would rerun every stage of a clone after its first import (.dvcignore)."""
    lock = yaml.safe_load((ROOT / "dvc.lock").read_text())["stages"]
    for name, stage in lock.items():
        for dep in stage.get("deps", []):
            path = ROOT / dep["path"]
            if dep["path"].startswith("src/") and path.is_dir():
                sources = [p for p in path.rglob("*") if p.is_file() and "__pycache__" not in p.parts]
                assert dep["nfiles"] == len(sources), f"{name}: {dep['path']} hashed over {dep['nfiles']} files, holds {len(sources)}"
    ignored = (ROOT / ".dvcignore").read_text().split()
    assert "__pycache__/" in ignored and "*.pyc" in ignored


def test_checkpoints_are_found_by_the_one_loader_in_seed_order():
    # Sorting seed*.pt as text puts seed10 before seed2: per-seed labels and the data-size rows mixed seeds at >= 11 seeds.
    from nodempc.models.training import seed_files

    found = [str(p.relative_to(ROOT)) for p in [*SRC.rglob("*.py"), *(ROOT / "stages").glob("*.py"), *(ROOT / "benchmarks").glob("*.py")]
             if 'glob("seed' in p.read_text() and p.name != "training.py"]
    assert not found, f"read checkpoints through models.training.seed_files / load_trained, not a glob of their own: {found}"
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "node").mkdir()
        for k in (0, 1, 2, 10, 11):
            (Path(tmp) / "node" / f"seed{k}.pt").write_bytes(b"")
        assert [p.stem for p in seed_files(tmp, "node")] == ["seed0", "seed1", "seed2", "seed10", "seed11"]


# One path (issue one-path): what only one plant or observation kind has hangs off the plant (plants/), the observation
# kind (observation/) or the task registry (planning/tasks/), never off a branch elsewhere. A branch is a comparison
# with a plant's or an observation kind's name (`plant == "acrobot"`, `kind != "angles"`) or an identity test with a
# plant module (`plant is acrobot`). The branches that stand today are counted per file below: the count may only
# fall (lower it when you remove one; a file gone from the list must stay at zero), never rise.
BRANCH_NAMES = {*PLANTS, "state", "angles", "frames"}
BRANCH_FREE = ("plants/", "observation/", "planning/tasks/")
STANDING_BRANCHES = {
    "src/nodempc/config.py": 2, "src/nodempc/data/codec.py": 2, "src/nodempc/models/base.py": 1, "src/nodempc/models/training.py": 1,
    "src/nodempc/models/value.py": 2, "src/nodempc/planning/episodes.py": 1, "src/nodempc/planning/fused.py": 1,
    "src/nodempc/report/from_plants.py": 2, "src/nodempc/studies/observe.py": 1, "src/nodempc/studies/pixels.py": 1,
    "src/nodempc/studies/plants.py": 1, "stages/collect.py": 1, "stages/horizon.py": 2, "stages/mpc.py": 1, "stages/report.py": 1,
    "stages/split.py": 1, "stages/train.py": 1, "stages/value.py": 2,
}


def branches(source: str) -> list[int]:
    """The lines of ``source`` that branch on a particular plant or observation kind (see ``BRANCH_NAMES``)."""
    import ast

    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Compare):
            continue
        sides = [node.left, *node.comparators]
        sides += [e for side in sides if isinstance(side, (ast.Tuple, ast.List, ast.Set)) for e in side.elts]
        named = any(isinstance(s, ast.Constant) and s.value in BRANCH_NAMES for s in sides)
        equality = any(isinstance(op, (ast.Eq, ast.NotEq, ast.In, ast.NotIn)) for op in node.ops)
        identity = any(isinstance(op, (ast.Is, ast.IsNot)) for op in node.ops) and any(
            isinstance(s, ast.Name) and s.id in PLANTS for s in sides)
        if (named and equality) or identity:
            found.append(node.lineno)
    return found


def test_no_new_branch_on_a_particular_plant_or_observation_kind():
    counts = {}
    for path in sorted([*PACKAGE.rglob("*.py"), *(ROOT / "stages").glob("*.py")]):
        rel = path.relative_to(ROOT).as_posix()
        if rel.removeprefix("src/nodempc/").startswith(BRANCH_FREE):
            continue
        if n := len(branches(path.read_text())):
            counts[rel] = n
    risen = {f: (n, STANDING_BRANCHES.get(f, 0)) for f, n in counts.items() if n > STANDING_BRANCHES.get(f, 0)}
    fallen = {f: (counts.get(f, 0), n) for f, n in STANDING_BRANCHES.items() if counts.get(f, 0) < n}
    assert not risen, f"new branches on a plant or observation kind (file: (now, allowed)); hang them off the plant, the kind or a task: {risen}"
    assert not fallen, f"branches removed: lower STANDING_BRANCHES to what stands (file: (now, listed)): {fallen}"


@pytest.mark.parametrize("planted", ['if params.plant == "pendulum":\n    x = 1\n', "if plant is not acrobot:\n    x = 1\n",
                                     'x = 1 if kind != "angles" else 2\n', 'if name in ("acrobot",):\n    pass\n'])
def test_the_branch_rule_catches_a_planted_branch(planted):
    assert branches(planted) == [1]
    assert branches('if params.plant_settings("x"):\n    pass\nif plant.NAME:\n    pass\n') == []  # asking the plant is no branch
