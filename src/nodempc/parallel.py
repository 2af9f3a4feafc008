"""One executor for work that runs item by item: ``map(fn, items, jobs)`` and ``Executor``.

Every pool of the project that trains or plans goes through here, so each one has the same three guarantees:

- **Kernels chosen before torch computes.** ``pin=True`` (training) runs each item with ``kernels.PINS`` in
  effect: in spawned workers that start with them in their environment (a spawned worker imports torch before any
  initializer runs), or in this process only where they already hold here (``kernels.in_effect()``: the entry point
  pinned before it imported torch, as the train stage does). ``pin=None``: work that computes nothing with torch,
  which runs wherever it is. A process that did not pin, such
  as a study driver that has imported and used torch, sends even ``jobs=1`` to one spawned worker rather than
  train on native kernels. ``pin=False`` (planning, prediction) keeps the native kernels, as their stages do.
- **The same numbers for any ``jobs``.** Each item runs with ``threads`` torch threads (1 by default; ``None``
  for work without torch, which then is not imported), in a worker or here; results come back in the order of
  ``items``.
- **Progress with an ETA.** Each finished item logs ``desc: k/n done, elapsed, ETA`` (at most every
  ``every`` seconds, and always the last), through ``logging`` as the stages do.

A failing item stops the pool at once (the other workers are terminated) and its exception is raised here; a
worker that dies (killed, out of memory) raises ``BrokenProcessPool`` rather than hang.
Workers are spawned, never forked: fork after torch has started its threads is unsafe. ``fn`` and the items
must be picklable (module-level functions, plain data).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from typing import Any, TypeVar

import nodempc.kernels as kernels

T = TypeVar("T")
R = TypeVar("R")

log = logging.getLogger(__name__)
LOG_FORMAT = "%(asctime)s %(levelname)s [worker %(process)d] %(name)s: %(message)s"


def _init_worker(pin: bool | None, threads: int | None, level: int) -> None:
    """A spawned worker, started with the pins in its environment or without them (``_environment``): its torch
    threads and its log lines."""
    if pin and kernels.pinned() and not kernels.in_effect():  # a broken pool: the caller's map raises BrokenProcessPool
        raise RuntimeError("a pinned worker started without the pins in effect (nodempc.parallel._environment)")
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    logging.basicConfig(level=level, format=LOG_FORMAT, datefmt="%H:%M:%S")


@contextlib.contextmanager
def _environment(pin: bool | None) -> Iterator[None]:
    """This process's environment with the pins set (``pin``, where ``kernels.pinned()``) or removed (not ``pin``;
    ``None``: as it is), while workers are spawned: a spawned worker imports torch before its initializer runs, so
    it must start with them."""
    if pin is None:
        yield
        return
    saved = {k: os.environ.get(k) for k in kernels.PINS}
    if pin and kernels.pinned():
        os.environ.update(kernels.PINS)
    else:
        for k in kernels.PINS:
            os.environ.pop(k, None)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _eta(done: int, total: int, elapsed: float) -> str:
    if done == 0:
        return "ETA unknown"
    left = elapsed / done * (total - done)
    return f"ETA {_clock(left)}" if done < total else "done"


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


class Progress:
    """Log lines ``desc: k/n done (elapsed 1m05s, ETA 2m10s)`` as items finish."""

    def __init__(self, desc: str, total: int, every: float = 10.0, logger: logging.Logger = log) -> None:
        self.desc, self.total, self.every, self.log = desc, total, every, logger
        self.done, self.start, self.last = 0, time.perf_counter(), float("-inf")

    def step(self) -> None:
        self.done += 1
        now = time.perf_counter()
        if self.done == self.total or now - self.last >= self.every:
            self.last = now
            elapsed = now - self.start
            self.log.info("%s: %d/%d done (elapsed %s, %s)", self.desc, self.done, self.total, _clock(elapsed),
                          _eta(self.done, self.total, elapsed))


class Executor:
    """A pool of ``jobs`` spawned workers (or this process, see the module docstring), for several ``map`` calls.

    >>> with Executor(2, pin=True) as ex:          # doctest: +SKIP
    ...     weights = ex.map(train_one, seeds, desc="train gru seeds")
    """

    def __init__(self, jobs: int, *, pin: bool | None = False, threads: int | None = 1) -> None:
        if jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {jobs}")
        if threads is not None and threads < 1:
            raise ValueError(f"threads must be at least 1, got {threads}")
        self.jobs, self.pin, self.threads = jobs, pin, threads
        self.here = jobs == 1 and (pin is None or kernels.here(pin))
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close(terminate=exc[0] is not None)

    def _workers(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.jobs, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker,
                                             initargs=(self.pin, self.threads, logging.getLogger().getEffectiveLevel()))
        return self._pool

    def submit(self, fn: Callable[[T], R], item: T) -> Future[R]:
        """``fn(item)`` as a future (in this process, done at once, where the executor runs here)."""
        if self.here:
            future: Future[R] = Future()
            try:
                future.set_result(next(self._here(fn, [item], Progress("", 1, float("inf")))))
            except Exception as e:  # noqa: BLE001  (the caller's .result() raises it)
                future.set_exception(e)
            return future
        with _environment(self.pin):  # workers start on submit, and start with it: they import torch under it
            return self._workers().submit(fn, item)

    def imap(self, fn: Callable[[T], R], items: Iterable[T], desc: str = "work", every: float = 10.0) -> Iterator[R]:
        """``fn`` of each item, yielded in the order of ``items`` as soon as it and those before it are done."""
        items = list(items)
        progress = Progress(desc, len(items), every)
        if not items:
            return
        if self.here:
            yield from self._here(fn, items, progress)
            return
        with _environment(self.pin):
            futures = {self._workers().submit(fn, x): k for k, x in enumerate(items)}
        ready: dict[int, Any] = {}
        nxt = 0
        try:
            for future in as_completed(futures):
                ready[futures[future]] = future.result()
                progress.step()
                while nxt in ready:
                    yield ready.pop(nxt)
                    nxt += 1
        except BaseException:
            self.close(terminate=True)  # an interrupt or a failed item stops the other workers at once
            raise

    def _here(self, fn: Callable[[T], R], items: Sequence[T], progress: Progress) -> Iterator[R]:
        torch = None
        if self.threads is not None:
            import torch

            threads = torch.get_num_threads()
            torch.set_num_threads(self.threads)
        try:
            for x in items:
                out = fn(x)
                progress.step()
                yield out
        finally:
            if torch is not None:
                torch.set_num_threads(threads)

    def map(self, fn: Callable[[T], R], items: Iterable[T], desc: str = "work", every: float = 10.0) -> list[R]:
        """``[fn(x) for x in items]``, by this executor's workers (module docstring)."""
        return list(self.imap(fn, items, desc, every))

    def close(self, terminate: bool = False) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if terminate:
            processes = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                process.terminate()
            for process in processes:
                process.join()
        else:
            pool.shutdown(wait=True)


def map(fn: Callable[[T], R], items: Iterable[T], jobs: int, *, pin: bool | None = False, threads: int | None = 1, desc: str = "work",  # noqa: A001
        every: float = 10.0) -> list[R]:
    """``[fn(x) for x in items]`` in ``min(jobs, len(items))`` workers, results in order (module docstring)."""
    items = list(items)
    with Executor(max(1, min(jobs, len(items))), pin=pin, threads=threads) as ex:
        return ex.map(fn, items, desc, every)
