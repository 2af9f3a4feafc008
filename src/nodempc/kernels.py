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

(MKL's ``AVX2`` branch would be faster but holds only across Intel CPUs: on others MKL falls back to its own
dispatch.) Every training entry point pins the same way: ``stages/train.py`` and ``stages/value.py`` call ``pin``
before they import torch; the study commands that train in their own process (the MBRL loop, the pixels study, the
loop tuning) call ``pin_process``, which restarts the command with the pins where they were set too late; the pools
that train (``nodempc.parallel`` with ``pin=True``) start each spawned worker with the pins in its environment, and
run in the calling process only where ``in_effect()`` says they hold there. (``benchmarks/cpu_kernels.py``
measures, through the train stage, what the pins cost: MKL's COMPATIBLE branch trains about 1.5-2x slower than its
native one here.) The stages that plan and evaluate keep the native kernels: they are faster there, and MKL's
COMPATIBLE branch makes a row's product depend on how many rows share the call, which would break the prefix-shared
rollout's bit-for-bit equality with the dense one (tests/test_fused.py). Their results may differ in the last
digits between CPUs; with byte-identical models DVC does not rerun them. ``NODEMPC_NATIVE_KERNELS=1`` leaves both
libraries to their own choice (weights then match only on the same CPU model). Off x86-64 (e.g. aarch64, no MKL)
nothing is pinned.
"""

from __future__ import annotations

import logging
import os
import platform
import sys
from pathlib import Path

PINS = {"ATEN_CPU_CAPABILITY": "avx2", "MKL_CBWR": "COMPATIBLE"}
OPT_OUT = "NODEMPC_NATIVE_KERNELS"
X86_64 = ("x86_64", "amd64")

log = logging.getLogger(__name__)


def _from_start() -> bool:
    """Whether the pins were in this process's environment when it started (a worker spawned by ``nodempc.parallel``,
    or a shell that set them): nothing can have computed before them. Linux keeps the starting environment in
    /proc/self/environ; elsewhere, the pins are set as this module is imported before torch."""
    try:
        start = set(Path("/proc/self/environ").read_bytes().split(b"\0"))
    except OSError:
        return all(os.environ.get(k) == v for k, v in PINS.items()) and "torch" not in sys.modules
    return all(f"{k}={v}".encode() in start for k, v in PINS.items())


_FROM_START = _from_start()
_early = False  # pin() ran here before torch was imported


def pinned() -> bool:
    """Whether this process pins the kernels (x86-64 and no ``NODEMPC_NATIVE_KERNELS=1``)."""
    return platform.machine().lower() in X86_64 and os.environ.get(OPT_OUT, "") != "1"


def pin() -> None:
    """Set ``PINS`` in this process's environment (child processes inherit it), unless opted out.

    Call it before torch computes anything: both libraries read their variable once, at their first
    computation (importing torch is fine). A torch that has already chosen keeps its choice, which is
    reported as a warning.
    """
    global _early
    if not pinned():
        return
    _early = _early or "torch" not in sys.modules
    os.environ.update(PINS)
    if "torch" in sys.modules:
        capability = sys.modules["torch"].backends.cpu.get_cpu_capability()
        if capability not in ("AVX2", "DEFAULT"):
            log.warning("torch chose its %s kernels before kernels.pin(): call it before torch computes, for the AVX2 kernels", capability)


def in_effect() -> bool:
    """Whether this process computes with the pins: ``PINS`` in its environment since before torch was imported (set
    by ``pin`` or inherited), and a torch that chose the AVX2 kernels. MKL reads ``MKL_CBWR`` at its first call, which
    cannot be asked: pins set after torch was imported do not count."""
    if any(os.environ.get(k) != v for k, v in PINS.items()) or not (_FROM_START or _early):
        return False
    torch = sys.modules.get("torch")
    return torch is None or torch.backends.cpu.get_cpu_capability() in ("AVX2", "DEFAULT")


REEXEC = "NODEMPC_PINNED_REEXEC"


def pin_process() -> None:
    """For a command that trains in its own process: the pins in effect from its start. Call it in the command's
    ``if __name__ == "__main__":`` block only (it may replace the process).

    Where they are not (the command was started without them and has imported torch, which may already have chosen
    its kernels), the same command line is executed again with ``PINS`` in its environment, once. Does nothing where
    the pins are off (``NODEMPC_NATIVE_KERNELS=1``, not x86-64).
    """
    if not pinned() or in_effect():
        return
    if os.environ.get(REEXEC) == "1":
        log.warning("the pins are not in effect even after a restart with them: training here runs on %s kernels",
                    sys.modules["torch"].backends.cpu.get_cpu_capability() if "torch" in sys.modules else "torch's own")
        return
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], {**os.environ, **PINS, REEXEC: "1"})


def here(pin: bool) -> bool:
    """Whether work that wants the pins (``pin``) or the native kernels (not ``pin``) may run in this process."""
    return (not pinned() or in_effect()) if pin else not in_effect()
