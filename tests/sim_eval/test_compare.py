import json

import pytest

from sim_eval.cli import main
from sim_eval.compare import compare_rows
from sim_eval.errors import UserError


def _row(i, typ, outcome):
    return {"id": f"ep-{i:02d}", "type": typ, "family": "curbside", "status": "ok", "outcome": outcome,
            "frames": [], "policy": "p"}


def _runs():
    """12 target episodes: A reaches 2, B reaches those and 8 more (B wins 8, loses 0);
    6 no-target: A declines 4, B declines 1 of them (B loses 3); one collision in A only."""
    a, b = [], []
    for i in range(12):
        a.append(_row(i, "single-target", "success" if i < 2 else ("collision" if i == 11 else "missed")))
        b.append(_row(i, "single-target", "success" if i < 10 else "missed"))
    for i in range(12, 18):
        a.append(_row(i, "no-target", "declined" if i < 16 else "false_stop"))
        b.append(_row(i, "no-target", "declined" if i < 13 else "false_stop"))
    return a, b


def _write(tmp_path, name, rows):
    d = tmp_path / name
    d.mkdir()
    (d / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return d


def test_compare_two_hand_made_runs_gives_the_known_mcnemar_answer(tmp_path, capsys):
    a, b = _runs()
    ra, rb = _write(tmp_path, "a", a), _write(tmp_path, "b", b)
    assert main(["compare", str(ra), str(rb), "--json", "--html", str(tmp_path / "cmp.html")]) == 0
    out = json.loads(capsys.readouterr().out)
    reach, decline, coll = (out["classes"][k] for k in ("reach", "decline", "collision"))
    assert (reach["n"], reach["wins"], reach["losses"], reach["ties"]) == (12, 8, 0, 4)
    assert reach["p_value"] == pytest.approx(2 / 2 ** 8)                   # exact: 2 * 0.5^8
    assert reach["diff"] == pytest.approx(100 * 8 / 12)
    lo, hi = reach["diff_ci"]
    assert 0 < lo < 100 * 8 / 12 < hi <= 100
    assert (decline["n"], decline["wins"], decline["losses"], decline["ties"]) == (6, 0, 3, 3)
    assert decline["p_value"] == pytest.approx(2 / 2 ** 3)                 # 0.25
    assert decline["diff_ci"][1] <= 0
    assert (coll["wins"], coll["losses"]) == (1, 0) and coll["p_value"] == 1.0
    assert len(out["changed"]) == 8 + 3 + 1 and {"id": "ep-11", "type": "single-target", "outcome_a": "collision",
                                             "outcome_b": "missed"} in out["changed"]
    page = (tmp_path / "cmp.html").read_text()
    assert "report.html#traj-ep-05" in page and page.count("<tr>") == 1 + 3 + 1 + 12


def test_compare_refuses_runs_of_other_episodes_in_one_line(tmp_path, capsys):
    a, b = _runs()
    ra, rb = _write(tmp_path, "a", a), _write(tmp_path, "b", b[:-1])
    assert main(["compare", str(ra), str(rb)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not hold the same episodes" in err[0] and "ep-17" in err[0]
    with pytest.raises(UserError, match="not the same episodes"):
        compare_rows({"x": _row(0, "no-target", "declined")}, {"x": _row(0, "single-target", "success")})
    assert main(["compare", str(ra), str(tmp_path / "nope")]) == 2


def test_compare_prints_a_table_and_the_changed_episodes(tmp_path, capsys):
    a, b = _runs()
    assert main(["compare", str(_write(tmp_path, "a", a)), str(_write(tmp_path, "b", b))]) == 0
    out = capsys.readouterr().out
    assert "paired comparison over 18 episodes" in out and "changed episodes: 12" in out
    reach = next(line for line in out.splitlines() if line.startswith("reach"))
    assert reach.split()[1:5] == ["12", "8", "0", "4"] and reach.split()[-1] == f"{2 / 2 ** 8:.4f}"
    assert "ep-11" in out and "collision -> missed" in out
