"""Fault injection for backend tests (shipped, like a test env, so that
worker processes and Ray actors can build it by name):

    PolicySpec("oracle", factory="sim_eval.backends.testing:crash_policy",
               options={"marker_dir": DIR})
    arm(DIR, "smoke-001", times=1)

wraps a registry policy (`base`, default oracle) and, while episode/sample
"smoke-001" is armed, kills its own process (os._exit: no cleanup, like a
segfault or the OOM killer) when asked about it, `times` times in all. The
count lives in a file of `marker_dir`, which outlives the dead process and is
shared by every worker on this machine. Unarmed, it is the base policy.
"""
from __future__ import annotations

import os
from pathlib import Path

from policies.base import Policy

EXIT_CODE = 17


def arm(marker_dir, key: str, times: int = 1) -> Path:
    path = Path(marker_dir) / f"crash-{key}"
    path.write_text(str(int(times)))
    return path


def crashes(marker_dir, key: str) -> int:
    """How many times workers died on `key` so far."""
    return len(list(Path(marker_dir).glob(f"crashed-{key}.*")))


class CrashPolicy(Policy):
    def __init__(self, inner: Policy, marker_dir: str):
        self.inner, self.marker_dir = inner, Path(marker_dir)
        self.name = inner.name
        self.requirements = inner.requirements

    def reset(self) -> None:
        self.inner.reset()

    def _predict(self, obs):
        key = obs.sample_id.split("@", 1)[0]          # closed loop: "<episode id>@<step>"
        armed = self.marker_dir / f"crash-{key}"
        if armed.exists():
            left = int(armed.read_text() or 0)
            if left > 0:
                armed.write_text(str(left - 1))
                (self.marker_dir / f"crashed-{key}.{crashes(self.marker_dir, key)}").write_text(str(os.getpid()))
                os._exit(EXIT_CODE)
        return self.inner.predict(obs)


def crash_policy(checkpoint=None, marker_dir: str = ".", base: str = "oracle", **options) -> CrashPolicy:
    from policies.registry import make_policy
    return CrashPolicy(make_policy(base, checkpoint=checkpoint, **options), marker_dir)
