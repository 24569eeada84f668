"""The Ray backend: one actor per worker (`num_cpus=1`), each building the
job's policy once; tasks go to actors one at a time (or a few, for short
tasks) and results stream back to the driver, the single writer.

`--ray-address ADDR` joins an existing cluster (HOST:PORT of its head, the
port `ray start --head` printed, default 6379; `ray://HOST:10001` for Ray
Client; `auto` for the cluster this machine is part of); without it a local
Ray is started (and stopped at the end). An actor that dies (its process or
its node) is replaced by a fresh one; its task is retried up to `retries`
times, then recorded with its failure row (status `sim_error`).

Ray is optional: `pip install 'sim-eval[ray]'`.
"""
from __future__ import annotations

import logging
import os
import socket
import time
from collections import deque
from typing import Hashable, Iterable, Iterator

from sim_eval.backends.base import (DEFAULT_RETRIES, Attempts, BackendError, Job, Task, TaskQueue, Worker,
                                    one_line)

CONNECT_TIMEOUT_S = 3.0
MAX_START_FAILURES = 3
FREE_CPU_WAIT_S = 10.0
START_TIMEOUT_S = 600.0       # all workers gone and no replacement placed for this long: give up
LOCAL_OBJECT_STORE_BYTES = 512 * 2 ** 20     # a Ray started by sim-eval on this machine: keep it small
NOT_INSTALLED = "Ray is not installed; pip install 'sim-eval[ray]'"


def import_ray():
    """`ray`, or a one-line BackendError if it is not installed."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")     # no phoning home
    try:
        import ray
    except ImportError:
        raise BackendError(NOT_INSTALLED) from None
    return ray


def check_address(address: str | None, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """A bounded TCP check of a cluster address (ray.init itself may wait long)."""
    if address in (None, "", "auto", "local"):
        return
    hostport = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise BackendError(f"--ray-address {address!r}: expected HOST:PORT (the head's GCS port, e.g. "
                           "10.0.0.5:6379), ray://HOST:10001 or auto")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise BackendError(f"--ray-address {address}: cannot reach a Ray cluster there ({reason})") from None


def init_ray(address: str | None = None, num_cpus: int | None = None) -> tuple[bool, float]:
    """Connect to (or start) Ray unless it is already initialised.
    Returns (whether we started the connection, seconds it took)."""
    ray = import_ray()
    if ray.is_initialized():
        return False, 0.0
    address = address or os.environ.get("RAY_ADDRESS") or None
    check_address(address)
    t = time.perf_counter()
    kw = {"logging_level": logging.WARNING}
    try:
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, object_store_memory=LOCAL_OBJECT_STORE_BYTES, **kw)
    except (ConnectionError, TimeoutError, RuntimeError, ValueError) as exc:
        where = f"at {address}" if address else "locally"
        raise BackendError(f"could not start Ray {where}: {one_line(exc)}") from None
    return True, time.perf_counter() - t


class RayWorker:
    """The actor body (wrapped with ray.remote at run time, so this module
    imports without Ray)."""

    def __init__(self, job: Job):
        try:
            self.worker, self.error = Worker(job), None
        except BaseException as exc:  # noqa: BLE001 - reported by ready()
            self.worker, self.error = None, one_line(exc)

    def ready(self) -> dict:
        return {"error": self.error} if self.error else self.worker.info

    def run(self, key, payload):
        try:
            return "row", key, self.worker.run(payload)
        except Exception as exc:  # noqa: BLE001
            return "error", key, one_line(exc)


class _Actor:
    def __init__(self, cls, job: Job, index: int):
        self.index = index
        self.handle = cls.remote(job)
        self.ready_ref = self.handle.ready.remote()
        self.ready = False
        self.inflight: deque = deque()        # (ref, key, payload); the head runs
        self.info: dict = {}


class RayBackend:
    """`workers` Ray actors (default: one per CPU of the cluster)."""

    name = "ray"
    shared_filesystem = False     # nodes may not see the driver's disk: ship data, not paths

    def __init__(self, workers: int | None = None, address: str | None = None, retries: int = DEFAULT_RETRIES):
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
            raise BackendError(f"--workers {workers}: must be a positive integer")
        self.workers, self.address, self.retries = workers, address, retries
        self._actors: list[_Actor] = []
        self._job = None
        self._cls = None
        self._owns_ray = False
        self._start_failures = 0
        self.init_s = 0.0            # connecting to / starting Ray
        self.startup_s = 0.0         # that plus the actors building their policies
        self.info: dict = {}

    # -- lifecycle ------------------------------------------------------------------------------------------------
    def connect(self) -> float:
        ray = import_ray()
        owns, self.init_s = init_ray(self.address)
        self._owns_ray = self._owns_ray or owns
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if self.workers is not None and self.workers > cpus:
            raise BackendError(f"--workers {self.workers}: the Ray cluster has {cpus} CPU(s) and each worker "
                               "takes one")
        deadline = time.monotonic() + FREE_CPU_WAIT_S      # CPUs of actors just killed come back shortly
        while True:
            free = int(ray.available_resources().get("CPU", 0))
            if free >= (self.workers or cpus) or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        if self.workers is None:
            self.workers = max(1, free)
        if self.workers > free:     # actors would wait for CPUs that other work holds: say so, do not hang
            raise BackendError(f"--workers {self.workers}: only {free} of the Ray cluster's {cpus} CPUs are free "
                               "(each worker takes one)")
        return self.init_s

    def start(self, job: Job) -> float:
        if self._job == job and self._actors:
            return self.startup_s
        self._kill_actors()
        t = time.perf_counter()
        ray = import_ray()
        try:
            self.connect()
            self._cls = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(RayWorker)
            self._job = job
            self._start_failures = 0
            self._actors = [_Actor(self._cls, job, i) for i in range(self.workers)]
            for a in self._actors:
                self._await_ready(ray, a, raise_on_death=True)
        except BaseException:
            self.close()
            raise
        self.startup_s = self.init_s + (time.perf_counter() - t)
        return self.startup_s

    def _await_ready(self, ray, a: _Actor, raise_on_death: bool) -> bool:
        try:
            info = ray.get(a.ready_ref)
        except ray.exceptions.RayActorError as exc:
            if raise_on_death:
                raise BackendError(f"Ray worker {a.index} died during start-up: {one_line(exc)}") from None
            return False
        if "error" in info:
            raise BackendError(f"worker could not start: {info['error']}")
        a.ready, a.info = True, info
        for k in ("policy", "reads_ground_truth", "declares_resolution", "describe"):
            if k in info:
                self.info[k] = info[k]
        return True

    def _kill_actors(self) -> None:
        if self._actors:
            ray = import_ray()
            for a in self._actors:
                try:
                    ray.kill(a.handle, no_restart=True)
                except Exception:  # noqa: BLE001 - already gone
                    pass
        self._actors, self._job = [], None

    def close(self) -> None:
        self._kill_actors()
        if self._owns_ray:
            import_ray().shutdown()
            self._owns_ray = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- running --------------------------------------------------------------------------------------------------
    def map_unordered(self, job: Job, tasks: Iterable[Task]) -> Iterator[tuple[Hashable, object]]:
        ray = import_ray()
        self.start(job)
        queue = TaskQueue(tasks)
        attempts = Attempts(job, self.retries)
        attempts.info = self.info
        depth = 1 + job.prefetch
        finished = False
        stalled = time.monotonic()
        try:
            while True:
                for a in self._actors:
                    while a.ready and len(a.inflight) < depth:
                        task = queue.pop()
                        if task is None:
                            break
                        a.inflight.append((a.handle.run.remote(*task),) + task)
                if not any(a.inflight for a in self._actors):
                    task = queue.pop()
                    if task is None:
                        finished = True
                        return
                    queue.push_front([task])
                waiting = {a.inflight[0][0]: a for a in self._actors if a.inflight}   # heads finish first
                waiting.update({a.ready_ref: a for a in self._actors if not a.ready})
                done, _ = ray.wait(list(waiting), num_returns=1, timeout=5.0)
                if done or any(a.ready for a in self._actors):
                    stalled = time.monotonic()
                elif time.monotonic() - stalled > START_TIMEOUT_S:   # every worker lost and none can be placed
                    free = int(ray.available_resources().get("CPU", 0))
                    raise BackendError(f"no Ray worker could be restarted within {START_TIMEOUT_S:g} s "
                                       f"({free} CPU(s) free in the cluster)")
                for ref in done:
                    a = waiting[ref]
                    if not a.ready:
                        if not self._await_ready(ray, a, raise_on_death=False):
                            self._replace(a, starting=True)
                        continue
                    _, key, payload = a.inflight[0]
                    try:
                        kind, rkey, result = ray.get(ref)
                    except ray.exceptions.RayActorError as exc:
                        row = self._died(a, queue, attempts, one_line(exc))
                        if row is not None:
                            yield row
                        continue
                    a.inflight.popleft()
                    if kind == "error":
                        raise BackendError(f"task {key!r}: {result}")
                    yield key, attempts.mark(key, result)
        finally:
            if not finished:
                self._kill_actors()
                if self._owns_ray:
                    self.close()

    def _replace(self, a: _Actor, starting: bool) -> None:
        if starting:
            self._start_failures += 1
            if self._start_failures > MAX_START_FAILURES:
                raise BackendError(f"Ray worker {a.index} keeps dying during start-up")
        try:
            import_ray().kill(a.handle, no_restart=True)
        except Exception:  # noqa: BLE001
            pass
        self._actors[self._actors.index(a)] = _Actor(self._cls, self._job, a.index)

    def _died(self, a: _Actor, queue: TaskQueue, attempts: Attempts, why: str):
        _, key, payload = a.inflight.popleft()
        rest = [(k, p) for _, k, p in a.inflight]
        a.inflight.clear()
        row = attempts.died(key, payload, why)
        if row is None:
            queue.push_front([(key, payload)] + rest)
        else:
            queue.push_front(rest)
        self._replace(a, starting=False)
        return None if row is None else (key, row)
