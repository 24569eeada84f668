"""Reports, videos and the demo (issue 7): the demo end to end on a small
suite, the report's sections and images, corrupt rows skipped with reasons,
frame replay fidelity, video read-back, and a headless-Chromium screenshot."""
import base64
import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim_eval.cli import main

SECTIONS = ("summary-closed-loop", "summary-open-loop", "charts", "gallery", "failures", "trajectories", "videos",
            "skipped")
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def _tiny_gennav(path: Path) -> Path:
    """A tiny randomly initialised GENNAV checkpoint (hash text encoder, small CNN)."""
    import torch
    from policies.gennav.checkpoint import save_checkpoint
    from policies.gennav.model import Gennav
    from policies.gennav.testing import tiny_config
    torch.manual_seed(0)
    cfg = tiny_config()
    net = Gennav(cfg.model)
    net.set_ldpm_rects(np.array([[0, 0.2, 0.5, 0.8], [0.5, 0.2, 1, 0.8]], np.float32))
    net.text.set_stats(np.full(32, 0.1), np.full(32, 2.0), np.zeros(32), np.ones(32))
    return save_checkpoint(path, net.eval(), cfg, {"note": "test"})


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """`sim-eval demo --quick` (3 episodes at 640x360) with a tiny GENNAV, oracle, no-target."""
    root = tmp_path_factory.mktemp("demo")
    ck = _tiny_gennav(root / "tiny.pt")
    out = root / "demo"
    import torch
    threads = torch.get_num_threads()
    torch.set_num_threads(1)           # a tiny model: threads only add overhead (and contend on a busy CI box)
    try:
        rc = main(["demo", "--out", str(out), "--quick", "--checkpoint", str(ck), "--json", "--quiet"])
    finally:
        torch.set_num_threads(threads)
    assert rc == 0
    res = json.loads((out / "demo.json").read_text())
    return out, res


def _data_images(html: str) -> list[np.ndarray]:
    out = []
    for m in re.finditer(r'<img src="data:image/(png|jpeg);base64,([^"]+)"', html):
        img = cv2.imdecode(np.frombuffer(base64.b64decode(m.group(2)), np.uint8), cv2.IMREAD_COLOR)
        assert img is not None, "an inlined image does not decode"
        out.append(img)
    return out


def _section(html: str, sid: str) -> str:
    m = re.search(rf'<section id="{sid}">(.*?)</section>', html, re.S)
    assert m, f"section {sid} missing"
    return m.group(1)


# ------------------------------------------------------------------ demo

def test_demo_end_to_end(demo, capsys):
    out, marker = demo
    assert marker["runs"] == ["gennav", "oracle", "no-target"]
    for name in marker["runs"]:
        run = out / name
        rows = [json.loads(x) for x in (run / "results.jsonl").read_text().splitlines()]
        assert len(rows) == 3 and all(r["status"] == "ok" for r in rows)
        assert all("pred_polygons" in f for r in rows for f in r["frames"])
        assert (run / "scenarios.yaml").exists() and (run / "summary.json").exists()
        assert json.loads((run / "run.json").read_text())["kind"] == "closed-loop"
    oracle = json.loads((out / "oracle" / "summary.json").read_text())
    assert oracle["goal_reach_rate"] == 100.0 and oracle["decline_rate"] == 100.0
    assert (out / "report.html").stat().st_size > 10_000


def test_demo_prints_tables_and_report_path(tmp_path, capsys):
    """The human output: per-policy summaries, the comparison table, the report path."""
    from policies.registry import make_policy
    from sim_eval.report.demo import format_comparison, run_demo
    res = run_demo(tmp_path / "d", quick=True, episodes=1, quiet=True,
                   policies=[make_policy("oracle"), make_policy("no-target")])
    table = format_comparison([(n, res["runs"][n]) for n in res["policies"]])
    assert "oracle [reads GT]" in table and "no-target" in table
    assert Path(res["report"]).exists()
    # a second demo into the same directory replaces the first; a foreign directory is refused
    run_demo(tmp_path / "d", quick=True, episodes=1, quiet=True, policies=[make_policy("no-target")])
    assert not (tmp_path / "d" / "oracle").exists()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "mine.txt").write_text("x")
    with pytest.raises(ValueError, match="not made by `sim-eval demo`"):
        run_demo(tmp_path / "other", quick=True, episodes=1, quiet=True, policies=[make_policy("oracle")])


def test_demo_without_gennav_checkpoint_says_so(monkeypatch, tmp_path):
    import policies.gennav.policy as gp
    from sim_eval.report.demo import _gennav
    monkeypatch.setattr(gp, "default_checkpoint", lambda name: tmp_path / "missing.pt")
    said = []
    assert _gennav(None, said.append) is None
    assert len(said) == 1 and "no GENNAV checkpoint" in said[0] and "baselines only" in said[0]


# ------------------------------------------------------------------ report

def test_report_sections_and_images(demo):
    out, _ = demo
    html = (out / "report.html").read_text()
    for sid in SECTIONS:
        _section(html, sid)
    imgs = _data_images(html)
    assert len(imgs) == html.count("<img ")           # every image is inlined
    assert not re.search(r'<img src="(?!data:)', html)
    for img in imgs:
        assert img.std() > 5, "a blank image"
    gal = _section(html, "gallery")
    n_gal = gal.count("<img ")
    assert n_gal == 3 * 3                              # 3 episodes x 3 policies
    instructions = {json.loads(x)["instruction"] for x in (out / "oracle" / "results.jsonl").read_text().splitlines()}
    for instr in instructions:                         # the instruction under each picture
        assert gal.count(f"&ldquo;{instr}&rdquo;") == 3
    assert _section(html, "trajectories").count("<img ") == 3
    assert _section(html, "timelines").count("<img ") == 3 * 3   # one timeline per episode and run
    assert _section(html, "charts").count("<img ") >= 3
    fail = _section(html, "failures")
    assert "missed" in fail and fail.count("<img ") >= 1   # no-target misses every target episode
    summ = _section(html, "summary-closed-loop")
    assert "gennav" in summ and "oracle [reads GT]" in summ and "no-target" in summ


def test_gallery_overlay_uses_paper_colours(demo):
    """The oracle's gallery frame shows yellow (prediction over GT); no-target's shows red (GT only)."""
    out, _ = demo
    from sim_eval.report.html import build_report
    rep = build_report([out / "oracle"], out / "oracle-only.html", quiet=True)
    gal = _section(rep.path.read_text(), "gallery")
    imgs = _data_images(gal)
    rgb = cv2.cvtColor(imgs[0], cv2.COLOR_BGR2RGB).astype(int)
    yellowish = (rgb[..., 0] > 150) & (rgb[..., 1] > 130) & (rgb[..., 2] < 110)
    assert yellowish.sum() > 50


def test_report_cli_compares_runs(demo, tmp_path, capsys):
    out, _ = demo
    target = tmp_path / "cmp.html"
    assert main(["report", str(out / "oracle"), str(out / "no-target"), "--out", str(target), "--quiet"]) == 0
    assert f"report: {target}" in capsys.readouterr().out
    summ = _section(target.read_text(), "summary-closed-loop")
    assert "oracle" in summ and "no-target" in summ
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "no such run directory" in capsys.readouterr().err


def test_corrupt_rows_are_skipped_with_reasons(demo, tmp_path, capsys):
    out, _ = demo
    run = tmp_path / "run"
    shutil.copytree(out / "oracle", run)
    (run / "report.html").unlink(missing_ok=True)
    lines = (run / "results.jsonl").read_text().splitlines()
    bad_frames = json.loads(lines[1])
    bad_frames["frames"] = "lots"
    lines = [lines[0], json.dumps(bad_frames), "{not json", json.dumps({"no": "id"}), lines[0],
             json.dumps({**json.loads(lines[0]), "id": "x2", "outcome": "flew"}), '{"id": "cut", "fra']
    (run / "results.jsonl").write_text("\n".join(lines))
    assert main(["report", str(run), "--quiet"]) == 0
    assert "skipped 6 row(s)" in capsys.readouterr().out
    from sim_eval.report.runs import load_run
    data = load_run(run)
    assert [r["id"] for r in data.rows] == [json.loads(lines[0])["id"]]
    reasons = "\n".join(data.skipped)
    assert "line 2 (id " in reasons and "'frames' is not a list" in reasons
    assert "line 3: not JSON" in reasons and "line 4: no id" in reasons
    assert "line 5 (id " in reasons and "repeats the id of line 1" in reasons
    assert "outcome 'flew'" in reasons and "line 7: not JSON" in reasons and "cut off" in reasons
    assert any("have no row" in n for n in data.notes)        # episodes of scenarios.yaml without a row
    skipped = _section((run / "report.html").read_text(), "skipped")
    assert "repeats the id of line 1" in skipped and "&#x27;frames&#x27; is not a list" in skipped


def test_replay_reproduces_recorded_ground_truth(tmp_path):
    """Frames re-rendered from the trajectory (with moving traffic) match what the run saw."""
    from policies.registry import make_policy
    from sim_eval.closed_loop import LoopConfig
    from sim_eval.report.demo import DEMO_SUITE
    from sim_eval.report.gallery import EpisodeReplay
    from sim_eval.report.runs import load_run
    from sim_eval.run import load_episodes, run_suite
    specs = [s for s in load_episodes(DEMO_SUITE) if s.traffic.count > 0][:1]
    assert specs
    run_suite(specs, make_policy("oracle"), tmp_path, cfg=LoopConfig(camera_width=640, camera_height=360),
              quiet=True)
    run = load_run(tmp_path)
    row = run.rows[0]
    recs = {f["step"]: f for f in row["frames"]}
    n = 0
    for k, frame in EpisodeReplay(run.scenarios[row["id"]], row).frames(recs):
        rec = recs[k]
        assert frame.frame_type == rec["gt_type"]
        if rec["union"]:
            assert abs(int(frame.gt_mask.sum()) - rec["union"]) <= max(3, 0.01 * rec["union"])
            n += 1
    assert n >= 3


def test_open_loop_eval_writes_report_with_regenerated_images(tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["eval", "--policy", "oracle", "--split", "test", "--n", "3", "--out", str(out), "--quiet"]) == 0
    assert f"report: {out}/report.html" in capsys.readouterr().out
    html = (out / "report.html").read_text()
    assert "msIoU" in _section(html, "summary-open-loop")
    assert _section(html, "gallery").count("<img ") == 3
    assert "no picture" not in _section(html, "gallery")


# ------------------------------------------------------------------ video

def test_video_written_and_read_back(demo, tmp_path):
    import imageio_ffmpeg
    from sim_eval.report.runs import load_run
    from sim_eval.report.video import write_episode_video
    out, _ = demo
    run = load_run(out / "oracle")
    row = run.rows[0]
    info = write_episode_video(tmp_path / "ep.mp4", run.scenarios[row["id"]], row)
    assert info["frames"] == len(row["trajectory"]) and info["fps"] == 5
    cap = cv2.VideoCapture(str(tmp_path / "ep.mp4"))
    n, first = 0, None
    while True:
        ok, f = cap.read()
        if not ok:
            break
        first = f if first is None else first
        n += 1
    cap.release()
    assert n == len(row["trajectory"])
    assert imageio_ffmpeg.count_frames_and_secs(str(tmp_path / "ep.mp4"))[0] == n
    assert first.shape[1] == 640 and first.shape[0] % 16 == 0 and first.std() > 10
    gen = imageio_ffmpeg.read_frames(str(tmp_path / "ep.mp4"))
    meta = next(gen)
    gen.close()
    assert "h264" in meta["codec"]


def test_video_without_encoder_fails_up_front(monkeypatch, tmp_path, capsys):
    from sim_eval.report import video
    monkeypatch.setenv("IMAGEIO_FFMPEG_EXE", "/bin/false")
    monkeypatch.setattr(video, "_CHECKED", {})
    rc = main(["run", "--suite", "smoke", "--policy", "oracle", "--out", str(tmp_path / "r"), "--episodes", "1",
               "--video"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no working H.264 encoder" in err[0]
    assert not (tmp_path / "r" / "results.jsonl").exists()     # nothing ran


# ------------------------------------------------------------------ browser

def _chromium() -> str | None:
    for name in CHROMIUM_NAMES:
        p = shutil.which(name)
        if p:
            return p
    return None


def _chrome(exe: str, url: str, *extra: str, timeout: int = 60) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage",
               f"--user-data-dir={profile}", "--virtual-time-budget=5000", *extra, url]
        env = {k: v for k, v in os.environ.items() if k != "SDL_VIDEODRIVER"}
        return subprocess.run(cmd, capture_output=True, timeout=timeout, env=env)


def test_report_in_headless_chromium(demo, tmp_path):
    exe = _chromium()
    if exe is None:
        pytest.skip("no Chromium on PATH (Debian: apt-get install -y chromium); CI installs it")
    out, _ = demo
    page = out / "report.html"
    url = page.resolve().as_uri()
    shot = tmp_path / "shot.png"
    p = _chrome(exe, url, f"--screenshot={shot}", "--window-size=1280,2000")
    assert shot.exists(), p.stderr.decode(errors="replace")[-2000:]
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (2000, 1280)
    assert img.std() > 20 and len(np.unique(img.reshape(-1, 3), axis=0)) > 500, "the screenshot is blank"
    html = page.read_text()
    n = html.count("<img ")
    dom = _chrome(exe, url, "--dump-dom").stdout.decode(errors="replace")
    m = re.search(r'data-images-decoded="(\d+)/(\d+)"', dom)
    assert m, "the page's image check did not run"
    assert int(m.group(2)) == n and int(m.group(1)) == n, f"only {m.group(1)} of {n} images decoded"
    # the check is real: a page with one broken image says so
    broken = tmp_path / "broken.html"
    broken.write_text(re.sub(r'src="data:image/png;base64,[^"]{40}', 'src="data:image/png;base64,AAAA', html,
                             count=1))
    dom = _chrome(exe, broken.resolve().as_uri(), "--dump-dom").stdout.decode(errors="replace")
    m = re.search(r'data-images-decoded="(\d+)/(\d+)"', dom)
    assert m and int(m.group(1)) == n - 1


def test_run_with_video_leaves_report_and_mp4(tmp_path, capsys):
    """`sim-eval run --video`: rows, run.json, an MP4 per episode and report.html linking them."""
    from sim_eval.report.demo import DEMO_SUITE
    out = tmp_path / "r"
    assert main(["run", "--suite", str(DEMO_SUITE), "--policy", "no-target", "--episodes", "1", "--out", str(out),
                 "--video", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert f"report: {out}/report.html" in text and "videos: 1" in text
    assert json.loads((out / "run.json").read_text())["suite"] == str(DEMO_SUITE)
    vids = list((out / "videos").glob("*.mp4"))
    assert len(vids) == 1 and vids[0].stat().st_size > 10_000
    videos = _section((out / "report.html").read_text(), "videos")
    assert '<video controls' in videos and 'src="videos/' in videos
