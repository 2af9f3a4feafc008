"""The pinned CPU kernels: training gives the same bytes whatever kernels the machine would pick (nodempc.kernels).

One machine cannot be two CPUs, but the choice a CPU makes can be imposed: ``ATEN_CPU_CAPABILITY`` and
``MKL_CBWR`` in the caller's environment stand for what another machine would pick natively. A training
that pins gives the same weights under either; without the pin (``NODEMPC_NATIVE_KERNELS=1``) the same
two choices give different weights, so the comparison can fail.
"""

import os
import platform
import subprocess
import sys
import textwrap

import pytest

TRAIN = textwrap.dedent(
    """
    import hashlib
    from nodempc import kernels

    kernels.pin()
    import torch
    from nodempc.data import collect, to_windows
    from nodempc.data.codec import Codec
    from nodempc.models import build_model
    from nodempc.models.training import TrainConfig, train_model

    table = collect(400, 40, "mixture", {"reset": 0.5, "energy_bounded": 0.5}, 20.0, seed=0)
    windows = to_windows(table, 1)
    codec = Codec()
    codec.fit(windows[0][:, 0], windows[0][:, 1])
    torch.manual_seed(0)
    model = build_model("mlp", codec, hidden=[64, 64])
    res = train_model("mlp", model, windows, windows, TrainConfig(iterations=30, eval_every=30, batch_size=64),
                      torch.Generator().manual_seed(0), torch.device("cpu"), progress=False)
    print(hashlib.sha256(b"".join(v.numpy().tobytes() for v in res.model.state_dict().values())).hexdigest())
    """
)
# What two different machines might pick natively: torch's scalar kernels with MKL's own dispatch, and torch's AVX2 kernels.
MACHINES = ({"ATEN_CPU_CAPABILITY": "default", "MKL_CBWR": "AUTO"}, {"ATEN_CPU_CAPABILITY": "avx2"})


def _weights(env: dict[str, str]) -> str:
    base = {k: v for k, v in os.environ.items() if k not in ("ATEN_CPU_CAPABILITY", "MKL_CBWR", "NODEMPC_NATIVE_KERNELS")}
    out = subprocess.run([sys.executable, "-c", TRAIN], env={**base, **env}, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip()


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"), reason="the pins are x86-64's (torch's AVX2 kernels, MKL)")
def test_training_gives_the_same_bytes_under_two_machines_kernel_choices():
    pinned = [_weights(m) for m in MACHINES]
    assert pinned[0] == pinned[1]
    native = [_weights({**m, "NODEMPC_NATIVE_KERNELS": "1"}) for m in MACHINES]
    assert native[0] != native[1], "the two kernel choices give the same weights here: the test could not fail"
