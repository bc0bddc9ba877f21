"""Where chunks of runs execute: a local process pool (default) or a Dask cluster.

Both engines run :func:`.worker.run_chunk` — one :func:`simulate_batch` call per chunk —
and keep at most two chunks per worker in flight, so results stream back while the rest
waits, a kill loses at most those, and Ctrl-C is answered within a chunk's time:

- **local**: :class:`concurrent.futures.ProcessPoolExecutor` with one process per core
  (``--workers``), started from a fork server that has already imported the simulator
  (:mod:`.forkserver`; the commands start it before they read the spec).
- **dask**: a ``distributed.Client`` on ``--scheduler tcp://host:8786`` (an existing
  cluster, whose workers need this package and its compiled kernels installed) or, with
  ``--scheduler local``, on a ``LocalCluster`` of processes on TCP loopback.

:func:`execute` drives either: it submits, collects in completion order, and on the first
Ctrl-C (:class:`Interrupt`) stops submitting and lets what is in flight finish (kept); a
second Ctrl-C drops it.
"""
from __future__ import annotations

import collections
import logging
import math
import os
import signal
import sys
import threading
import time
from concurrent import futures as cf
from dataclasses import dataclass
from typing import Any, Callable

from ..core.errors import BackhoeError
from . import forkserver
from .worker import run_chunk, warm


class SweepError(BackhoeError):
    """The engine failed (a worker died, the scheduler is unreachable)."""


def _ignore_sigint() -> None:
    # Ctrl-C reaches the whole process group; the parent decides what stops
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _warm(values=None) -> int:
    pid = warm(values)
    time.sleep(0.05)  # hold this process so the next warm-up task starts another
    return pid


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


@dataclass(kw_only=True)
class Spent:
    """What a sweep or a tuning ran and what it cost: runs, wall time of the runs and of the
    start-up before them, the workers' CPU time, sim time simulated, the engine's name."""
    interrupted: bool = False
    ran: int = 0
    wall_s: float = 0.0
    startup_s: float = 0.0
    cpu_s: float = 0.0
    sim_s: float = 0.0
    engine: str = ''


class LocalEngine:
    """One process per worker on this machine."""

    kind = 'local'

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or default_workers()
        self.pool = cf.ProcessPoolExecutor(self.workers, mp_context=forkserver.context(),
                                           initializer=_ignore_sigint)
        self.slots = 2 * self.workers
        self.warm()  # start every process now, so start-up is not counted as sweep time

    def warm(self, values=None) -> None:
        """Every worker ready to run (:func:`.worker.warm`, with a run's values: its models
        and reference table built)."""
        cf.wait([self.pool.submit(_warm, values) for _ in range(self.workers)])

    def describe(self) -> str:
        return f'{self.workers} local worker process{"es" if self.workers > 1 else ""}'

    def submit(self, chunk):
        return self.pool.submit(run_chunk, chunk)

    def wait(self, pending, timeout: float):
        done, _ = cf.wait(list(pending), timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return done

    def result(self, fut) -> dict[str, Any]:
        try:
            return fut.result()
        except cf.process.BrokenProcessPool:
            raise SweepError('a worker process died (killed or out of memory); the '
                             'finished rows are kept: run again with --resume') from None

    def cancel(self, pending) -> None:
        for f in pending:
            f.cancel()

    def close(self, abort: bool = False) -> None:
        if abort:
            # the public API cannot stop a running task; the processes are ours
            for p in list(getattr(self.pool, '_processes', {}).values()):
                p.terminate()
        self.pool.shutdown(wait=not abort, cancel_futures=True)


class DaskEngine:
    """A Dask distributed client: an existing scheduler, or a LocalCluster on loopback."""

    kind = 'dask'

    def __init__(self, address: str, workers: int | None = None) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:  # pragma: no cover - pinned in requirements.txt
            raise SweepError(f'--scheduler needs dask distributed: {exc}') from None
        self.cluster = None
        try:
            if address == 'local':
                import dask
                # the workers' statistical profiler samples every thread every 10 ms:
                # measurable CPU next to the simulation (bench/bench_sweep.py), not needed
                dask.config.set({'distributed.worker.profile.enabled': False})
                self.cluster = LocalCluster(n_workers=workers or default_workers(),
                                            threads_per_worker=1, processes=True,
                                            host='127.0.0.1', dashboard_address=None,
                                            silence_logs=logging.ERROR)
                self.client = Client(self.cluster)
            else:
                self.client = Client(address, timeout='10s')
        except (OSError, TimeoutError) as exc:
            if self.cluster is not None:
                self.cluster.close()
            raise SweepError(f'cannot reach the Dask scheduler {address}: '
                             f'{str(exc).splitlines()[0] if str(exc) else exc!r}') from None
        info = self.client.scheduler_info()
        self.threads = sum(w.get('nthreads', 1) for w in info.get('workers', {}).values())
        if not self.threads:
            self.client.wait_for_workers(1, timeout=60)
            info = self.client.scheduler_info()
            self.threads = sum(w.get('nthreads', 1) for w in info['workers'].values())
        self.address = self.client.scheduler.address
        self.slots = 2 * max(1, self.threads)

    def warm(self, values=None) -> None:
        """Every worker ready to run (:func:`.worker.warm` on each)."""
        self.client.run(warm, values)

    def describe(self) -> str:
        where = 'LocalCluster' if self.cluster is not None else 'cluster'
        return f'Dask {where} at {self.address} ({self.threads} worker threads)'

    def submit(self, chunk):
        return self.client.submit(run_chunk, chunk, pure=False)

    def wait(self, pending, timeout: float):
        from distributed import wait
        try:
            done, _ = wait(list(pending), timeout=timeout, return_when='FIRST_COMPLETED')
        except TimeoutError:
            return set()
        return done

    def result(self, fut) -> dict[str, Any]:
        return fut.result()

    def cancel(self, pending) -> None:
        if pending:
            self.client.cancel(list(pending))

    def close(self, abort: bool = False) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_engine(scheduler: str | None, workers: int | None):
    """``None``: the local pool; ``'local'`` or an address: Dask."""
    if workers is not None and workers < 1:
        raise SweepError(f'--workers must be >= 1, got {workers}')
    if scheduler:
        return DaskEngine(scheduler, workers)
    return LocalEngine(workers)


class StartingEngine:
    """`make_engine` in a thread: the pool's processes start (the fork server imports the
    simulator) while this process reads and expands the spec, so start-up overlaps.

    Only the local pool starts in the background (a Dask cluster is made at `get`).
    `close` may be called any number of times, before or after `get`.
    """

    def __init__(self, scheduler: str | None, workers: int | None) -> None:
        self._args = (scheduler, workers)
        self._engine = None
        self._error: BaseException | None = None
        self._closed = False
        self._thread = None
        if not scheduler:
            self._thread = threading.Thread(target=self._start, name='engine-start',
                                            daemon=True)
            self._thread.start()

    def _start(self) -> None:
        try:
            self._engine = make_engine(*self._args)
        except BaseException as exc:  # noqa: BLE001 - raised again by get()
            self._error = exc

    def get(self):
        """The engine, once started (raises what starting it raised)."""
        if self._thread is not None:
            self._thread.join()
        elif self._engine is None and self._error is None:
            self._start()
        if self._error is not None:
            raise self._error
        return self._engine

    def close(self, abort: bool = False) -> None:
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self._thread.join()
        if self._engine is not None:
            self._engine.close(abort=abort)


class Interrupt:
    """SIGINT as a request: the first Ctrl-C sets :attr:`requested` (the sweep stops
    submitting and lets running chunks finish); the second raises KeyboardInterrupt."""

    def __init__(self, message: str = 'stopping: finishing the running chunks '
                 '(Ctrl-C again to drop them)') -> None:
        self.requested = threading.Event()
        self.message = message
        self._old = None

    def __enter__(self) -> Interrupt:
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.requested.is_set():
            signal.signal(signal.SIGINT, signal.default_int_handler)
            raise KeyboardInterrupt
        self.requested.set()
        print(f'\n{self.message}', file=sys.stderr, flush=True)

    def __exit__(self, *exc) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def execute(engine, chunks: list, on_result: Callable[[int, dict[str, Any]], None],
            stop: Interrupt) -> bool:
    """Run every chunk on ``engine``, calling ``on_result(i, result)`` as each finishes.

    Returns True when all ran, False when a stop was requested (what was in flight then
    has finished and been passed to ``on_result``).  A second Ctrl-C raises
    KeyboardInterrupt after dropping what is in flight.
    """
    queue = collections.deque(enumerate(chunks))
    inflight: dict[Any, int] = {}
    try:
        while queue or inflight:
            if stop.requested.is_set():
                queue.clear()
                # not started yet: cancelled; started: they finish and are kept
                engine.cancel([f for f in inflight if not f.done()] if engine.kind == 'local'
                              else [])
            while queue and len(inflight) < engine.slots:
                i, chunk = queue.popleft()
                inflight[engine.submit(chunk)] = i
            for fut in engine.wait(list(inflight), 0.2):
                i = inflight.pop(fut)
                if fut.cancelled():
                    continue
                on_result(i, engine.result(fut))
    except KeyboardInterrupt:
        engine.cancel(list(inflight))
        raise
    return not stop.requested.is_set()


class Progress:
    """Runs done, rate, ETA and aggregate speed: a tqdm bar on a terminal, else a line
    every ``every`` seconds (and at the end)."""

    def __init__(self, total: int, initial: int, label: str, *, mode: str = 'auto',
                 every: float = 10.0, unit: str = 'run') -> None:
        self.total, self.done, self.label, self.unit = total, initial, label, unit
        self.sim = 0.0
        self.start = time.perf_counter()
        self.started_at = initial
        self.every, self._last = every, self.start
        tty = sys.stderr.isatty()
        self.mode = ('bar' if tty else 'lines') if mode == 'auto' else mode
        self.bar = None
        if self.mode == 'bar':
            from tqdm import tqdm
            self.bar = tqdm(total=total, initial=initial, unit=unit, desc=label,
                            file=sys.stderr, dynamic_ncols=True, smoothing=0.05)

    def rate(self) -> float:
        wall = time.perf_counter() - self.start
        return self.sim / wall if wall > 0 else 0.0

    def update(self, runs: int, sim_s: float) -> None:
        self.done += runs
        self.sim += sim_s
        if self.bar is not None:
            self.bar.set_postfix_str(f'{self.rate():.0f}x real time', refresh=False)
            self.bar.update(runs)
        elif self.mode == 'lines' and time.perf_counter() - self._last >= self.every:
            self._last = time.perf_counter()
            self._line()

    def _line(self) -> None:
        wall = time.perf_counter() - self.start
        new = self.done - self.started_at
        per_s = new / wall if wall > 0 else 0.0
        left = self.total - self.done
        eta = left / per_s if per_s > 0 else math.inf
        eta_text = f'{eta:.0f} s' if math.isfinite(eta) else '?'
        print(f'{self.label}: {self.done}/{self.total} {self.unit}s '
              f'({100 * self.done / max(1, self.total):.0f} %), {per_s:.1f} {self.unit}s/s, '
              f'{self.rate():.0f}x real time, ETA {eta_text}', file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        elif self.mode == 'lines':
            self._line()
