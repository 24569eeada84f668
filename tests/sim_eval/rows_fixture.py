"""Closed-loop rows without their timing fields: what must not change when the
loop gets faster (issue 21). The recording (tests/sim_eval/data/rows_fixture.json)
is of the policy view `resized`, the default when it was made; gennav's rows
with the `native` view (the default since) are recorded beside it
(rows_fixture_native.json). `python -m tests.sim_eval.rows_fixture [native]`
records one of them from the code as it is."""
from __future__ import annotations

import json
from pathlib import Path

from policies.registry import make_policy
from sim_eval.closed_loop import LoopConfig, run_episode
from sim_eval.run import load_episodes
from sim_eval.runlog import _clean
from sim_eval.suites import suite_path

FIXTURE = Path(__file__).parent / "data" / "rows_fixture.json"
NATIVE_FIXTURE = Path(__file__).parent / "data" / "rows_fixture_native.json"
TIMING_KEYS = {"wall_s", "sim_ms", "render_ms", "policy_ms", "control_ms", "scoring_ms", "io_ms"}
FRAME_TIMING_KEYS = {"ms", "server_ms"}
# (suite, first episodes, camera override or None)
CASES = (("smoke", None, (320, 180)), ("core", 3, None))
POLICIES = ("oracle", "gennav")
NATIVE_CASES = (("smoke", 3, (320, 180)), ("core", 1, None))    # gennav only: the oracle reads ground truth


def strip_timing(row: dict) -> dict:
    out = {k: v for k, v in row.items() if k not in TIMING_KEYS}
    out["frames"] = [{k: v for k, v in f.items() if k not in FRAME_TIMING_KEYS} for f in row.get("frames", [])]
    return json.loads(json.dumps(_clean(out), sort_keys=True))


def case_rows(policy_name: str, suite: str, episodes: int | None, camera, native: bool = False) -> list[dict]:
    policy = make_policy(policy_name)
    size = {} if camera is None else {"camera_width": camera[0], "camera_height": camera[1]}
    cfg = LoopConfig(render_at_policy_resolution=native, **size)
    return [strip_timing(run_episode(s, policy, cfg)) for s in load_episodes(suite_path(suite), episodes)]


def case_key(policy_name: str, suite: str, episodes, camera) -> str:
    return f"{policy_name}/{suite}/{episodes or 'all'}/{'x'.join(map(str, camera)) if camera else 'native'}"


def record(native: bool = False) -> dict:
    if native:
        return {case_key("gennav", *c): case_rows("gennav", *c, native=True) for c in NATIVE_CASES}
    return {case_key(p, *c): case_rows(p, *c) for p in POLICIES for c in CASES}


if __name__ == "__main__":
    import sys
    native = sys.argv[1:] == ["native"]
    data, path = record(native), NATIVE_FIXTURE if native else FIXTURE
    path.write_text(json.dumps(data, sort_keys=True) + "\n")
    print(path, {k: len(v) for k, v in data.items()}, path.stat().st_size)
