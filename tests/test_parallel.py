"""nodempc.parallel: one executor for the pools that train and plan (kernels pinned before torch computes, the same
results for any number of jobs, progress with an ETA, a failure that stops the pool)."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from concurrent.futures.process import BrokenProcessPool

import pytest

from nodempc import kernels, parallel

pytestmark = pytest.mark.skipif(not kernels.pinned(), reason="the pins apply on x86-64 only")


def _kernels(x: int) -> tuple[int, str | None, str | None, bool, int]:
    """What a worker (or this process) computes with: the item, its pins, whether they hold, its torch threads."""
    import torch

    return x * x, os.environ.get("ATEN_CPU_CAPABILITY"), os.environ.get("MKL_CBWR"), kernels.in_effect(), torch.get_num_threads()


def _train(seed: int) -> bytes:
    """A few Adam steps of a small MLP: the bytes of its weights."""
    import torch

    gen = torch.Generator().manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(4, 32), torch.nn.Tanh(), torch.nn.Linear(32, 4))
    for p in net.parameters():
        torch.nn.init.normal_(p, std=0.3, generator=gen)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    x = torch.randn(256, 4, generator=gen)
    for _ in range(20):
        opt.zero_grad()
        torch.nn.functional.mse_loss(net(x), x.flip(1)).backward()
        opt.step()
    return b"".join(p.detach().numpy().tobytes() for p in net.parameters())


def _fail_at_two(x: int) -> int:
    if x == 2:
        raise ValueError("item 2 is bad")
    return x


def _die(_: int) -> int:
    os._exit(3)


def test_results_come_back_in_order_and_the_same_for_any_number_of_jobs() -> None:
    one = parallel.map(_train, [3, 1, 2], 1, pin=True)
    two = parallel.map(_train, [3, 1, 2], 2, pin=True)
    assert one == two
    assert len(set(one)) == 3  # three seeds, three different models


def test_training_workers_start_with_the_pins_and_planning_workers_without() -> None:
    pinned = parallel.map(_kernels, [1, 2, 3], 2, pin=True)
    assert pinned == [(x * x, "avx2", "COMPATIBLE", True, 1) for x in (1, 2, 3)]  # in the items' order
    native = parallel.map(_kernels, [1, 2], 2, pin=False, threads=2)
    assert [(r[1], r[2], r[3], r[4]) for r in native] == [(None, None, False, 2)] * 2


def test_one_job_runs_here_only_where_this_process_has_the_right_kernels(monkeypatch: pytest.MonkeyPatch) -> None:
    for key in kernels.PINS:
        monkeypatch.delenv(key, raising=False)
    assert parallel.Executor(1).here  # planning: this (unpinned) process is right
    training = parallel.Executor(1, pin=True)
    assert not training.here  # this process did not pin before it imported torch: one spawned worker
    assert training.map(_kernels, [5]) == [(25, "avx2", "COMPATIBLE", True, 1)]
    assert "MKL_CBWR" not in os.environ  # the parent's environment is given back


def test_a_failing_item_raises_its_error_here() -> None:
    with pytest.raises(ValueError, match="item 2 is bad"):
        parallel.map(_fail_at_two, [1, 2, 3, 4], 2)


def test_a_dying_worker_raises_rather_than_hangs() -> None:
    with pytest.raises(BrokenProcessPool):
        parallel.map(_die, [1, 2], 2)


def test_progress_logs_an_eta(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="nodempc.parallel"):
        assert parallel.map(abs, [-1, -2, -3], 1, desc="absolutes", every=0) == [1, 2, 3]
    lines = [r.getMessage() for r in caplog.records if r.name == "nodempc.parallel"]
    assert lines[0].startswith("absolutes: 1/3 done") and "ETA" in lines[0]
    assert lines[-1].startswith("absolutes: 3/3 done") and lines[-1].endswith("done)")


@pytest.mark.parametrize(("jobs", "threads"), [(0, 1), (1, 0)])
def test_nonsense_sizes_are_refused(jobs: int, threads: int) -> None:
    with pytest.raises(ValueError, match="at least 1"):
        parallel.Executor(jobs, threads=threads)


PROBE = "import os, torch; from nodempc import kernels; kernels.pin_process(); print(kernels.in_effect(), os.environ.get(kernels.REEXEC))"


def test_a_command_that_trains_here_restarts_itself_with_the_pins() -> None:
    env = {k: v for k, v in os.environ.items() if k not in kernels.PINS and k != kernels.REEXEC}
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True).stdout.split()
    assert out == ["True", "1"]  # restarted once, with the pins from its start
    started = subprocess.run([sys.executable, "-c", PROBE], env={**env, **kernels.PINS}, capture_output=True, text=True, check=True)
    assert started.stdout.split() == ["True", "None"]  # started with them: no restart
    native = subprocess.run([sys.executable, "-c", PROBE], env={**env, kernels.OPT_OUT: "1"}, capture_output=True, text=True, check=True)
    assert native.stdout.split() == ["False", "None"]  # opted out: left alone
