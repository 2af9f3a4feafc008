"""What the pipeline's bytes still depend on, on one machine: each knob another CPU might turn, one at a time.

Each row runs a fresh process that collects a small data set (NumPy: the batched Acrobot RK4, sin/cos) and trains a
small MLP on it with ``kernels.pin()`` (torch), then prints the hash of the data and of the weights. The knobs:

- NumPy's dispatch level (``NPY_DISABLE_CPU_FEATURES``): what an AVX2-only or an older CPU runs instead of AVX-512;
- torch's kernels (``ATEN_CPU_CAPABILITY``) and MKL's branch (``MKL_CBWR``) under the pin and without it;
- torch's thread count; flushing denormals to zero.

A knob whose row differs from the reference changes the results on a CPU that turns it. What this cannot show is a
second CPU vendor's arithmetic under the same settings (MKL's COMPATIBLE branch on Intel against AMD): that needs the
two machines.

    python benchmarks/cpu_dependence.py      # writes benchmarks/cpu_dependence.json (about a minute on 2 cores)
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks/cpu_dependence.json"

PROBE = textwrap.dedent(
    """
    import hashlib, json, os, sys
    from nodempc import kernels

    if os.environ.get("PROBE_NO_PIN") != "1":
        kernels.pin()
    import torch
    from nodempc.data import collect, to_windows
    from nodempc.data.codec import Codec
    from nodempc.models import build_model
    from nodempc.models.training import TrainConfig, train_model

    torch.set_num_threads(int(os.environ.get("PROBE_THREADS", "1")))
    torch.set_flush_denormal(os.environ.get("PROBE_FLUSH") == "1")
    table = collect(1000, 50, "mixture", {"reset": 0.5, "energy_bounded": 0.5}, 20.0, seed=0)
    import pyarrow as pa

    sink = pa.BufferOutputStream()  # the table's Arrow IPC bytes (a string column's to_numpy() holds object pointers)
    with pa.ipc.new_stream(sink, table.schema) as w:
        w.write_table(table)
    data = hashlib.sha256(sink.getvalue().to_pybytes()).hexdigest()[:16]
    windows = to_windows(table, 1)
    codec = Codec()
    codec.fit(windows[0][:, 0], windows[0][:, 1])
    torch.manual_seed(0)
    model = build_model("mlp", codec, hidden=[64, 64])
    res = train_model("mlp", model, windows, windows, TrainConfig(iterations=200, eval_every=200, batch_size=64),
                      torch.Generator().manual_seed(0), torch.device("cpu"), progress=False)
    weights = hashlib.sha256(b"".join(v.numpy().tobytes() for v in res.model.state_dict().values())).hexdigest()[:16]
    print(json.dumps({"data": data, "weights": weights}))
    """
)
_KNOBS = ("NPY_DISABLE_CPU_FEATURES", "ATEN_CPU_CAPABILITY", "MKL_CBWR", "NODEMPC_NATIVE_KERNELS", "PROBE_THREADS", "PROBE_FLUSH",
          "PROBE_NO_PIN")
NUMPY_ABOVE_V3 = "AVX512_SPR AVX512_ICL X86_V4"
ROWS = {
    "reference (pinned, 1 thread, this CPU's NumPy level)": {},
    "NumPy at X86_V3 (AVX2, no AVX-512)": {"NPY_DISABLE_CPU_FEATURES": NUMPY_ABOVE_V3},
    "NumPy at X86_V2 (baseline, no AVX2)": {"NPY_DISABLE_CPU_FEATURES": NUMPY_ABOVE_V3 + " X86_V3"},
    "pinned, caller asks ATEN_CPU_CAPABILITY=avx512": {"ATEN_CPU_CAPABILITY": "avx512"},
    "pinned, caller asks MKL_CBWR=AUTO": {"MKL_CBWR": "AUTO"},
    "not pinned: torch's and MKL's native choice": {"PROBE_NO_PIN": "1"},
    "not pinned, ATEN_CPU_CAPABILITY=default": {"PROBE_NO_PIN": "1", "ATEN_CPU_CAPABILITY": "default"},
    "not pinned, MKL_CBWR=AVX2": {"PROBE_NO_PIN": "1", "MKL_CBWR": "AVX2"},
    "2 torch threads": {"PROBE_THREADS": "2"},
    "denormals flushed to zero": {"PROBE_FLUSH": "1"},
}


def probe(env: dict[str, str]) -> dict[str, str]:
    base = {k: v for k, v in os.environ.items() if k not in _KNOBS}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**base, **env}, capture_output=True, text=True, timeout=600, cwd=ROOT)
    if out.returncode != 0:
        raise SystemExit(f"probe failed under {env}:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    import numpy as np
    from numpy._core._multiarray_umath import __cpu_features__

    from nodempc import provenance
    from nodempc.studies import logs

    log = logs("cpu_dependence")
    rows = {name: {"env": env, **probe(env)} for name, env in ROWS.items()}
    ref = rows[next(iter(ROWS))]
    for row in rows.values():
        row["data_as_reference"] = row["data"] == ref["data"]
        row["weights_as_reference"] = row["weights"] == ref["weights"]
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("model name")),
               platform.processor())
    numpy_on = [f for f in ("X86_V3", "X86_V4", "AVX512_ICL", "AVX512_SPR") if __cpu_features__.get(f)]
    result = {"cpu": cpu, "numpy": np.__version__, "numpy_targets_on": numpy_on, "rows": rows,
              "provenance": provenance.record("benchmarks/cpu_dependence.py", {"rows": ROWS})}
    OUT.write_text(json.dumps(result, indent=2) + "\n")
    for name, row in rows.items():
        print(f"{name:55s} data {'=' if row['data_as_reference'] else 'DIFFERS'}  weights {'=' if row['weights_as_reference'] else 'DIFFER'}")
    log.info("wrote %s", OUT.relative_to(ROOT))


if __name__ == "__main__":
    main()
