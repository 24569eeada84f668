"""Runs on a backend: `run_parallel` (closed-loop suites), `evaluate_parallel`
(open-loop samples), `export_dataset_parallel` (GRiN-Sim export).

Runs go through the one row loop (sim_eval.rundir.RunDir.run): the driver
is the only writer, rows are appended to results.jsonl as they come
(flushed and fsynced), each key once; keys already in the file are not even
dispatched (`resume`), so a driver that was killed resumes where its file
stops. The summary is computed from the rows put back in task order, so it
is the same whatever the backend, the number of workers and the order of
completion (timing fields aside).
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Iterable

from envs.errors import InputError
from sim_eval.backends.base import DEFAULT_RETRIES, Backend, BackendError, DatasetJob, PolicySpec

BACKENDS = ("local", "ray")


# ---------------------------------------------------------------------------
# choosing a backend
# ---------------------------------------------------------------------------

WORKERS_PER_CORE = 4         # --workers cap: each worker holds 150-700 MB (a policy, a renderer, a simulator)


def max_workers() -> int:
    """The largest --workers allowed without --workers-unsafe: 4x this machine's cores."""
    return WORKERS_PER_CORE * (os.cpu_count() or 1)


def check_backend(backend: str = "local", workers: int | None = None, address: str | None = None,
                  unsafe_workers: bool = False) -> None:
    """Cheap checks before any work: a known backend, a positive worker count
    (at most `max_workers()` unless `unsafe_workers`), Ray importable and its
    address reachable (one-line BackendError)."""
    if backend not in BACKENDS:
        raise BackendError(f"--backend {backend!r}: allowed: {', '.join(BACKENDS)}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise BackendError(f"--workers {workers}: must be a positive integer")
    if workers is not None and workers > max_workers() and not unsafe_workers:
        raise BackendError(f"--workers {workers}: allowed: 1 to {max_workers()} ({WORKERS_PER_CORE}x the "
                           f"{os.cpu_count() or 1} cores; each worker holds 150-700 MB); --workers-unsafe lifts this")
    if backend == "ray":
        from sim_eval.backends.ray_backend import check_address, import_ray
        import_ray()
        check_address(address)
    elif address:
        raise BackendError("--ray-address needs --backend ray")


def make_backend(backend: str = "local", workers: int | None = None, address: str | None = None,
                 retries: int = DEFAULT_RETRIES) -> Backend:
    """local (workers 1: in-process; N: N spawned processes) or ray."""
    check_backend(backend, workers, address)
    if backend == "ray":
        from sim_eval.backends.ray_backend import RayBackend
        return RayBackend(workers, address, retries)
    from sim_eval.backends.local import InProcessBackend, ProcessBackend
    return InProcessBackend() if (workers or 1) == 1 else ProcessBackend(workers, retries)


def is_in_process(backend, workers) -> bool:
    return isinstance(backend, str) and backend == "local" and (workers or 1) == 1


def policy_spec(policy: PolicySpec | str, checkpoint: str | None = None, options: dict | None = None) -> PolicySpec:
    if isinstance(policy, PolicySpec):
        return policy
    return PolicySpec.of(str(policy), checkpoint, dict(options or {}))


class _Use:
    """A backend given by name is made and closed here; an instance is the caller's."""

    def __init__(self, backend, workers, address, retries):
        self.owned = isinstance(backend, str)
        self.backend = make_backend(backend, workers, address, retries) if self.owned else backend

    def __enter__(self):
        return self.backend

    def __exit__(self, *exc):
        if self.owned:
            self.backend.close()


# ---------------------------------------------------------------------------
# closed loop
# ---------------------------------------------------------------------------

def run_parallel(specs: list, policy: PolicySpec | str, out_dir, backend: str | Backend = "local",
                 workers: int | None = None, resume: bool = False, cfg=None, quiet: bool = False,
                 address: str | None = None, retries: int = DEFAULT_RETRIES, checkpoint: str | None = None,
                 options: dict | None = None, suite=None) -> dict:
    """`run_suite` on a backend: same rows (timing aside), summary and run.json.

    `policy` is a registry name (with `checkpoint`, `options`) or a PolicySpec;
    each worker builds it once. `backend` "local" with one worker is the
    in-process `run_suite` itself."""
    from sim_eval.closed_loop import LoopConfig
    from sim_eval.run import EpisodeJob, run_episodes, run_suite
    from sim_eval.runid import precheck_out
    cfg = cfg or LoopConfig()
    spec = policy_spec(policy, checkpoint, options)
    spec.check()
    if is_in_process(backend, workers):
        return run_suite(specs, spec.build(), out_dir, resume=resume, cfg=cfg, quiet=quiet, suite=suite)
    if isinstance(backend, str):
        check_backend(backend, workers, address)
    precheck_out(out_dir, resume)
    with _Use(backend, workers, address, retries) as be:
        return run_episodes(be, EpisodeJob(spec, cfg), specs, out_dir, resume, quiet=quiet, suite=suite,
                            checkpoint=spec.checkpoint)


# ---------------------------------------------------------------------------
# open loop
# ---------------------------------------------------------------------------

def sample_tasks(data: str | None = None, split: str | None = None, n: int | None = None, seed: int = 0,
                 resolution: str | None = None, ship: bool = False) -> tuple[list, Iterable, int]:
    """(keys, lazy tasks, count) for a dataset directory or a generated split.
    Generated samples are made by the workers from (split, index, seed);
    directory samples are read by the workers, or by the driver and shipped
    (`ship`: workers that may not see this disk)."""
    if (data is None) == (split is None):
        raise InputError("give exactly one of --data DIR or --split S (with --n N --seed K)")
    if data is not None:
        from sim_eval.dataset import load_dataset
        from sim_eval.eval_data import item_to_sample
        ds = load_dataset(data)
        count = len(ds) if n is None else min(n, len(ds))
        keys = [ds.record(i)["sample_id"] for i in range(count)]
        root = str(Path(data).absolute())
        if ship:
            return keys, ((keys[i], ("sample", item_to_sample(ds[i]))) for i in range(count)), count
        return keys, ((keys[i], ("data", root, i)) for i in range(count)), count
    from sim_eval.dataset import InMemorySplit
    from sim_eval.eval_data import split_row_id
    probe = InMemorySplit(split, n=n, seed=seed, resolution=resolution)   # validates split, n, resolution
    count = len(probe)
    keys = [split_row_id(f"{split}-{i:06d}", seed) for i in range(count)]   # envs.samples' ids, with the seed
    return keys, ((keys[i], ("split", split, count, int(seed), resolution, i)) for i in range(count)), count


def evaluate_parallel(policy: PolicySpec | str, out_dir, data: str | None = None, split: str | None = None,
                      n: int | None = None, seed: int = 0, resolution: str | None = None,
                      backend: str | Backend = "local", workers: int | None = None, resume: bool = False,
                      quiet: bool = False, address: str | None = None, retries: int = DEFAULT_RETRIES,
                      checkpoint: str | None = None, options: dict | None = None, stress=()) -> dict:
    """`evaluate` on a backend: same rows (timing aside), summary and run.json."""
    from sim_eval.stress.apply import check_open_loop
    from sim_eval.stress.conditions import parse_stress
    st = parse_stress(list(stress))
    check_open_loop(st, data)
    stress = st.labels
    from sim_eval.open_loop import SampleJob, evaluate, evaluate_samples
    from sim_eval.runid import check_seed, precheck_out
    check_seed(seed)
    spec = policy_spec(policy, checkpoint, options)
    spec.check()
    source = {"data": data} if data is not None else {"split": split, "n": n, "seed": seed, "resolution": resolution}
    if is_in_process(backend, workers):
        from sim_eval.eval_data import eval_samples
        pol = spec.build()
        samples, total = eval_samples(data=data, split=split, n=n, seed=seed, resolution=resolution, stress=stress)
        return evaluate(pol, samples, out_dir, resume=resume, total=total, quiet=quiet, source=source, stress=stress)
    if isinstance(backend, str):
        check_backend(backend, workers, address)
    precheck_out(out_dir, resume)
    with _Use(backend, workers, address, retries) as be:
        keys, tasks, count = sample_tasks(data, split, n, seed, resolution, ship=not be.shared_filesystem)
        if "shuffled_image" in stress and not be.shared_filesystem and data is not None:
            raise BackendError("--stress shuffled_image: needs workers that read --data from a shared disk")
        return evaluate_samples(be, SampleJob(spec, stress, count), tasks, out_dir, resume, source, count, quiet,
                                checkpoint=spec.checkpoint)


# ---------------------------------------------------------------------------
# dataset export
# ---------------------------------------------------------------------------

def export_dataset_parallel(out, split: str, n: int | None = None, seed: int = 0, resolution=None, mix=None,
                            backend: str | Backend = "local", workers: int | None = None, overwrite: bool = False,
                            quiet: bool = True, address: str | None = None, retries: int = DEFAULT_RETRIES) -> dict:
    """`sim_eval.dataset.export_dataset` on a backend. Local is that function
    (its own process pool); Ray workers generate and encode the samples and
    send the PNG bytes back: the driver writes every file (no shared disk
    needed) and annotations.json is byte-identical to a local export."""
    import shutil

    from sim_eval import dataset as ds
    if isinstance(backend, str) and backend == "local":
        check_backend(backend, workers, address)
        return ds.export_dataset(out, split, n, seed=seed, resolution=resolution, mix=mix, workers=workers or 1,
                                 overwrite=overwrite, quiet=quiet)
    if isinstance(backend, str):
        check_backend(backend, workers, address)
    split = ds._check_split(split)
    n = ds._check_n(ds.DEFAULT_SIZES[split] if n is None else n)
    camera = ds._camera(resolution)
    mix = ds.parse_mix(mix)
    family_mix = dict(ds.FAMILY_MIX)
    out = ds._prepare_out(out, overwrite)
    job = DatasetJob(split, int(seed), camera, mix, family_mix)
    t0 = time.perf_counter()
    with _Use(backend, workers, address, retries) as be:
        be.start(job)
        tmp = ds._make_tmp(out)
        try:
            records: dict[int, dict] = {}
            from tqdm import tqdm
            bar = tqdm(total=n, disable=quiet, desc=f"dataset {split} [{be.name} x{be.workers}]", unit="sample",
                       dynamic_ncols=True)
            for index, res in be.map_unordered(job, ((i, i) for i in range(n))):
                if index in records:
                    continue
                for rel, blob in res["files"].items():
                    (tmp / rel).write_bytes(blob)
                records[index] = res["annotation"]
                bar.update(1)
            bar.close()
            recs = [records[i] for i in range(n)]
            check = ds._publish(tmp, out, recs, ds._export_info(split, n, seed, 0, camera, mix, family_mix))
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return ds._export_summary(out, split, n, seed, camera, recs, t0, check)
