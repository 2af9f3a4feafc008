"""A model registered before the library moved into wings still loads and predicts.

Such a model stores its code as MLflow saved it: a ``python_model`` file importing ``nodempc.registry`` and a copy
of the old flat package (``code_paths``). The old package is taken from git history (the last commit before the
move), a model is registered with it, and then loaded by name in a process that has imported today's nodempc
first, so that the stored file's imports resolve against today's package (the ``nodempc.registry`` shim), and
in a fresh process, where MLflow puts the stored copy first on the path.
"""

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from conftest import ROOT

OLD_LAYOUT = "f4d7e1ca0a4218a787e04a3309dd8aa3fabd0ad1"  # the last commit of the flat package

REGISTER = textwrap.dedent(
    """
    import sys
    import torch
    import nodempc
    from nodempc import registry, tracking
    from nodempc.data import collect, to_windows
    from nodempc.features import Codec
    from nodempc.models import build_model
    from nodempc.training import save_checkpoint

    assert nodempc.__file__.startswith(sys.argv[2]), nodempc.__file__  # the old package, not today's
    windows = to_windows(collect(300, 30, "mixture", {"reset": 0.5, "energy_bounded": 0.5}, 20.0, seed=0), 1)
    codec = Codec()
    codec.fit(windows[0][:, 0], windows[0][:, 1])
    torch.manual_seed(0)
    model = build_model("mlp", codec, hidden=[16, 16])
    save_checkpoint(sys.argv[1], "mlp", model, {"hidden": [16, 16]}, {})
    with tracking.stage_run("train", {"old": 1}, run_name="train@mlp") as run:
        registry.log_and_register(run.run_id, "mlp", [sys.argv[1]], [0], [0.1], {}, champion=True)
    """
)

LOAD = textwrap.dedent(
    """
    import sys
    if sys.argv[2] == "today-first":
        import nodempc.tracking  # today's package is imported before the stored model's code
    import mlflow
    import pandas as pd

    model = mlflow.pyfunc.load_model("models:/nodempc-mlp@champion")
    frame = pd.DataFrame({"th1": [0.05, -0.1], "th2": [0.0, 0.08], "dth1": [0.02, 0.0], "dth2": [-0.03, 0.1], "action": [0, 2]})
    print(model.predict(frame).to_numpy().tolist())
    print(sorted(m.__file__ for name, m in sys.modules.items() if name == "nodempc.registry"))
    """
)



def today(checkpoint: Path) -> str:
    """What today's package predicts from the checkpoint itself (in this process: the same code a fresh one would import),
    printed as LOAD prints it."""
    import pandas as pd

    from nodempc.models.training import load_checkpoint
    from nodempc.tracking.registry import predict_frame

    frame = pd.DataFrame({"th1": [0.05, -0.1], "th2": [0.0, 0.08], "dth1": [0.02, 0.0], "dth2": [-0.03, 0.1], "action": [0, 2]})
    return str(predict_frame(load_checkpoint(checkpoint)[0], frame).to_numpy().tolist())


@pytest.mark.slow
@pytest.mark.integration  # another version of the package, from git history
def test_a_model_registered_by_the_flat_package_loads_and_predicts_as_its_checkpoint(tmp_path, mlflow_store):
    old = tmp_path / "old"
    old.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", OLD_LAYOUT, "src/nodempc"], capture_output=True)
    if archive.returncode != 0:
        pytest.skip(f"needs the git history holding {OLD_LAYOUT[:8]} (a shallow clone lacks it)")
    subprocess.run(["tar", "-x", "-C", str(old)], input=archive.stdout, check=True)
    checkpoint = tmp_path / "seed0.pt"
    env = {"MLFLOW_TRACKING_URI": mlflow_store, "PATH": str(Path(sys.executable).parent), "MLFLOW_DISABLE_TELEMETRY": "true",
           "OMP_NUM_THREADS": "1"}  # as the test process: its predictions are compared as printed digits
    out = subprocess.run([sys.executable, "-c", REGISTER, str(checkpoint), str(old / "src")], cwd=tmp_path, capture_output=True, text=True,
                         env={**env, "PYTHONPATH": str(old / "src")}, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]

    def run(code: str, *args: str) -> str:
        done = subprocess.run([sys.executable, "-c", code, *args], cwd=tmp_path, capture_output=True, text=True, env=env, timeout=300)
        assert done.returncode == 0, done.stderr[-3000:]
        return done.stdout.strip()

    expected = today(checkpoint)
    shimmed, shim = run(LOAD, "", "today-first").splitlines()
    assert shimmed == expected and shim.endswith("src/nodempc/registry.py']") and "/artifacts/code/" not in shim  # through today's shim
    stored, copy = run(LOAD, "", "fresh").splitlines()
    assert stored == expected and "/artifacts/code/nodempc/registry.py" in copy  # through the model's stored copy of the old package
