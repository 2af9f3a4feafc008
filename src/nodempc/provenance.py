"""Where a study's result came from: the commit, a dirty flag, a digest of the code that made it, its params.

A study result (``metrics/mbrl.json``'s entries, ``benchmarks/dqn.json``'s, ``presets/results/datasize.json``)
is made by a command outside ``dvc repro``, so DVC cannot say when it is stale. Each records
``provenance`` = {"commit", "dirty", "code_digest", "code", "entry", "params"}:

* ``entry``: the script or module that ran (``benchmarks/dqn.py``, ``nodempc.studies.mbrl``);
* ``code``: every file of ours that running it imports (the entry and its transitive ``nodempc`` imports);
* ``code_digest``: sha256 over those files' paths and bytes; ``dirty``: whether any of them differs from ``commit``.

``is_stale`` recomputes the digest from the entry as the code stands now: a result is current when the
same entry would import the same bytes. ``nodempc.studies.status`` lists them all (``make status``).
The DVC outputs of the default pipeline carry no provenance: ``dvc.lock`` pins their code.
"""

from __future__ import annotations

import ast
import hashlib
import subprocess
from functools import cache
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]  # the repository (src/nodempc/provenance.py)
PACKAGE = ROOT / "src" / "nodempc"


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def modules() -> dict[str, Path]:
    """Every nodempc module by dotted name -> its file."""
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def imports_of(path: Path) -> set[str]:
    """The nodempc modules a file imports (at any depth of the file, outside ``if TYPE_CHECKING:``)."""
    found: set[str] = set()
    known = modules()

    def visit(node: ast.AST) -> None:
        if _type_checking(node):
            return
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "nodempc" and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in known)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "nodempc")
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text()))
    return {m for m in found if m in known}


def closure(path: Path) -> set[str]:
    """Every nodempc module that importing ``path`` runs: its imports, their packages' ``__init__``, recursively."""
    seen: set[str] = set()
    todo = list(imports_of(path))
    while todo:
        mod = todo.pop()
        parts = mod.split(".")
        for k in range(1, len(parts) + 1):  # importing a.b.c runs a, a.b and a.b.c
            name = ".".join(parts[:k])
            if name not in seen:
                seen.add(name)
                todo.extend(imports_of(modules()[name]))
    return seen


PIPELINE = "dvc.yaml"  # the entry of a result made by the pipeline itself (an exported DVC experiment)


def pipeline_code(root: Path = ROOT, dvc_yaml: str | None = None) -> list[str]:
    """dvc.yaml and every code path (under src/ or stages/) one of its stages depends on, as the file stands
    (or as ``dvc_yaml``'s text says)."""
    import yaml

    stages = yaml.safe_load(dvc_yaml if dvc_yaml is not None else (root / PIPELINE).read_text())["stages"]
    deps = {d for st in stages.values() for d in (st.get("deps") or []) + ((st.get("do") or {}).get("deps") or []) if isinstance(d, str)}
    return [PIPELINE, *sorted(d for d in deps if d.startswith(("src/", "stages/")))]


def _expand(paths: list[str], listing: Any) -> list[str]:
    """Folder deps -> their source files (``listing(folder)``: the files under it), sorted; bytecode left out."""
    out = []
    for p in paths:
        found = listing(p)
        out += found if found else [p]
    return sorted({f for f in out if "__pycache__" not in f and not f.endswith(".pyc")})


def entry_path(entry: str) -> Path:
    """A script path relative to the repository (``benchmarks/dqn.py``) or a nodempc module (``nodempc.studies.mbrl``)."""
    if entry in modules():
        return modules()[entry]
    path = ROOT / entry
    if not path.is_file():
        raise FileNotFoundError(f"unknown entry {entry!r}: neither a nodempc module nor a file of the repository")
    return path


def code_files(entry: str) -> list[str]:
    """The entry's file and every nodempc file it imports, as sorted paths relative to the repository; for the
    pipeline (``dvc.yaml``), every file of the code its stages depend on."""
    if entry == PIPELINE:
        return _expand(pipeline_code(), lambda p: [str(f.relative_to(ROOT)) for f in sorted((ROOT / p).rglob("*")) if f.is_file()]
                       if (ROOT / p).is_dir() else [])
    path = entry_path(entry)
    packages = {".".join(entry.split(".")[:k]) for k in range(1, entry.count(".") + 1)} if entry in modules() else set()
    files = {path, *(modules()[m] for m in closure(path) | packages)}
    return sorted(str(p.relative_to(ROOT)) for p in files)


def digest(files: list[str]) -> str:
    """sha256 over each file's path and bytes, in the given order (a missing file counts as such)."""
    h = hashlib.sha256()
    for f in files:
        p = ROOT / f
        h.update(f.encode() + b"\0" + (p.read_bytes() if p.is_file() else b"<missing>") + b"\0")
    return h.hexdigest()


def git(*args: str, cwd: Path | None = None) -> str | None:
    """The stripped output of ``git args`` in ``cwd`` (default: this repository); None where git fails or is missing."""
    try:
        out = subprocess.run(["git", "-C", str(cwd or ROOT), *args], capture_output=True, text=True, check=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def record_at(commit: str, entry: str, params: Any) -> dict[str, Any] | None:
    """The provenance of a result made at ``commit`` by the pipeline (``entry`` = ``dvc.yaml``: an exported DVC experiment),
    from git's objects; None where the commit is not in this clone. ``dirty`` is unknown (None): a DVC experiment runs
    on the commit plus the workspace's changes, and the export does not record them."""
    if entry != PIPELINE:
        raise ValueError(f"record_at reads the pipeline's code at a commit; {entry!r} is recorded by record() as it runs")
    text = git("show", f"{commit}:{PIPELINE}")
    if text is None:
        return None
    files = _expand(pipeline_code(dvc_yaml=text), lambda p: (git("ls-tree", "-r", "--name-only", commit, "--", p + "/") or "").split())
    h = hashlib.sha256()
    for f in files:
        blob = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{f}"], capture_output=True, check=False).stdout
        h.update(f.encode() + b"\0" + blob + b"\0")
    return {"commit": commit, "dirty": None, "code_digest": h.hexdigest(), "entry": entry, "code": files, "params": params}


def record(entry: str, params: Any) -> dict[str, Any]:
    """The provenance of a result the entry makes now, with ``params`` (any JSON-able description of its settings)."""
    files = code_files(entry)
    commit = git("rev-parse", "HEAD")
    changed = git("status", "--porcelain", "--", *files)
    return {"commit": commit, "dirty": bool(changed) if changed is not None else None, "code_digest": digest(files),
            "entry": entry, "code": files, "params": params}


def is_stale(provenance: Any) -> str | None:
    """None while the provenance's entry would run the same code now; else why the result is stale (one line)."""
    if not isinstance(provenance, dict) or "code_digest" not in provenance or "entry" not in provenance:
        return "no provenance: made by code older than the provenance record"
    try:
        files = code_files(provenance["entry"])
    except FileNotFoundError as err:
        return str(err)
    if digest(files) == provenance["code_digest"]:
        return None
    commit = provenance.get("commit")
    moved = sorted(set(files) ^ set(provenance.get("code", [])))
    changed = git("diff", "--name-only", commit, "--", *files) if commit else None
    what = sorted(set((changed or "").split()) | set(moved))
    listed = ", ".join(what[:5]) + (f" and {len(what) - 5} more" if len(what) > 5 else "")
    return f"its code changed since {(commit or 'an unknown commit')[:10]}: {listed or 'its files'}"
