"""Fault injection for backend tests (shipped, like a test env, so that
worker processes and Ray actors can build it by name):

    PolicySpec("oracle", factory="sim_eval.backends.testing:crash_policy",
               options={"crash_on": "smoke-001", "marker_dir": DIR, "times": 1})

wraps a registry policy (`base`, default oracle) and kills its own process
(os._exit, no cleanup: like a segfault or the OOM killer) the first `times`
times it is asked about episode/sample `crash_on`. Attempts are counted with
marker files in `marker_dir`, which survive the dead process.
"""
from __future__ import annotations

import os
from pathlib import Path

from policies.base import Policy


class CrashPolicy(Policy):
    def __init__(self, inner: Policy, crash_on: str, marker_dir: str, times: int = 1):
        self.inner, self.crash_on, self.marker_dir, self.times = inner, crash_on, Path(marker_dir), int(times)
        self.name = inner.name
        self.requirements = inner.requirements

    def reset(self) -> None:
        self.inner.reset()

    def _predict(self, obs):
        sid = obs.sample_id
        if sid == self.crash_on or sid.startswith(self.crash_on + "@"):
            done = len(list(self.marker_dir.glob(f"{self.crash_on}.*")))
            if done < self.times:
                (self.marker_dir / f"{self.crash_on}.{done}").write_text(str(os.getpid()))
                os._exit(17)
        return self.inner.predict(obs)


def crash_policy(checkpoint=None, crash_on: str = "", marker_dir: str = ".", times: int = 1, base: str = "oracle",
                 **options) -> CrashPolicy:
    from policies.registry import make_policy
    return CrashPolicy(make_policy(base, checkpoint=checkpoint, **options), crash_on, marker_dir, times)
