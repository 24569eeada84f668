"""The closed-loop part of `sim-eval bench remote`: episodes interleaved per episode."""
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
    wall, ratios, same = _interleaved_walls(specs, policies, LoopConfig())
    assert log == list("ABBABAAB")
    assert len(ratios) == 2 and all(r > 0 for r in ratios)
    assert wall["inprocess"] > 0 and wall["remote"] > 0
    assert same                      # the oracle ends every run of an episode the same way
