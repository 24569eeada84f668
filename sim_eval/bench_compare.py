"""`python -m sim_eval.bench_compare [COMMIT]`: closed-loop episodes/min of
this tree beside another commit's, in one run, alternating (reference, this,
reference, this) so both see the same machine load; the ratio is of the
second round (the first pays the JIT compilation of each tree).

COMMIT defaults to the code before the closed loop's speed-ups: the parent of
the `World.advance` commit. It is checked out with `git worktree add` into a
temporary directory, removed afterwards."""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout.strip()


def default_reference() -> str:
    """The parent of the commit that introduced World.advance."""
    return _git("rev-parse", _git("log", "--grep", "World.advance", "-1", "--format=%H") + "^")


def _episodes_per_min(out: dict, policy: str) -> float:
    """Both output formats: one policy (old) or `policies` (this tree)."""
    if "policies" in out:
        return float(out["policies"][policy]["episodes_per_min"])
    return float(out["episodes_per_min"])


def _harness_share(out: dict, policy: str) -> float | None:
    """Everything but the policy, % of the episodes' time (None from trees before the phase timing)."""
    return (out.get("policies", {}).get(policy) or {}).get("harness_share_percent")


def loop_command(policy: str, suite: str, episodes: int | None, view: str | None, tree_help: str) -> list[str]:
    """The `bench loop` command for a tree whose `bench loop --help` is `tree_help`. `view`
    (native/resized) is passed where the tree has `--policy-view`; a tree from before the option
    has only the resized view, so `native` cannot be asked of it (ValueError)."""
    cmd = [sys.executable, "-m", "sim_eval.cli", "bench", "loop", "--json", "--policy", policy, "--suite", suite]
    if episodes:
        cmd += ["--episodes", str(episodes)]
    if view is not None:
        if "--policy-view" in tree_help:
            cmd += ["--policy-view", view]
        elif view != "resized":
            raise ValueError(f"--policy-view {view}: this tree has only the resized view; allowed: resized")
    return cmd


def _env(tree: Path) -> dict:
    return {**os.environ, "PYTHONPATH": str(tree), "HF_HUB_OFFLINE": "1"}


def tree_command(tree: Path, policy: str, suite: str, episodes: int | None, view: str | None) -> list[str]:
    """`loop_command` for `tree`, asking its own `bench loop --help` only when a view is given."""
    tree_help = "" if view is None else subprocess.run(
        [sys.executable, "-m", "sim_eval.cli", "bench", "loop", "--help"], cwd=tree, env=_env(tree),
        capture_output=True, text=True).stdout
    return loop_command(policy, suite, episodes, view, tree_help)


def bench_tree(tree: Path, cmd: list[str], policy: str) -> tuple[float, float | None]:
    """(episodes/min, harness share %) of the `bench loop` command `cmd` run in `tree`."""
    res = subprocess.run(cmd, cwd=tree, env=_env(tree), check=True, capture_output=True, text=True)
    out = json.loads(res.stdout.strip().splitlines()[-1])
    return _episodes_per_min(out, policy), _harness_share(out, policy)


def compare(commit: str | None = None, policy: str = "oracle", suite: str = "smoke",
            episodes: int | None = None, rounds: int = 2, this: str | None = None, view: str | None = None) -> dict:
    """`this`: a commit to measure instead of the working tree (checked out
    too, so the tree can be edited while the benchmark runs). `view`: the
    policy view both trees run with (None: each tree's own default, which
    differs across the 2026-12-18 change to native)."""
    ref = commit or default_reference()
    with tempfile.TemporaryDirectory(prefix="sim-eval-ref-") as d:
        tree = Path(d) / "ref"
        trees = [tree]
        _git("worktree", "add", "--detach", str(tree), ref)
        try:
            mine = ROOT
            if this is not None:
                mine = Path(d) / "this"
                _git("worktree", "add", "--detach", str(mine), this)
                trees.append(mine)
            ref_cmd, this_cmd = (tree_command(t, policy, suite, episodes, view) for t in (tree, mine))
            runs, shares = [], []
            for _ in range(rounds):
                (ref_epm, ref_share), (this_epm, this_share) = (bench_tree(tree, ref_cmd, policy),
                                                                bench_tree(mine, this_cmd, policy))
                runs.append({"reference": ref_epm, "this": this_epm})
                shares.append({"reference": ref_share, "this": this_share})
        finally:
            for t in trees:
                _git("worktree", "remove", "--force", str(t))
    last = runs[-1]
    return {"reference_commit": ref, "this_commit": _git("rev-parse", this or "HEAD"), "policy": policy,
            "suite": suite, "policy_view": view or "each tree's default", "episodes_per_min": runs, "harness_share_percent": shares,
            "ratio": round(last["this"] / last["reference"], 2),
            "load_avg_1min": round(os.getloadavg()[0], 2)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("commit", nargs="?", default=None)
    ap.add_argument("--policy", default="oracle")
    ap.add_argument("--suite", default="smoke")
    ap.add_argument("--episodes", type=int, default=None)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--this", default=None, help="a commit to measure instead of the working tree")
    ap.add_argument("--policy-view", choices=("native", "resized"), default=None,
                    help="the policy view both trees run with (default: each tree's own)")
    a = ap.parse_args(argv)
    try:
        out = compare(a.commit, a.policy, a.suite, a.episodes, a.rounds, a.this, a.policy_view)
    except ValueError as exc:
        print(f"bench_compare: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
