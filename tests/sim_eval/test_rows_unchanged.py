"""Issue 21: the faster loop gives the rows recorded before it (trajectories,
outcomes, frame scores; timing fields aside) on smoke at 320x180 and the
first core episodes, for the oracle and gennav, with the policy view `resized`
(the recording's) and gennav's with `native` (recorded before session 12's
speed-ups, at 05adac6)."""
import json

import pytest

from tests.sim_eval.rows_fixture import CASES, FIXTURE, NATIVE_CASES, NATIVE_FIXTURE, case_key, case_rows

RECORDED = json.loads(FIXTURE.read_text())
RECORDED_NATIVE = json.loads(NATIVE_FIXTURE.read_text())
# gennav: the first smoke episodes and the first core one (the recording has more; kept fast)
SELECT = {("oracle", "smoke"): None, ("oracle", "core"): None, ("gennav", "smoke"): 3, ("gennav", "core"): 1}


@pytest.mark.parametrize("policy", ["oracle", "gennav"])
@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_rows_as_recorded(policy, case):
    suite, episodes, camera = case
    want = RECORDED[case_key(policy, *case)]
    n = SELECT[(policy, suite)]
    n = len(want) if n is None else n
    got = case_rows(policy, suite, n, camera)
    assert len(got) == n
    for g, w in zip(got, want[:n]):
        assert set(w) <= set(g), g["id"]
        assert _as_recorded(g, w) == w, g["id"]


@pytest.mark.parametrize("case", NATIVE_CASES, ids=[c[0] for c in NATIVE_CASES])
def test_gennav_rows_with_the_native_view_as_recorded(case):
    want = RECORDED_NATIVE[case_key("gennav", *case)]
    got = case_rows("gennav", *case, native=True)
    assert len(got) == len(want) == case[1]
    for g, w in zip(got, want):
        assert _as_recorded(g, w) == w, g["id"]


def test_the_two_views_give_gennav_other_pixels():
    """The native recording is not the resized one (the view really changed)."""
    case = NATIVE_CASES[0]
    resized = RECORDED[case_key("gennav", *CASES[0])][:case[1]]
    native = RECORDED_NATIVE[case_key("gennav", *case)]
    assert [r["frames"] for r in resized] != [r["frames"] for r in native]


def _as_recorded(got: dict, want: dict) -> dict:
    """`got` cut to the fields the recording has: fields added to rows since
    (temporal metrics, solvability, stress, the controller's phase) are not
    what this test guards; every recorded field must be unchanged."""
    out = {k: got[k] for k in want}
    if "frames" in want:
        keys = set().union(*(f.keys() for f in want["frames"])) if want["frames"] else set()
        out["frames"] = [{k: v for k, v in f.items() if k in keys} for f in got["frames"]]
    return out
