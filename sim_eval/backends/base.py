"""What every execution backend shares: the `Backend` protocol, the jobs a
worker runs, and the `Worker` that runs them.

A run is a list of tasks `(key, payload)`: the key is the episode's scenario
id (or the sample id), the payload what a worker needs to produce that key's
row (a ScenarioSpec; a sample reference). Rows depend on the payload only --
episodes are deterministic in their scenario seed, samples in (split, index,
seed) -- so which worker runs a task, and when, does not change any row.

A worker is created once per process (local) or actor (Ray) from a job: the
job names the policy (`PolicySpec`: registry name, checkpoint, options), never
a policy object, so each worker builds its policy once and tasks never carry
it (in-process, the worker may be given the caller's policy object). A
backend streams `(key, row)` back as tasks finish; the driver is the single
writer (sim_eval.rundir.RunDir.run).

Faults: a Python exception inside a task is a bug or bad input, as it would be
in-process: the run stops with a one-line error (rows so far are kept; resume
continues). A worker *process* that dies (killed, out of memory, segfault) gets
its current task retried on a fresh worker up to `retries` times; after that
the task's row is `job.failure_row(payload, error)` (status `sim_error`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Hashable, Iterable, Iterator, Protocol, runtime_checkable

from envs import kernel_threads
from envs.errors import InputError

DEFAULT_RETRIES = 2          # re-runs of a task whose worker died (so 3 attempts in all)

Task = tuple[Hashable, Any]  # (key, payload)


class BackendError(InputError):
    """A backend that cannot start or run (one-line message, CLI exit 2)."""


def one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


@runtime_checkable
class Backend(Protocol):
    """Runs a job's tasks on workers; yields `(key, row)` in completion order.

    `start(job)` starts the workers (each builds the job's policy once) and
    returns the start-up seconds; `map_unordered` starts them if needed. Every
    task yields exactly one `(key, row)` (possibly a failure row after worker
    deaths) unless the run stops with BackendError."""

    name: str
    workers: int
    shared_filesystem: bool   # may payloads name files on the driver's disk?

    def start(self, job: "Job") -> float: ...

    def map_unordered(self, job: "Job", tasks: Iterable[Task]) -> Iterator[tuple[Hashable, Any]]: ...

    def close(self) -> None: ...


# ---------------------------------------------------------------------------
# policies by name, built in the worker
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class PolicySpec:
    """How a worker builds its policy: `make_policy(name, checkpoint, **options)`,
    or `factory` ("package.module:callable", called with checkpoint= and the
    options) for a policy the worker's registry does not know by name: one
    registered at run time in the driver (`PolicySpec.of` fills it in), tests.
    Built-ins, entry points and `pkg.module:factory` names workers find
    themselves."""

    name: str
    checkpoint: str | None = None
    options: dict = field(default_factory=dict)
    factory: str | None = None

    @classmethod
    def of(cls, name: str, checkpoint: str | None = None, options: dict | None = None) -> "PolicySpec":
        """The spec of a policy the driver names (options checked against its declaration here)."""
        from policies.registry import REGISTRY, PolicyError, worker_location
        try:
            entry = REGISTRY.entry(name)
            opts = entry.check_options(dict(options or {}))
            return cls(name, checkpoint, opts, worker_location(name))
        except PolicyError as exc:
            raise BackendError(str(exc)) from None

    def build(self):
        opts = dict(self.options)
        if self.factory:
            from policies.registry import PolicyEntry, _call_factory, import_factory
            entry = PolicyEntry(self.name, self.factory)
            return _call_factory(entry, import_factory(self.factory), self.checkpoint, opts)
        from policies.registry import make_policy
        return make_policy(self.name, checkpoint=self.checkpoint, **opts)

    def check(self) -> None:
        """Cheap driver-side check (a known name, an importable factory) before any worker starts."""
        from policies.registry import REGISTRY, PolicyError, import_factory
        try:
            if self.factory:
                import_factory(self.factory)
            else:
                REGISTRY.entry(self.name).check_options(self.options)
        except PolicyError as exc:
            raise BackendError(str(exc)) from None


def limit_threads() -> None:
    """One compute thread per worker: the backend provides the parallelism."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[var] = "1"
    kernel_threads.set_threads(1)
    try:
        import cv2
        cv2.setNumThreads(1)
    except Exception:  # pragma: no cover
        pass
    try:
        import torch
        torch.set_num_threads(1)
    except Exception:  # pragma: no cover - torch is a dependency, but keep workers alive without it
        pass


# ---------------------------------------------------------------------------
# jobs: what a task's payload means
# ---------------------------------------------------------------------------

class Job:
    """A kind of task. Subclasses: EpisodeJob (sim_eval.run), SampleJob
    (sim_eval.open_loop), DatasetJob; each defined with the run it serves, so
    that backends import no loop."""

    kind = "job"
    prefetch = 0              # tasks queued on a worker beyond the running one
    rows = True               # results are rows (dicts) that record earlier worker deaths
    policy: PolicySpec | None = None

    def setup(self, worker: "Worker") -> None:
        pass

    def run(self, worker: "Worker", payload) -> Any:
        raise NotImplementedError

    def failure_row(self, key, payload, error: str, info: dict) -> dict | None:
        """The row of a task whose workers kept dying; None: the run must stop."""
        return None


@dataclass
class DatasetJob(Job):
    """Dataset export: payload = sample index; result = the sample's
    annotation record and its encoded files ({relative path: PNG bytes}),
    written by the driver (so nodes need no shared disk)."""

    split: str
    seed: int
    camera: Any               # CameraSpec
    mix: dict
    family_mix: dict
    kind = "dataset"
    prefetch = 2
    rows = False

    def run(self, worker: "Worker", index: int) -> dict:
        from envs import samples as _samples
        from sim_eval import dataset as ds
        cv2 = ds._cv2()
        gen = _samples._generator(self.camera, *_samples._key(self.mix, self.family_mix))
        s = gen.sample(self.split, index, self.seed, copy=False)
        files = ds._files(s.id)
        blobs = {files[kind]: ds._encode(cv2, kind, arr)
                 for kind, arr in (("image", s.rgb), ("depth", s.depth), ("road", s.road), ("gt_mask", s.gt_mask))}
        return {"annotation": s.annotation, "files": blobs}


# ---------------------------------------------------------------------------
# the worker
# ---------------------------------------------------------------------------

class Worker:
    """One per process or actor: builds the job's policy once, runs tasks."""

    def __init__(self, job: Job, single_thread: bool = True, policy=None):
        """`policy`: an already built (and health-checked) policy object, in-process only."""
        if single_thread:
            limit_threads()
        self.job = job
        self.cache: dict = {}
        self.pool = None
        self.policy = policy
        if policy is None and job.policy is not None:
            self.policy = job.policy.build()
            getattr(self.policy, "health_check", lambda: None)()
        job.setup(self)
        import socket
        self.info = {"pid": os.getpid(), "host": socket.gethostname()}
        if self.policy is not None:
            self.info.update(policy=self.policy.name,
                             reads_ground_truth=bool(self.policy.requirements.ground_truth),
                             declares_resolution=self.policy.requirements.resolution is not None,
                             describe=_describe(self.policy))   # for the run identity (sim_eval.runid)

    def run(self, payload):
        return self.job.run(self, payload)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=False)


def _describe(policy) -> dict:
    from sim_eval.runid import describe_policy
    return describe_policy(policy)


# ---------------------------------------------------------------------------
# bookkeeping shared by the backends: attempts and retries
# ---------------------------------------------------------------------------

class Attempts:
    """Worker deaths per key; decides retry or failure row."""

    def __init__(self, job: Job, retries: int):
        if retries < 0:
            raise BackendError(f"retries {retries}: must be >= 0")
        self.job, self.retries = job, retries
        self.deaths: dict = {}
        self.info: dict = {}

    def died(self, key, payload, why: str):
        """Record a death while `key` ran: returns None (retry it) or its failure row."""
        n = self.deaths[key] = self.deaths.get(key, 0) + 1
        if n <= self.retries:
            return None
        error = f"worker died {n} times running this task (last: {why})"
        row = self.job.failure_row(key, payload, error, self.info)
        if row is None:
            raise BackendError(f"task {key!r}: {error}")
        row["worker_deaths"] = n
        return row

    def mark(self, key, row):
        """A finished row: note earlier deaths on it (rows are dicts for run/eval)."""
        n = self.deaths.get(key)
        if n and self.job.rows and isinstance(row, dict):
            row["worker_deaths"] = n
        return row


class TaskQueue:
    """Tasks pulled lazily (payloads may be large), retried ones first; the
    first task of each key only (a suite listing an id twice runs it once, as
    in-process)."""

    def __init__(self, tasks: Iterable[Task]):
        from collections import deque
        self._it = iter(tasks)
        self._front: deque = deque()
        self._seen: set = set()

    def pop(self) -> Task | None:
        if self._front:
            return self._front.popleft()
        for key, payload in self._it:
            if key not in self._seen:
                self._seen.add(key)
                return key, payload
        return None

    def push_front(self, tasks: list[Task]) -> None:
        self._front.extendleft(reversed(tasks))
