"""Row-split work of the renderer's nogil kernels across this process's cores.

The raster and the area resize run once per frame while nothing else in a
single-process closed loop computes (the policy waits for the frame), so
their rows are split over `threads()` threads: the frame is cut into
interleaved pieces (piece c of k takes every k-th band of rows) that the
threads take in turn. Every output pixel is computed exactly as in one thread, so frames are
identical whatever the count. Worker processes (`--workers`, Ray) set one
thread (their parallelism is the processes). The pool is made per process,
on first use, so a forked child never waits on its parent's threads.
`SIM_EVAL_RENDER_THREADS` sets the default (at most the machine's cores).
"""
from __future__ import annotations

import itertools
import os
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import Callable

MAX_THREADS = 8
CHUNKS_PER_THREAD = 4


def _default() -> int:
    cores = os.cpu_count() or 1
    env = os.environ.get("SIM_EVAL_RENDER_THREADS", "").strip()
    n = int(env) if env.isdigit() and int(env) > 0 else cores
    return max(1, min(n, cores, MAX_THREADS))


_threads = _default()
_pool: ThreadPoolExecutor | None = None
_pool_pid: int | None = None
_pool_size = 0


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


@contextmanager
def limited(n: int):
    """`set_threads(n)` for the body, the previous count after it (benchmarks
    that measure one core's cost)."""
    before = _threads
    set_threads(n)
    try:
        yield
    finally:
        set_threads(before)


def _get_pool(n: int) -> ThreadPoolExecutor:
    global _pool, _pool_pid, _pool_size
    if _pool is None or _pool_pid != os.getpid() or _pool_size < n - 1:
        _pool = ThreadPoolExecutor(max_workers=n - 1, thread_name_prefix="sim-eval-render")
        _pool_pid, _pool_size = os.getpid(), n - 1
    return _pool


def chunks(n_threads: int | None = None) -> int:
    """How many pieces `split` cuts a frame's work into for `n_threads`."""
    n = _threads if n_threads is None else int(n_threads)
    return 1 if n == 1 else CHUNKS_PER_THREAD * n


def split(work: Callable[[int, int], object], n_chunks: int | None = None) -> None:
    """Run `work(c, n_chunks)` for every chunk c in 0..n_chunks-1 (default
    `chunks()`). The caller's thread and the pool's take the next chunk as
    they get free, so a thread that the OS holds back (another process on its
    core) delays the frame by about one chunk, not half of it. Re-raises the
    first failure. `work` must release the GIL (a nogil kernel) to gain."""
    k = chunks() if n_chunks is None else int(n_chunks)
    n = min(_threads, k)
    if n <= 1:
        for c in range(k):
            work(c, k)
        return
    todo = itertools.count()              # next() on a count is atomic under the GIL

    def take() -> None:
        while (c := next(todo)) < k:
            work(c, k)
    pool = _get_pool(n)
    futures = [pool.submit(take) for _ in range(n - 1)]
    try:
        take()
    finally:
        for f in futures:
            f.result()
