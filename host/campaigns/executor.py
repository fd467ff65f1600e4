"""Campaigns of independent, seeded runs, and the executors that spread them over processes.

A campaign is a list of run specs (picklable values), a top-level function that turns one spec
into one small, picklable result, and an executor. The function must be deterministic for a
given spec: then a campaign's results depend only on its specs, never on the executor, the
number of workers or the order in which runs finish (``run_campaign`` returns them in spec
order). The Monte Carlo over model error (host/campaigns/montecarlo.py) is one campaign; a fault
campaign can reuse the same pieces.

Seeds: run ``i`` of a campaign seeded ``S`` draws from ``numpy.random.SeedSequence(S,
spawn_key=(i,))``, which is exactly child ``i`` of ``SeedSequence(S).spawn(n)``: the streams
are independent, and any single run can be replayed alone from ``(S, i)``.

Executors (all existing engines; none is home-made):
- ``serial``: in this process, in order (debugging, profiling, pdb);
- ``process`` (default): ``concurrent.futures.ProcessPoolExecutor`` on this machine,
  ``spawn`` start method (no fork of a process that may hold threads), workers = CPU count;
- ``dask``: ``distributed.Client``, on a ``LocalCluster`` of worker processes when no
  scheduler address is given, or on the cluster whose scheduler is at the given address.
  Workers import the function by name, so every worker needs this package installed with the
  same compiled extensions (docs/campaigns.md).
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import get_context
from types import TracebackType
from typing import Any, Protocol, Self, TypeVar

import numpy as np

from omburo.sim_hw.runtime.parent_death import end_with_parent

S = TypeVar("S")
R = TypeVar("R")

EXECUTORS = ("process", "dask", "serial")

SCHEDULER_TIMEOUT_S = 10.0
"""How long a Dask scheduler address may take to answer before the campaign gives up."""


@dataclass(frozen=True)
class RunSeed:
    """Where run ``index`` of the campaign seeded ``campaign_seed`` draws its numbers from."""

    campaign_seed: int
    index: int

    def __post_init__(self) -> None:
        if self.campaign_seed < 0 or self.index < 0:
            raise ValueError(f"seeds are non-negative integers, got {self}")

    def sequence(self) -> np.random.SeedSequence:
        """Child ``index`` of ``SeedSequence(campaign_seed).spawn(...)``."""
        return np.random.SeedSequence(self.campaign_seed, spawn_key=(self.index,))

    def rng(self) -> np.random.Generator:
        return np.random.default_rng(self.sequence())

    def int_seed(self, stream: int) -> int:
        """An integer seed for code that takes one (e.g. the simulation's sensor noise),
        from a sub-stream of this run's sequence (``stream`` 0, 1, ...: independent)."""
        child = np.random.SeedSequence(
            self.campaign_seed, spawn_key=(self.index, 1_000_000 + stream)
        )
        return int(child.generate_state(1, dtype=np.uint32)[0])


def run_seeds(campaign_seed: int, runs: int) -> list[RunSeed]:
    if runs < 1:
        raise ValueError(f"runs: at least 1, got {runs}")
    return [RunSeed(campaign_seed, i) for i in range(runs)]


class Executor(Protocol):
    """Runs ``fn`` on every spec; yields ``(position, result)`` as results arrive."""

    name: str
    workers: int

    def imap_unordered(
        self, fn: Callable[[Any], Any], specs: Sequence[Any]
    ) -> Iterator[tuple[int, Any]]: ...

    def close(self) -> None: ...

    def __enter__(self) -> Executor: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


class _ExecutorBase:
    """Context manager: ``with make_executor(...) as ex:`` closes it on the way out."""

    def close(self) -> None:
        pass

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class SerialExecutor(_ExecutorBase):
    name = "serial"

    def __init__(self) -> None:
        self.workers = 1

    def imap_unordered(self, fn: Callable[[S], R], specs: Sequence[S]) -> Iterator[tuple[int, R]]:
        for i, spec in enumerate(specs):
            yield i, fn(spec)


def _worker_start(parent: int) -> None:
    """A pool worker's first act: Ctrl-C is the parent's to handle (it ends the workers;
    a worker's own KeyboardInterrupt would only print a traceback), and the worker ends
    with its parent, even one killed outright (sim_hw/runtime/parent_death.py)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    end_with_parent(parent)


class ProcessExecutor(_ExecutorBase):
    """``ProcessPoolExecutor`` with at most ``2 * workers`` runs queued at a time, so a
    campaign of a million runs does not hold a million futures.

    Leaving it on an exception (Ctrl-C, SIGTERM) ends the workers at once instead of
    waiting for their runs; each worker also ends by itself if this process dies."""

    name = "process"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or os.cpu_count() or 1
        self._pool = ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=get_context("spawn"),
            initializer=_worker_start,
            initargs=(os.getpid(),),
        )

    def imap_unordered(self, fn: Callable[[S], R], specs: Sequence[S]) -> Iterator[tuple[int, R]]:
        pending: dict[Future[R], int] = {}
        todo = iter(enumerate(specs))
        window = 2 * self.workers
        while True:
            while len(pending) < window:
                nxt = next(todo, None)
                if nxt is None:
                    break
                pending[self._pool.submit(fn, nxt[1])] = nxt[0]
            if not pending:
                return
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield pending.pop(fut), fut.result()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def abort(self) -> None:
        """End the workers now (their runs are lost; finished ones were already taken)."""
        processes = list((getattr(self._pool, "_processes", None) or {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for p in processes:
            if p.is_alive():
                p.terminate()
        for p in processes:
            p.join(5.0)
            if p.is_alive():
                p.kill()
                p.join(1.0)

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


class DaskExecutor(_ExecutorBase):
    """``distributed.Client`` on a scheduler address, or on a ``LocalCluster`` it starts
    (worker processes, one thread each: the runs hold the GIL) and closes again."""

    name = "dask"

    def __init__(self, workers: int | None = None, scheduler: str | None = None) -> None:
        from distributed import Client, LocalCluster

        self._cluster = None
        if scheduler is None:
            self._cluster = LocalCluster(
                n_workers=workers or os.cpu_count() or 1,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            )
            self._client = Client(self._cluster)
        else:
            # an unreachable address: an OSError after this many seconds, not distributed's 30
            self._client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
        self.workers = sum(w["nthreads"] for w in self._client.scheduler_info()["workers"].values())

    @property
    def client(self) -> Any:
        """The ``distributed.Client`` (e.g. to ``client.run`` a check on every worker)."""
        return self._client

    def imap_unordered(self, fn: Callable[[S], R], specs: Sequence[S]) -> Iterator[tuple[int, R]]:
        from distributed import as_completed

        # pure=False: every run is a task of its own, even if two specs were equal
        futures = self._client.map(fn, list(specs), pure=False)
        position = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut, result in as_completed(futures, with_results=True):
                yield position[fut.key], result
        finally:
            self._client.cancel(futures)

    def close(self) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()


def make_executor(
    name: str = "process", workers: int | None = None, scheduler: str | None = None
) -> Executor:
    """One of ``EXECUTORS``; ``scheduler`` (an address such as ``tcp://host:8786``) only with
    ``dask``; ``workers`` is the local worker count (ignored with a scheduler address)."""
    if name not in EXECUTORS:
        raise ValueError(f"executor {name!r}: one of {', '.join(EXECUTORS)}")
    if workers is not None and workers < 1:
        raise ValueError(f"workers: at least 1, got {workers}")
    if scheduler is not None and name != "dask":
        raise ValueError("a scheduler address needs the dask executor (--executor dask)")
    if name == "serial":
        return SerialExecutor()
    if name == "process":
        return ProcessExecutor(workers)
    return DaskExecutor(workers, scheduler)


def run_campaign(
    fn: Callable[[S], R],
    specs: Sequence[S],
    executor: Executor,
    progress: bool | None = None,
    desc: str = "runs",
    on_result: Callable[[int, R], None] | None = None,
    done: dict[int, R] | None = None,
) -> list[R]:
    """Every spec through ``fn`` on ``executor``; the results in spec order.

    ``progress``: a tqdm bar on stderr as results come in; None = only when stderr is a
    terminal. ``on_result(position, result)`` is called as each result arrives (a journal
    keeps it there). ``done``: results already had (a resumed campaign), by position; only
    the other specs run.
    """
    from tqdm import tqdm

    show = sys.stderr.isatty() if progress is None else progress
    results: list[Any] = [None] * len(specs)
    done = done or {}
    for i, result in done.items():
        if 0 <= i < len(specs):
            results[i] = result
    todo = [i for i in range(len(specs)) if i not in done]
    with tqdm(total=len(specs), initial=len(specs) - len(todo), desc=desc, disable=not show,
              file=sys.stderr) as bar:  # fmt: skip
        for j, result in executor.imap_unordered(fn, [specs[i] for i in todo]):
            i = todo[j]
            results[i] = result
            if on_result is not None:
                on_result(i, result)
            bar.update(1)
    return results


def probe(seed: RunSeed) -> dict[str, Any]:
    """A trivial task: where it ran and the run's first draw. Checks that workers import
    this package and that a campaign's draws do not depend on where runs go."""
    import socket

    return {
        "index": seed.index,
        "draw": float(seed.rng().uniform()),
        "host": socket.gethostname(),
        "pid": os.getpid(),
    }
