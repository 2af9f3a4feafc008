"""`nodempc` and `python -m nodempc`: one command over the project's entry points (the pipeline's stages stay as dvc.yaml calls them).

    nodempc --help               this table
    nodempc NAME --help          what NAME does and its arguments (read from its module: no torch import, well under 1 s)
    nodempc NAME [ARGS...]       runs `python -m MODULE ARGS...` in this process

The table below is the whole of this module's logic: each entry names the module that does the work.
"""

from __future__ import annotations

import ast
import runpy
import sys
from collections.abc import Sequence
from pathlib import Path

# name -> (module, one line): every module here has a ``__main__`` block.
COMMANDS: dict[str, tuple[str, str]] = {
    "presets": ("nodempc.studies.presets", "the ablation steps and stand-alone studies as DVC experiments (list, check, run, queue, export)"),
    "datasize": ("nodempc.studies.datasize", "the data-size study: the pipeline at 100 ... 50,000 transitions, queued"),
    "observe": ("nodempc.studies.observe", "the hidden-state study: observation-history models and controllers"),
    "pixels": ("nodempc.studies.pixels", "the pixels study: an autoencoder, latent models and MPC from frames"),
    "plants": ("nodempc.studies.plants", "the cross-plant study: Pendulum-v1, CartPole-v1, MountainCar-v0"),
    "mbrl": ("nodempc.studies.mbrl", "the model-based RL loop: collect, train, plan, repeat"),
    "status": ("nodempc.studies.status", "which study results were made by code other than the code now"),
    "ui": ("nodempc.tracking.ui", "prepare the MLflow store for its UI (make ui starts it)"),
    "readme": ("nodempc.report.readme", "regenerate the README's results block from the result files"),
    "validate": ("nodempc.config", "check a params file against the schema: one line naming the first bad key"),
}


def _usage() -> str:
    width = max(map(len, COMMANDS))
    rows = "\n".join(f"  {name:<{width}}  {line}" for name, (_, line) in COMMANDS.items())
    return f"usage: nodempc NAME [ARGS...] | nodempc NAME --help\n\n{rows}\n"


def describe(name: str) -> str:
    """The help of one command: its module's docstring, read from the source without importing it."""
    module, line = COMMANDS[name]
    # The file beside this one, found without importing its package (nodempc.tracking imports MLflow: seconds).
    path = Path(__file__).parent.joinpath(*module.split(".")[1:]).with_suffix(".py")
    doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or line
    return f"usage: nodempc {name} [ARGS...]   (= python -m {module} [ARGS...])\n\n{doc}\n"


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage(), end="")
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"error: nodempc: unknown command {name!r}; choose one of {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    if rest[:1] in (["-h"], ["--help"]):
        print(describe(name), end="")
        return 0
    module = COMMANDS[name][0]
    sys.argv = [f"nodempc {name}", *rest]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    except SystemExit as done:  # the module's own exit status
        code = done.code
        if isinstance(code, str):
            print(code, file=sys.stderr)
            return 1
        return int(code or 0)
    return 0


if __name__ == "__main__":  # python -m nodempc
    raise SystemExit(main())
