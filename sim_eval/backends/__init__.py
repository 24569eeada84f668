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
from importlib import import_module

_WHERE = {**dict.fromkeys(("DEFAULT_RETRIES", "Backend", "BackendError", "DatasetJob", "Job", "PolicySpec", "Worker"),
                          "sim_eval.backends.base"),
          **dict.fromkeys(("BACKENDS", "check_backend", "evaluate_parallel", "export_dataset_parallel", "make_backend",
                           "run_parallel"), "sim_eval.backends.parallel"),
          "EpisodeJob": "sim_eval.run", "SampleJob": "sim_eval.open_loop"}    # each job lives with its run
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    """Names are imported when first used: the loops import the backends' base, not the other way round."""
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(_WHERE[name]), name)
