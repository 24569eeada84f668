"""Execution backends: where a run's episodes (or samples) execute.

- ``local`` (default): in-process, or ``workers`` spawned processes
  (``sim_eval.backends.local``);
- ``ray``: Ray actors on a local or multi-node cluster
  (``sim_eval.backends.ray_backend``, extra ``sim-eval[ray]``).

Work is split by key (scenario id / sample id), never by arrival order; the
driver is the single writer of results.jsonl and the summary is computed from
the rows, so rows and summary are the same whatever the backend. See
docs/scale-out.md. Nothing heavy is imported here.
"""
from sim_eval.backends.base import (DEFAULT_RETRIES, Backend, BackendError, DatasetJob, EpisodeJob, Job, PolicySpec,
                                    SampleJob, Worker)
from sim_eval.backends.parallel import (BACKENDS, check_backend, evaluate_parallel, export_dataset_parallel,
                                        make_backend, run_parallel)

__all__ = ["BACKENDS", "DEFAULT_RETRIES", "Backend", "BackendError", "DatasetJob", "EpisodeJob", "Job", "PolicySpec",
           "SampleJob", "Worker", "check_backend", "evaluate_parallel", "export_dataset_parallel", "make_backend",
           "run_parallel"]
