"""Closed-loop rows without their timing fields: what must not change when the
loop gets faster (issue 21). `python -m tests.sim_eval.rows_fixture` records
tests/sim_eval/data/rows_fixture.json from the code as it is."""
from __future__ import annotations

import json
from pathlib import Path

from policies.registry import make_policy
from sim_eval.closed_loop import LoopConfig, run_episode
from sim_eval.run import load_episodes
from sim_eval.runlog import _clean
from sim_eval.suites import suite_path

FIXTURE = Path(__file__).parent / "data" / "rows_fixture.json"
TIMING_KEYS = {"wall_s", "sim_ms", "render_ms", "policy_ms", "control_ms", "scoring_ms", "io_ms"}
FRAME_TIMING_KEYS = {"ms", "server_ms"}
# (suite, first episodes, camera override or None)
CASES = (("smoke", None, (320, 180)), ("core", 3, None))
POLICIES = ("oracle", "gennav")


def strip_timing(row: dict) -> dict:
    out = {k: v for k, v in row.items() if k not in TIMING_KEYS}
    out["frames"] = [{k: v for k, v in f.items() if k not in FRAME_TIMING_KEYS} for f in row.get("frames", [])]
    return json.loads(json.dumps(_clean(out), sort_keys=True))


def case_rows(policy_name: str, suite: str, episodes: int | None, camera) -> list[dict]:
    policy = make_policy(policy_name)
    cfg = LoopConfig() if camera is None else LoopConfig(camera_width=camera[0], camera_height=camera[1])
    return [strip_timing(run_episode(s, policy, cfg)) for s in load_episodes(suite_path(suite), episodes)]


def case_key(policy_name: str, suite: str, episodes, camera) -> str:
    return f"{policy_name}/{suite}/{episodes or 'all'}/{'x'.join(map(str, camera)) if camera else 'native'}"


def record() -> dict:
    return {case_key(p, *c): case_rows(p, *c) for p in POLICIES for c in CASES}


if __name__ == "__main__":
    data = record()
    FIXTURE.write_text(json.dumps(data, sort_keys=True) + "\n")
    print(FIXTURE, {k: len(v) for k, v in data.items()}, FIXTURE.stat().st_size)
