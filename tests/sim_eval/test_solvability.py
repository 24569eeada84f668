from policies.registry import make_policy
from sim_eval.cli import main
from sim_eval.closed_loop import LoopConfig, run_episode
from sim_eval.run import load_episodes
from sim_eval.solvability import braking_distance, check_spec

EPISODE = """
- id: {id}
  family: curbside
  seed: 1
  ego: {{speed_mps: 6.0}}
  landmarks:
  - {{id: bus, category: bus, color: red, side: right, s_m: {s}}}
  instruction: "stop {rel} the red bus"
  targets: [{{relation: {relation}, landmark: bus}}]
"""


def _file(tmp_path, name, *episodes):
    p = tmp_path / f"{name}.yaml"
    p.write_text("scenarios:" + "".join(EPISODE.format(**e) for e in episodes))
    return p


HIDDEN = dict(id="hidden-by-its-bus", s=30.0, rel="in front of", relation="in_front_of")
TWIN = dict(id="visible-twin", s=30.0, rel="behind", relation="behind")
BEHIND = dict(id="behind-the-start", s=-10.0, rel="behind", relation="behind")


def test_an_unsolvable_episode_is_flagged_by_validate_and_its_twin_is_not(tmp_path, capsys):
    bad, good = _file(tmp_path, "bad", HIDDEN), _file(tmp_path, "good", TWIN)
    assert main(["validate", str(bad)]) == 0                   # a warning only
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning:") and "hidden-by-its-bus: not solvable" in err[0]
    assert main(["validate", "--strict", str(bad)]) == 2
    assert "hidden-by-its-bus" in capsys.readouterr().err
    assert main(["validate", "--strict", str(good)]) == 0
    out = capsys.readouterr()
    assert out.err == "" and out.out.startswith("ok:")


def test_a_region_behind_the_start_is_not_solvable_and_none_for_no_target(tmp_path):
    spec = load_episodes(_file(tmp_path, "b", BEHIND))[0]
    res = check_spec(spec)
    assert res.solvable is False and "behind the start" in res.reason
    assert braking_distance(6.0, 1.6) == 11.25


def test_every_run_row_records_solvable(tmp_path):
    specs = load_episodes(_file(tmp_path, "two", HIDDEN, TWIN))
    cfg = LoopConfig(camera_width=320, camera_height=180, policy_timeout_s=5.0)
    rows = [run_episode(s, make_policy("oracle"), cfg) for s in specs]
    assert [r["solvable"] for r in rows] == [False, True]
    assert rows[0]["solvable_reason"] and rows[1]["solvable_reason"] is None
    assert rows[0]["outcome"] != "success" and rows[1]["outcome"] == "success"


def test_the_likely_pose_first_gives_the_in_order_answer_in_fewer_frames(monkeypatch):
    """check_scene tries the pose PROBE_BEFORE_M before the last in-time pose first:
    the same answer as scanning the approach from the start, with fewer renders."""
    from envs.families import get_family
    from envs.render import Renderer
    from sim_eval import solvability as S
    from sim_eval.suites import suite_path
    calls = [0]
    render = Renderer.render

    def counted(self, *a, **k):
        calls[0] += 1
        return render(self, *a, **k)
    monkeypatch.setattr(Renderer, "render", counted)
    specs = [s for s in load_episodes(suite_path("core"), None) if s.targets][:12]
    specs += [s for s in load_episodes(suite_path("parking-reach"), None)][:6]
    probed = scanned = 0
    for spec in specs:
        scene = get_family(spec.family).build_scene(spec)
        calls[0] = 0
        fast = S.check_scene(scene, spec.camera, spec.ego.speed_mps)
        probed += calls[0]
        monkeypatch.setattr(S, "_probe_order", lambda poses, likely: [float(p) for p in poses])
        calls[0] = 0
        slow = S.check_scene(scene, spec.camera, spec.ego.speed_mps)
        scanned += calls[0]
        monkeypatch.undo()
        monkeypatch.setattr(Renderer, "render", counted)
        assert (fast.solvable, fast.reason) == (slow.solvable, slow.reason), spec.id
    assert probed * 3 < scanned, (probed, scanned)


def test_the_probe_order_visits_every_pose_once():
    import numpy as np

    from sim_eval.solvability import _probe_order
    poses = np.arange(0.0, 10.5, 1.0)
    order = _probe_order(poses, 7.2)
    assert order[0] == 7.0 and sorted(order) == list(poses) and len(order) == len(poses)
    assert _probe_order(np.arange(0.0), 3.0) == []
