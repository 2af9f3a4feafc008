"""The `nodempc` command: a table over the entry points whose help never imports torch or MLflow."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from nodempc.__main__ import COMMANDS, main

ROOT = Path(__file__).resolve().parents[1]
NODEMPC = Path(sys.executable).parent / "nodempc"


def test_the_top_help_lists_every_command(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(f"  {name} " in out for name in COMMANDS)


def test_every_command_names_a_module_with_a_main_block():
    for name, (module, _) in COMMANDS.items():
        path = ROOT / "src" / Path(*module.split(".")).with_suffix(".py")
        tree = ast.parse(path.read_text())
        assert any(isinstance(n, ast.If) and "__main__" in ast.unparse(n.test) for n in tree.body), name


def test_each_help_exits_0_from_the_modules_own_docstring_without_importing_torch_or_mlflow():
    # In a fresh interpreter: what a user's `nodempc NAME --help` pays for is this process's imports.
    script = ("import sys\nfrom nodempc.__main__ import COMMANDS, main\n"
              "for name in COMMANDS:\n    assert main([name, '--help']) == 0, name\n"
              "heavy = [m for m in ('torch', 'mlflow', 'dvc', 'numpy') if m in sys.modules]\nassert not heavy, heavy\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "usage: nodempc presets" in out.stdout and "python -m nodempc.studies.presets run as-reported" in out.stdout


@pytest.mark.skipif(not NODEMPC.exists(), reason="the console script is installed by `make venv` (pip install -e .)")
def test_the_console_script_runs_an_entry_point_and_passes_its_exit_status(tmp_path):
    ok = subprocess.run([str(NODEMPC), "presets", "list"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert ok.returncode == 0 and ok.stdout.startswith("as-reported: ")
    bad = tmp_path / "params.yaml"
    bad.write_text((ROOT / "params.yaml").read_text().replace("seed: 0 ", "sead: 0 ", 1))  # a typo
    out = subprocess.run([str(NODEMPC), "validate", str(bad)], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode != 0 and "sead: unknown key" in out.stderr and out.stderr.count("\n") == 1, out.stderr
    unknown = subprocess.run([str(NODEMPC), "presetz"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert unknown.returncode == 2 and "unknown command 'presetz'" in unknown.stderr
    for module in ("nodempc.studies.presets", "nodempc.studies.datasize"):  # their own --help: exit 0 too
        assert subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, timeout=120, cwd=ROOT).returncode == 0
