"""The closed loop's per-phase timing: every phase present, adding up to the episode's wall time."""
import json

from policies.registry import make_policy
from sim_eval.bench import bench_loop
from sim_eval.closed_loop import LoopConfig
from sim_eval.phase_timing import PHASES, phase_split
from sim_eval.run import load_episodes, run_suite

CFG = LoopConfig(camera_width=320, camera_height=180)


def test_phases_sum_to_the_episode_wall_time(tmp_path):
    specs = load_episodes("sim_eval/suites/smoke.yaml", episodes=2)
    s = run_suite(specs, make_policy("oracle"), tmp_path, cfg=CFG, quiet=True)
    rows = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    for r in rows:
        parts = [r[f"{p}_ms"] for p in PHASES]
        assert all(v >= 0 for v in parts)
        assert abs(sum(parts) - 1000 * r["wall_s"]) <= 0.05 * 1000 * r["wall_s"]
    assert s["io_ms"] > 0 and set(s["time_split"]) == set(PHASES) | {"io"}
    split = phase_split(rows, s["io_ms"])
    assert set(split["phase_ms"]) == set(PHASES) | {"io"}
    assert 0.95 <= split["phases_over_wall"] <= 1.05


def test_bench_loop_reports_phases_per_policy():
    out = bench_loop(("oracle",), "smoke", episodes=1, warmup=False)
    o = out["policies"]["oracle"]
    assert o["episodes_per_min"] > 0 and set(o["phase_share_percent"]) == set(PHASES) | {"io"}
    assert 0.95 <= o["phases_over_wall"] <= 1.05
    assert abs(sum(o["phase_share_percent"].values()) - 100.0) <= 5.0
