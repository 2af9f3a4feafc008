"""The public surface: what ``nodempc`` itself names (``__all__``), imported on first use."""

import subprocess
import sys

import nodempc


def test_every_public_name_resolves_and_the_rest_is_refused():
    for name in nodempc.__all__:
        assert getattr(nodempc, name) is not None, name
    assert set(nodempc.__all__) <= set(dir(nodempc))
    try:
        nodempc.no_such_thing  # noqa: B018
    except AttributeError as e:
        assert "no_such_thing" in str(e)
    else:
        raise AssertionError("an unknown name must raise AttributeError")


def test_importing_the_package_imports_no_torch():
    """An entry point pins the kernels before torch is imported (nodempc.kernels): ``import nodempc`` must not import it."""
    code = "import sys, nodempc; from nodempc import kernels; print('torch' in sys.modules, 'mlflow' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
    code = "import sys, nodempc; nodempc.make_controller; print('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split() == ["True"]
