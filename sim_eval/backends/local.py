"""Local backends: in-process, and a pool of worker processes.

`ProcessBackend` starts `workers` processes with the *spawn* start method (no
fork: numba, torch and OpenCV keep threads that a fork would copy half-way).
Each process builds the job's policy once, then runs tasks sent to it one by
one over its own pipe, so the driver always knows which task a process is
running: when a process dies (its sentinel fires) exactly that task is
charged, retried on a fresh process up to `retries` times, then given its
failure row; tasks merely queued behind it are requeued uncharged.
"""
from __future__ import annotations

import contextlib
import os
import pickle
import signal
import sys
import time
from collections import deque
from multiprocessing import connection
from typing import Hashable, Iterable, Iterator

from sim_eval.backends.base import (DEFAULT_RETRIES, Attempts, BackendError, Job, Task, TaskQueue, Worker,
                                    one_line)

START_TIMEOUT_S = 600.0       # a worker that neither starts nor dies (a model download?) in 10 min
MAX_START_FAILURES = 3        # processes dying before they are ready, per run


class InProcessBackend:
    """Runs every task in the calling process (one Worker, built once): what
    `run_suite` and `evaluate` run on. `policy`: the caller's policy object
    (else the job's PolicySpec is built). A task that raises is a bug or bad
    input, raised as it is (with its traceback)."""

    name = "in-process"
    workers = 1
    shared_filesystem = True

    def __init__(self, policy=None):
        self.policy = policy
        self._job = None
        self._worker = None
        self.startup_s = 0.0
        self.info: dict = {}

    def start(self, job: Job) -> float:
        if self._job != job or self._worker is None:
            self.close()
            t = time.perf_counter()
            self._worker = Worker(job, single_thread=False, policy=self.policy)   # the caller's threads stay
            self._job, self.info = job, dict(self._worker.info)
            self.startup_s = time.perf_counter() - t
        return self.startup_s

    def map_unordered(self, job: Job, tasks: Iterable[Task]) -> Iterator[tuple[Hashable, object]]:
        self.start(job)
        queue = TaskQueue(tasks)
        while (task := queue.pop()) is not None:
            key, payload = task
            yield key, self._worker.run(payload)

    def close(self) -> None:
        if self._worker is not None:
            self._worker.close()
        self._worker = self._job = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---------------------------------------------------------------------------
# worker processes
# ---------------------------------------------------------------------------

def _worker_main(conn, blob: bytes) -> None:
    """A worker process: build the policy once, then run tasks until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)        # Ctrl-C is the driver's to handle
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[var] = "1"                             # before torch / numba load
    try:
        job = pickle.loads(blob)
        worker = Worker(job)
    except BaseException as exc:  # noqa: BLE001 - reported to the driver as one line
        try:
            conn.send(("init_error", one_line(exc)))
        except OSError:
            pass
        return
    try:
        conn.send(("ready", worker.info))
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):                   # the driver is gone
                return
            if msg is None:
                return
            key, payload = msg
            try:
                result = ("row", key, worker.run(payload))
            except Exception as exc:  # noqa: BLE001
                result = ("error", key, one_line(exc))
            conn.send(result)
    except (BrokenPipeError, EOFError, OSError):
        return
    finally:
        worker.close()


@contextlib.contextmanager
def _main_not_rerun():
    """Spawned workers need nothing from the driver's `__main__` (the job
    names modules of the project), so do not make them re-run it: a script
    without an `if __name__ == "__main__":` guard would otherwise start its
    own run in every worker."""
    main = sys.modules.get("__main__")
    saved = {a: main.__dict__[a] for a in ("__file__", "__spec__") if main is not None and a in main.__dict__}
    try:
        if main is not None:
            main.__dict__.pop("__file__", None)
            main.__dict__["__spec__"] = None
        yield
    finally:
        if main is not None:
            main.__dict__.pop("__spec__", None)
            main.__dict__.update(saved)


class _Slot:
    def __init__(self, ctx, blob: bytes, index: int):
        self.index = index
        parent, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child, blob), daemon=True,
                                name=f"sim-eval-worker-{index}")
        with _main_not_rerun():
            self.proc.start()
        child.close()
        self.conn = parent
        self.inflight: deque = deque()        # (key, payload): the head is running
        self.ready = False
        self.info: dict = {}
        self.started = time.perf_counter()


class ProcessBackend:
    """`workers` spawned processes; see the module docstring."""

    name = "local"
    shared_filesystem = True

    def __init__(self, workers: int = 2, retries: int = DEFAULT_RETRIES, start_method: str = "spawn"):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise BackendError(f"--workers {workers}: must be a positive integer")
        self.workers, self.retries, self.start_method = workers, retries, start_method
        self._slots: list[_Slot] = []
        self._job = None
        self._blob = b""
        self._ctx = None
        self._start_failures = 0
        self.startup_s = 0.0
        self.info: dict = {}

    # -- lifecycle ------------------------------------------------------------------------------------------------
    def start(self, job: Job) -> float:
        """Start the processes and wait until every one has built its policy."""
        if self._job == job and self._slots:
            return self.startup_s
        self.close()
        import multiprocessing as mp
        t = time.perf_counter()
        self._ctx = mp.get_context(self.start_method)
        self._job, self._blob = job, pickle.dumps(job)
        self._start_failures = 0
        self._slots = [_Slot(self._ctx, self._blob, i) for i in range(self.workers)]
        try:
            while not all(s.ready for s in self._slots):
                self._poll(None, None, [], timeout=1.0)
        except BaseException:
            self.close()
            raise
        self.startup_s = time.perf_counter() - t
        return self.startup_s

    def close(self) -> None:
        slots, self._slots, self._job = self._slots, [], None
        for s in slots:
            if s.proc.is_alive() and not s.inflight:
                try:
                    s.conn.send(None)
                except OSError:
                    pass
            else:
                s.proc.terminate()
        deadline = time.monotonic() + 5.0
        for s in slots:
            s.proc.join(max(0.0, deadline - time.monotonic()))
            if s.proc.is_alive():
                s.proc.terminate()
                s.proc.join(2.0)
            s.conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def pids(self) -> list[int]:
        return [s.proc.pid for s in self._slots]

    # -- running --------------------------------------------------------------------------------------------------
    def map_unordered(self, job: Job, tasks: Iterable[Task]) -> Iterator[tuple[Hashable, object]]:
        self.start(job)
        queue = TaskQueue(tasks)
        attempts = Attempts(job, self.retries)
        attempts.info = self.info
        depth = 1 + job.prefetch
        finished = False
        try:
            while True:
                for s in self._slots:                   # keep every ready worker busy
                    while s.ready and len(s.inflight) < depth:
                        task = queue.pop()
                        if task is None:
                            break
                        try:
                            s.conn.send(task)
                        except OSError:                   # it died: its sentinel will tell
                            queue.push_front([task])
                            break
                        s.inflight.append(task)
                if not any(s.inflight for s in self._slots):
                    task = queue.pop()
                    if task is None:
                        finished = True
                        return
                    queue.push_front([task])            # no worker ready yet (restarting): wait for one
                out: list = []
                self._poll(queue, attempts, out, timeout=5.0)
                for key, row in out:
                    yield key, row
        finally:
            if not finished:     # stopped early (error, Ctrl-C, consumer gone): results would be stale
                self.close()

    def _poll(self, queue, attempts, out: list, timeout) -> None:
        """Wait for messages or deaths; handle them (results appended to `out`)."""
        conns = {s.conn: s for s in self._slots}
        sentinels = {s.proc.sentinel: s for s in self._slots}
        ready = connection.wait(list(conns) + list(sentinels), timeout=timeout)
        if not ready:
            for s in self._slots:
                if not s.ready and time.perf_counter() - s.started > START_TIMEOUT_S:
                    raise BackendError(f"worker {s.index} did not start within {START_TIMEOUT_S:g} s")
            return
        handled = set()
        for obj in ready:
            s = conns.get(obj) or sentinels.get(obj)
            if s is None or id(s) in handled or s not in self._slots:
                continue
            alive = True
            try:
                while s.conn.poll():          # drain: a row may have been sent just before dying
                    self._message(s, s.conn.recv(), out, attempts)
            except (EOFError, OSError):
                alive = False
            if obj in sentinels or not alive:
                s.proc.join(1.0)
                if not s.proc.is_alive():
                    handled.add(id(s))
                    self._died(s, queue, attempts, out)

    def _message(self, s: _Slot, msg, out: list, attempts) -> None:
        kind = msg[0]
        if kind == "ready":
            s.ready, s.info = True, msg[1]
            for k in ("policy", "reads_ground_truth", "declares_resolution", "describe"):
                if k in s.info:
                    self.info[k] = s.info[k]
        elif kind == "init_error":
            raise BackendError(f"worker could not start: {msg[1]}")
        elif kind == "row":
            _, key, row = msg
            head = s.inflight.popleft()
            if head[0] != key:   # pragma: no cover - the protocol is strictly in order
                raise BackendError(f"worker {s.index} answered {key!r} while running {head[0]!r}")
            out.append((key, attempts.mark(key, row) if attempts else row))
        elif kind == "error":
            raise BackendError(f"task {msg[1]!r}: {msg[2]}")

    def _died(self, s: _Slot, queue, attempts, out: list) -> None:
        code = s.proc.exitcode
        why = (f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}")
        s.conn.close()
        i = self._slots.index(s)
        if not s.ready:
            self._start_failures += 1
            if self._start_failures > MAX_START_FAILURES or attempts is None:
                raise BackendError(f"worker {s.index} exited during start-up ({why})")
        if s.inflight:
            key, payload = s.inflight.popleft()
            rest = list(s.inflight)
            row = attempts.died(key, payload, f"worker {s.proc.pid} {why}")
            if row is None:
                queue.push_front([(key, payload)] + rest)
            else:
                out.append((key, row))
                queue.push_front(rest)
        self._slots[i] = _Slot(self._ctx, self._blob, s.index)
