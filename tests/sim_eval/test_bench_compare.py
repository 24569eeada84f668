"""`python -m sim_eval.bench_compare --policy-view`: both trees run with the same view."""
import pytest

from sim_eval.bench_compare import loop_command

NEW_HELP = "usage: sim-eval bench loop [--policy-view {native,resized}] ..."
OLD_HELP = "usage: sim-eval bench loop [--policy POLICY] ..."


def test_the_view_is_passed_where_the_tree_has_it():
    cmd = loop_command("gennav", "smoke", 3, "resized", NEW_HELP)
    assert cmd[-2:] == ["--policy-view", "resized"] and cmd[cmd.index("--episodes") + 1] == "3"
    assert "--policy-view" not in loop_command("gennav", "smoke", None, "resized", OLD_HELP)   # its only view
    assert "--policy-view" not in loop_command("gennav", "smoke", None, None, NEW_HELP)        # its own default


def test_native_cannot_be_asked_of_a_tree_without_it():
    with pytest.raises(ValueError, match="only the resized view"):
        loop_command("gennav", "smoke", None, "native", OLD_HELP)
