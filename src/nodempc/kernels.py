"""Training arithmetic that does not follow the chip's own picks: torch's and MKL's kernels pinned.

What this gives, measured (docs/pipeline.md, benchmarks/cpu_dependence.json): on one machine, no choice that another
CPU would make natively (torch's AVX-512 kernels, MKL's AUTO branch, NumPy's dispatch level, threads, denormals)
changes the trained bytes. Between two CPU models (an Intel Xeon with AVX-512 against an AMD EPYC) the weights still
differed in the last digits, which one machine cannot impose: byte-identical models are promised on the same CPU
model only.

torch picks its vectorised kernels at run time by the CPU's capability (AVX2 or AVX-512), and MKL, its
BLAS, picks a code path per chip (and another on AMD than on Intel). Either choice moves the last digits
of a matrix product, so a model trained on one machine differed from the same params trained on another,
and DVC then reran every stage downstream. ``pin`` fixes both before torch computes anything:

=======================  ==============  ==========================================================
variable                 value           what it fixes
=======================  ==============  ==========================================================
``ATEN_CPU_CAPABILITY``  ``avx2``        torch's kernels: the AVX2 build on every CPU that has AVX2
``MKL_CBWR``             ``COMPATIBLE``  MKL's branch: its SSE2 code path, the same on Intel and AMD
=======================  ==============  ==========================================================

(MKL's ``AVX2`` branch would be faster but holds only across Intel CPUs: on others MKL falls back to its
own dispatch.) The entry points that train call ``pin`` first: ``stages/train.py`` and the MBRL loop's command
(``benchmarks/cpu_kernels.py`` measures, through the train stage, what the pins cost (MKL's COMPATIBLE branch trains
about 1.5-2x slower than its native one here)). The stages that plan and evaluate keep the native kernels:
they are faster there, and MKL's COMPATIBLE branch makes a row's product depend on how many rows share
the call, which would break the prefix-shared rollout's bit-for-bit equality with the dense one
(tests/test_fused.py). Their results may differ in the last digits between CPUs; with byte-identical
models DVC does not rerun them. ``NODEMPC_NATIVE_KERNELS=1`` leaves both libraries to their own choice
(weights then match only on the same CPU model). Off x86-64 (e.g. aarch64, no MKL) nothing is pinned.
"""

from __future__ import annotations

import logging
import os
import platform
import sys

PINS = {"ATEN_CPU_CAPABILITY": "avx2", "MKL_CBWR": "COMPATIBLE"}
OPT_OUT = "NODEMPC_NATIVE_KERNELS"
X86_64 = ("x86_64", "amd64")

log = logging.getLogger(__name__)


def pinned() -> bool:
    """Whether this process pins the kernels (x86-64 and no ``NODEMPC_NATIVE_KERNELS=1``)."""
    return platform.machine().lower() in X86_64 and os.environ.get(OPT_OUT, "") != "1"


def pin() -> None:
    """Set ``PINS`` in this process's environment (child processes inherit it), unless opted out.

    Call it before torch computes anything: both libraries read their variable once, at their first
    computation (importing torch is fine). A torch that has already chosen keeps its choice, which is
    reported as a warning.
    """
    if not pinned():
        return
    os.environ.update(PINS)
    if "torch" in sys.modules:
        capability = sys.modules["torch"].backends.cpu.get_cpu_capability()
        if capability not in ("AVX2", "DEFAULT"):
            log.warning("torch chose its %s kernels before kernels.pin(): call it before torch computes, for the AVX2 kernels", capability)
