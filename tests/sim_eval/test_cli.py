import json
import subprocess
import sys

import cv2
import pytest

from envs import kernel_threads
from sim_eval.cli import main

EXAMPLES = "envs/scenarios/examples.yaml"


def test_validate_ok_and_bad(tmp_path, capsys):
    assert main(["validate", EXAMPLES]) == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenarios:\n  - id: a\n    family: curbside\n    instruction: x\n"
                   "    landmarks: [{id: a, category: car, color: pink, side: right, s_m: 20}]\n")
    assert main(["validate", EXAMPLES, str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scenarios[0].landmarks[0].color" in err[0] and "'pink'" in err[0]


def test_render_writes_png_with_overlay_and_topdown(tmp_path):
    out = tmp_path / "f.png"
    assert main(["render", EXAMPLES, "--id", "curb-behind-red-car", "--out", str(out), "--overlay",
                 "--topdown"]) == 0
    img = cv2.imread(str(out))
    assert img.shape[0] == 900 and img.shape[1] > 1600


@pytest.mark.parametrize("args, text", [
    (["render", EXAMPLES, "--id", "nope", "--out", "x.png"], "no scenario with id 'nope'"),
    (["render", EXAMPLES, "--id", "curb-behind-red-car", "--out", "/nonexistent/dir/x.png"], "does not exist"),
    (["render", "missing.yaml", "--id", "a", "--out", "x.png"], "missing.yaml"),
    (["bench", "render", "--frames", "0"], "--frames 0"),
])
def test_user_errors_are_one_line_exit_2(args, text, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0]


def test_cli_bad_flag_is_one_line_without_traceback():
    p = subprocess.run([sys.executable, "-m", "sim_eval.cli", "bench", "render", "--frames", "many"],
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr


def test_bench_render_json(capsys):
    assert main(["bench", "render", "--frames", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for k in ("render_fps_640x360", "render_fps_1600x900", "render_fps_1600x900_1_thread", "topdown_fps",
              "env_step_ms", "render_cpu_ms_1600x900"):
        assert out[k] > 0
    assert out["render_threads"] == kernel_threads.threads()   # restored after the one-thread part


def test_eval_json_prints_the_summary_object(tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["eval", "--policy", "no-target", "--split", "test", "--n", "6", "--seed", "1",
                 "--resolution", "320x180", "--out", str(out), "--json", "--no-report"]) == 0
    s = json.loads(capsys.readouterr().out)
    for k in ("msIoU", "P@0.1", "P@0.2", "accuracy", "gIoU", "cIoU", "N-acc", "T-acc", "confusion", "by_type",
              "ms_per_sample", "invalid_predictions"):
        assert k in s
    assert (out / "results.jsonl").exists() and (out / "summary.json").exists()


def test_unknown_policy_lists_known_policies(tmp_path, capsys):
    assert main(["eval", "--policy", "gpt-9", "--split", "test", "--n", "2", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "known: oracle" in err[0] and "gennav" in err[0]


@pytest.mark.parametrize("opt, needle", [
    ("commit_evidenc=7", "--controller.commit_evidenc: unknown field; allowed: cruise_speed_mps"),
    ("cruise_speed_mps=0", "--controller.cruise_speed_mps: 0 is out of range"),
    ("commit_evidence=1", "--controller.commit_evidence: 1 is below confirm_evidence"),
    ("commit_evidence", "--controller 'commit_evidence': expected KEY=VALUE"),
])
def test_run_rejects_bad_controller_settings_in_one_line(tmp_path, capsys, opt, needle):
    out = tmp_path / "r"
    assert main(["run", "--suite", "smoke", "--policy", "oracle", "--out", str(out), "--controller", opt]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not (out / "results.jsonl").exists()


def test_run_controller_settings_reach_the_controller(tmp_path, capsys):
    speeds = {}
    for v in ("7", "4"):
        out = tmp_path / v
        assert main(["run", "--suite", "smoke", "--episodes", "1", "--policy", "oracle", "--out", str(out),
                     "--json", "--no-report", "--controller", f"cruise_speed_mps={v}"]) == 0
        row = json.loads((out / "results.jsonl").read_text().splitlines()[0])
        speeds[v] = row["trajectory"][10][3]      # 2 s in, cruising (the episode starts at 6 m/s)
    capsys.readouterr()
    assert speeds["4"] < 4.5 < 6.2 < speeds["7"]


def test_run_json_and_bad_suite(tmp_path, capsys):
    assert main(["run", "--suite", "nope", "--policy", "oracle", "--out", str(tmp_path / "r")]) == 2
    assert "unknown suite 'nope'" in capsys.readouterr().err
    assert main(["run", "--suite", "smoke", "--episodes", "1", "--policy", "oracle", "--out", str(tmp_path / "r"),
                 "--json", "--no-report"]) == 0
    s = json.loads(capsys.readouterr().out)
    for k in ("goal_reach_rate", "decline_rate", "collision_rate", "false_stop_rate", "mean_final_distance_m",
              "mean_time_to_goal_s", "frame_msIoU", "frame_accuracy", "episodes_per_min", "by_family", "by_type"):
        assert k in s
