"""sim-eval: simulation-in-the-loop evaluation of language-grounded driving.

The front door (what a user scripts against)::

    import sim_eval
    sim_eval.register_policy("mine", MyPolicy)        # or a plug-in package's entry point
    print(sim_eval.check_policy("mine").format())
    sim_eval.run_suite("smoke", "mine", out="runs/mine")
    sim_eval.evaluate("mine", sim_eval.benchmark_samples("test", n=200), out="runs/mine-open")

Names are loaded on first use, so `import sim_eval` stays cheap.
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "Policy": "policies.base", "Observation": "policies.base", "Prediction": "policies.base",
    "Requirements": "policies.base", "GroundTruth": "policies.base",
    "register_policy": "policies.registry", "make_policy": "policies.registry", "list_policies": "policies.registry",
    "Option": "policies.registry", "PolicyError": "policies.registry",
    "check_policy": "sim_eval.api", "load_suite": "sim_eval.api", "run_suite": "sim_eval.api",
    "evaluate": "sim_eval.api", "benchmark_samples": "sim_eval.api", "serve_policy": "sim_eval.api",
    "LoopConfig": "sim_eval.closed_loop",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'sim_eval' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
