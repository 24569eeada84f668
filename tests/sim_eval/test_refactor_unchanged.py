"""Issue 19: the restructured harness writes what main wrote just before it
(recorded in data/refactor_fixture.json): closed-loop and open-loop rows,
summary.json and run.json, and a small dataset export, timings aside."""
import json

import pytest

from tests.sim_eval import refactor_fixture as fx

RECORDED = json.loads(fx.FIXTURE.read_text())


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    return tmp_path_factory.mktemp("refactor")


@pytest.mark.parametrize("case", ["closed", "open", "export"])
def test_output_as_recorded(case, tmp):
    got = json.loads(json.dumps(getattr(fx, f"{case}_case" if case == "export" else f"{case}_loop_case")(tmp),
                                sort_keys=True))
    want = RECORDED[case]
    assert sorted(got) == sorted(want)
    for part in want:
        assert got[part] == want[part], f"{case}/{part} differs from the recording"
