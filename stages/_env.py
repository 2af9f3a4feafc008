"""Imported first by every stage: one line instead of a traceback when the stage runs under a Python that lacks
the project's dependencies (DVC runs ``python`` from PATH: a shell where the venv is not active has the system's)."""

import importlib.util
import sys

REQUIRED = ("numpy", "pyarrow", "yaml", "pydantic", "torch", "torchdiffeq", "gymnasium", "mlflow", "matplotlib", "nodempc")

_missing = [name for name in REQUIRED if importlib.util.find_spec(name) is None]
if _missing:
    sys.stderr.write(
        f"nodempc: {sys.executable} lacks {', '.join(_missing)}; run the pipeline with the project's venv: "
        "`make repro`, or `. .venv/bin/activate` (after `make venv`) before `dvc repro` / `dvc exp run`\n"
    )
    sys.exit(3)
