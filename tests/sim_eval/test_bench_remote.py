"""The closed-loop part of `sim-eval bench remote`: episodes interleaved per episode."""
import pytest

from policies.registry import make_policy
from sim_eval.bench_remote import _interleaved_walls
from sim_eval.closed_loop import LoopConfig
from sim_eval.run import load_episodes
from sim_eval.suites import suite_path


class _Spy:
    """Wraps a policy and logs which of the two ran, per episode (reset is called once each)."""

    def __init__(self, inner, tag, log):
        self.inner, self.tag, self.log = inner, tag, log

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self):
        self.log.append(self.tag)
        self.inner.reset()


def test_each_episode_runs_abba_and_the_next_baab():
    specs = load_episodes(suite_path("smoke"), 2)
    log: list[str] = []
    policies = {"inprocess": _Spy(make_policy("oracle"), "A", log), "remote": _Spy(make_policy("oracle"), "B", log)}
    wall, pairs, same = _interleaved_walls(specs, policies, LoopConfig())
    assert log == list("ABBABAAB")
    assert len(pairs) == 2 and all(a > 0 and b > 0 for a, b in pairs)
    assert wall["inprocess"] == pytest.approx(sum(a for a, _ in pairs))
    assert wall["remote"] == pytest.approx(sum(b for _, b in pairs))
    assert same                      # the oracle ends every run of an episode the same way


def test_the_ratio_interval_resamples_episodes():
    """The benchmark's interval of remote/in-process: a percentile bootstrap over episodes, around the pooled
    ratio, wider when the episodes disagree."""
    from sim_eval.metrics.summary_intervals import bootstrap_ratio
    same = bootstrap_ratio([1.0] * 10, [1.1] * 10)
    assert same == [pytest.approx(100 / 1.1, abs=0.01)] * 2
    lo, hi = bootstrap_ratio([1.0, 1.0, 1.0, 1.0], [0.8, 1.0, 1.2, 1.4])
    assert lo < 100 * 4 / 4.4 < hi and hi - lo > 5
