"""The front door's functions: what a user scripts against (re-exported by
`import sim_eval`). Policies may be given as objects or by name (a registry
name or `pkg.module:factory`); suites by name or file; runs write the same
directory (rows, summary.json, run.json) as the CLI."""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterator, Sequence

from envs.errors import InputError
from envs.scenario_file import load_episodes
from envs.spec import ScenarioSpec
from policies.base import Policy
from policies.registry import make_policy
from sim_eval import open_loop
from sim_eval import run as closed_loop_run
from sim_eval.closed_loop import LoopConfig
from sim_eval.open_loop import EvalSample
from sim_eval.stress.conditions import parse_stress


def _policy(policy: Policy | str, checkpoint: str | None = None, options: dict | None = None) -> Policy:
    if isinstance(policy, Policy):
        if checkpoint is not None or options:
            raise InputError("give checkpoint/options with a policy name, not with a policy object")
        return policy
    p = make_policy(policy, checkpoint=checkpoint, **(options or {}))
    getattr(p, "health_check", lambda: None)()
    return p


def load_suite(suite: str | Path, episodes: int | None = None) -> list[ScenarioSpec]:
    """The episodes of a shipped suite (`smoke`, `core`, ...) or a scenario file; a bad file is rejected whole."""
    from sim_eval.suites import suite_path
    return load_episodes(suite_path(str(suite)), episodes)


def run_suite(suite: str | Path | Sequence[ScenarioSpec], policy: Policy | str, out: str | Path, *,
              episodes: int | None = None, checkpoint: str | None = None, options: dict | None = None,
              resume: bool = False, loop: LoopConfig | None = None, quiet: bool = True) -> dict:
    """Closed loop: run `policy` on `suite` into `out`; returns the summary (as `sim-eval run`)."""
    if isinstance(suite, (str, Path)):
        specs, label = load_suite(suite, episodes), str(suite)
    else:
        specs, label = list(suite)[:episodes] if episodes else list(suite), None
    return closed_loop_run.run_suite(specs, _policy(policy, checkpoint, options), out, resume=resume,
                                     cfg=loop or LoopConfig(), quiet=quiet, suite=label)


@dataclass(frozen=True)
class BenchmarkSamples:
    """Open-loop benchmark samples: a sized iterable of EvalSample, from a split
    generated in memory (`split`, `n`, `seed`, `resolution`) or an exported
    dataset directory (`data`). Iterating generates (or reads) them afresh."""

    split: str | None = None
    n: int | None = None
    seed: int = 0
    resolution: str | None = None
    data: str | None = None
    stress: tuple = ()      # conditions the samples are generated under (camera_mount renders them afresh)

    def __post_init__(self):
        if (self.split is None) == (self.data is None):
            raise InputError("benchmark_samples: give exactly one of split= or data=")
        if self.seed < 0:
            raise InputError(f"benchmark_samples: seed {self.seed} must be >= 0")
        if self.n is not None and self.n <= 0:
            raise InputError(f"benchmark_samples: n {self.n} must be positive")

    def _open(self):
        from sim_eval.eval_data import eval_samples
        return eval_samples(data=self.data, split=self.split, n=self.n, seed=self.seed, resolution=self.resolution,
                            stress=self.stress)

    def __iter__(self) -> Iterator[EvalSample]:
        return iter(self._open()[0])

    def __len__(self) -> int:
        if self.data is not None:
            return self._open()[1]
        from sim_eval.dataset import DEFAULT_SIZES
        return self.n if self.n is not None else DEFAULT_SIZES[self.split]

    @property
    def camera_mount(self) -> int | None:
        """The camera_mount severity the samples are rendered under, or None (as eval_data.SampleStream)."""
        st = parse_stress(list(self.stress))
        return st.severity("camera_mount") if st.has("camera_mount") else None

    @property
    def source(self) -> dict:
        if self.data is not None:
            return {"data": self.data}
        return {"split": self.split, "n": self.n, "seed": self.seed, "resolution": self.resolution}


def benchmark_samples(split: str | None = None, n: int | None = None, seed: int = 0, resolution: str | None = None,
                      data: str | None = None) -> BenchmarkSamples:
    """Benchmark samples to `evaluate` on: `benchmark_samples("test", n=200)` or `benchmark_samples(data=DIR)`."""
    return BenchmarkSamples(split, n, seed, resolution, data)


def evaluate(policy: Policy | str, samples: BenchmarkSamples | Sequence[EvalSample], out: str | Path, *,
             checkpoint: str | None = None, options: dict | None = None, resume: bool = False,
             quiet: bool = True, stress: Sequence[str] = ()) -> dict:
    """Open loop: score `policy` on `samples` into `out`; returns the summary (as `sim-eval eval`).
    `stress`: conditions as `--stress` takes them (e.g. ["fog:3", "camera_mount:5"])."""
    labels = parse_stress(list(stress)).labels if stress else ()
    pol = _policy(policy, checkpoint, options)
    if isinstance(samples, BenchmarkSamples):
        samples = replace(samples, stress=labels)    # camera_mount: the samples are rendered through drawn cameras
    source = samples.source if isinstance(samples, BenchmarkSamples) else None
    return open_loop.evaluate(pol, samples, out, resume=resume, total=len(samples), quiet=quiet, source=source,
                              stress=labels)


def serve_policy(policy: Policy | str, host: str = "127.0.0.1", port: int = 8765, *, checkpoint: str | None = None,
                 options: dict | None = None, max_batch: int = 8, max_wait_ms: float = 2.0, background: bool = False):
    """Serve `policy` over WebSocket (remote protocol 1); blocks unless `background` (then returns the server)."""
    from policies.remote.server import serve_policy as _serve
    return _serve(_policy(policy, checkpoint, options), host, port, max_batch, max_wait_ms, background)


def check_policy(policy: Policy | str, checkpoint: str | None = None, *, options: dict | None = None, seed: int = 0):
    """Check `policy` against the contract on real frames; returns a CheckReport (`.ok`, `.problems`, `.format()`)."""
    from sim_eval.policy_check import check_policy as _check
    return _check(policy, checkpoint, options=options, seed=seed)
