"""Row-split work of the renderer's nogil kernels across this process's cores.

The raster and the area resize run once per frame while nothing else in a
single-process closed loop computes (the policy waits for the frame), so
their rows are split over `threads()` threads: thread t of n takes every n-th
band. Every output pixel is computed exactly as in one thread, so frames are
identical whatever the count. Worker processes (`--workers`, Ray) set one
thread (their parallelism is the processes). The pool is made per process,
on first use, so a forked child never waits on its parent's threads.
`SIM_EVAL_RENDER_THREADS` sets the default (at most the machine's cores).
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

MAX_THREADS = 8


def _default() -> int:
    cores = os.cpu_count() or 1
    env = os.environ.get("SIM_EVAL_RENDER_THREADS", "").strip()
    n = int(env) if env.isdigit() and int(env) > 0 else cores
    return max(1, min(n, cores, MAX_THREADS))


_threads = _default()
_pool: ThreadPoolExecutor | None = None
_pool_pid: int | None = None


def threads() -> int:
    """How many threads a frame's kernels are split over in this process."""
    return _threads


def set_threads(n: int) -> None:
    """Split a frame's kernels over `n` threads (1: the caller's thread only)."""
    global _threads
    n = int(n)
    if not 1 <= n <= MAX_THREADS:
        raise ValueError(f"render threads {n}: allowed 1-{MAX_THREADS}")
    _threads = n


def _get_pool(n: int) -> ThreadPoolExecutor:
    global _pool, _pool_pid
    if _pool is None or _pool_pid != os.getpid() or _pool._max_workers < n - 1:
        _pool = ThreadPoolExecutor(max_workers=n - 1, thread_name_prefix="sim-eval-render")
        _pool_pid = os.getpid()
    return _pool


def split(work: Callable[[int, int], object], n: int | None = None) -> None:
    """Run `work(t, n)` for t in 0..n-1 (n: `threads()` unless given), t = 0 in
    the caller's thread; re-raises the first failure. `work` must release the
    GIL (a nogil kernel) to gain."""
    n = _threads if n is None else int(n)
    if n == 1:
        work(0, 1)
        return
    pool = _get_pool(n)
    futures = [pool.submit(work, t, n) for t in range(1, n)]
    try:
        work(0, n)
    finally:
        for f in futures:
            f.result()
