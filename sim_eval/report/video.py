"""Episode videos: H.264 MP4 (yuv420p, faststart: plays in browsers) through
imageio-ffmpeg's bundled ffmpeg.

One video frame per control step (the policy rate, 5 Hz by default, played in
real time): the camera view with the latest prediction (green), the frame's
ground truth (red), their overlap (yellow); the instruction on top; the
frame's scores below; a small top-down inset (true regions red, the path so
far, the goal estimate as a star). Frames are re-rendered by replaying the
episode (see gallery.py), so videos can be made after the run.

`check_encoder()` runs before any work: without a working H.264 encoder,
`--video` fails up front with one line saying so.
"""
from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from envs.errors import InputError
from sim_eval.report.gallery import EpisodeReplay, frame_gt_polygons, overlay, score_text
from sim_eval.report.runs import CLOSED, RunData, load_run
from sim_eval.report.topdown import Minimap

VIDEO_WIDTH = 960
BAND_H = 36
CODEC = "libx264"


def video_name(episode_id: str) -> str:
    """The MP4 file name of an episode: its id made file-safe plus a short hash
    of the id, so ids that differ only in unsafe characters (a/b, a_b) never
    share a file."""
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in episode_id)[:80]
    return f"{safe}-{hashlib.sha256(episode_id.encode('utf-8')).hexdigest()[:8]}.mp4"


class VideoError(InputError):
    """No usable H.264 encoder, or a video could not be written (one line)."""


_CHECKED: dict[str, str] = {}


def check_encoder() -> str:
    """The ffmpeg executable, after checking it can encode H.264; else VideoError."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise VideoError("--video needs the imageio-ffmpeg package (pip install imageio-ffmpeg); "
                         "no video was made") from None
    try:
        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as exc:
        raise VideoError(f"--video: no working H.264 encoder: no ffmpeg found ({str(exc).splitlines()[0]}); "
                         "nothing was run") from None
    if exe in _CHECKED:
        return _CHECKED[exe]
    cmd = [exe, "-hide_banner", "-loglevel", "error", "-f", "lavfi", "-i", "color=c=gray:s=64x64:d=0.4:r=5",
           "-c:v", CODEC, "-pix_fmt", "yuv420p", "-f", "null", "-"]
    try:
        p = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as exc:
        raise VideoError(f"--video: no working H.264 encoder: cannot run ffmpeg at {exe} ({exc}); nothing was run") from None
    if p.returncode != 0:
        why = (p.stderr.decode(errors="replace").strip().splitlines() or [f"exit code {p.returncode}"])[-1]
        raise VideoError(f"--video: no working H.264 encoder: ffmpeg at {exe} cannot encode with {CODEC} "
                         f"({why[:200]}); nothing was run")
    _CHECKED[exe] = exe
    return exe


def _text(img, text, org, scale=0.55, color=(255, 255, 255), thick=1):
    # on dark bands only: an outline drawn thicker would be wider (Hershey advance grows with thickness)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, thick, cv2.LINE_AA)


def _wrap(text: str, width_px: int, scale: float) -> list[str]:
    words, lines, cur = str(text).split(), [], ""
    for w in words:
        cand = (cur + " " + w).strip()
        (tw, _), _ = cv2.getTextSize(cand, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        if tw > width_px and cur:
            lines.append(cur)
            cur = w
        else:
            cur = cand
    if cur:
        lines.append(cur)
    return lines[:2]


def carry_polygons(camera, rec_pose, now_pose, polygons) -> list:
    """Predicted polygons made at `rec_pose`, as seen from `now_pose`: moved
    over the ground plane (the targets are ground regions), so a prediction
    stays on its region between groundings. A polygon that cannot be carried
    (above the horizon, behind the camera) is kept as it was."""
    from envs.camera import NEAR_M
    if rec_pose == now_pose:
        return list(polygons or [])
    a, b = camera.pose(*rec_pose), camera.pose(*now_pose)
    out = []
    for p in polygons or []:
        p = np.asarray(p, np.float64).reshape(-1, 2)
        g = camera.backproject_ground(a, p)
        if not np.isfinite(g).all():
            out.append(p)
            continue
        uv, depth = camera.project_ground(b, g)
        out.append(uv if np.all(depth > NEAR_M) and np.isfinite(uv).all() else p)
    return out


def compose(frame_rgb, gt_mask, gt_polys, rec: dict | None, row: dict, step: int, dt: float,
            inset: np.ndarray | None, width: int = VIDEO_WIDTH, latched: bool = False) -> np.ndarray:
    """One video frame (H multiple of 16)."""
    pred = [] if latched or rec is None else rec.get("carried", rec.get("pred_polygons") or [])
    cam = overlay(frame_rgb, gt_mask, gt_polys, pred, width)
    h, w = cam.shape[:2]
    H = int(np.ceil((h + BAND_H) / 16.0) * 16)
    out = np.zeros((H, w, 3), np.uint8)
    out[:h] = cam
    top = out[:50]
    top[:] = (top.astype(np.float32) * 0.3).astype(np.uint8)
    for i, line in enumerate(_wrap(f'"{row.get("instruction", "")}"', w - 20, 0.6)):
        _text(out, line, (10, 21 + 22 * i), 0.6)
    if inset is not None:
        ih, iw = inset.shape[:2]
        y0 = 56
        out[y0:y0 + ih, w - iw - 8:w - 8] = inset
    traj = row.get("trajectory") or []
    speed = traj[step][3] if step < len(traj) and len(traj[step]) > 3 else None
    left = f"t {step * dt:4.1f} s" + (f"  v {speed:3.1f} m/s" if speed is not None else "")
    if latched:
        mid = "goal latched: driving to it"
    elif rec is None:
        mid = "no grounding yet"
    else:
        mid = score_text(rec, " | ")
    if step >= len(traj) - 1:
        mid += f" | end: {row.get('outcome') or row.get('status')}"
    _text(out, left, (10, h + 24), 0.55)
    _text(out, mid, (200, h + 24), 0.55)
    x = w - 250
    for color, name in (((40, 210, 60), "pred"), ((230, 40, 40), "GT"), ((250, 220, 40), "overlap")):
        cv2.rectangle(out, (x, h + 13), (x + 12, h + 25), color, -1)
        _text(out, name, (x + 16, h + 24), 0.5)
        x += 16 + cv2.getTextSize(name, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)[0][0] + 14
    return out


def write_episode_video(path: str | Path, spec, row: dict, width: int = VIDEO_WIDTH, progress: bool = False) -> dict:
    """Write one episode's MP4; returns {path, frames, fps}."""
    import imageio_ffmpeg
    check_encoder()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    traj = row.get("trajectory") or []
    if not traj:
        raise VideoError(f"{row.get('id')}: no trajectory recorded; no video")
    steps, sim_t = int(row.get("steps") or len(traj)), float(row.get("sim_time_s") or 0.0)
    dt = sim_t / steps if steps and sim_t > 0 else 0.2
    fps = max(1, int(round(1.0 / dt)))
    recs = sorted(row.get("frames") or [], key=lambda f: f["step"])
    last_ground = recs[-1]["step"] if recs else -1
    gaps = [b["step"] - a["step"] for a, b in zip(recs, recs[1:]) if b["step"] > a["step"]]
    every = min(gaps) if gaps else 2                    # the run's ground_every
    s = 1.0
    if spec.camera.width > width:                  # render at video size: same view, fewer pixels
        from dataclasses import replace
        s = width / spec.camera.width
        h = int(round(spec.camera.height * s / 2.0)) * 2
        spec = replace(spec, camera=replace(spec.camera, width=width, height=h))
        recs = [{**f, "pred_polygons": [(np.asarray(q, np.float64) * s).tolist() for q in f.get("pred_polygons") or []]}
                for f in recs]
    replay = EpisodeReplay(spec, row)
    mini = Minimap(replay.scene, row)
    from envs.camera import Camera
    camera = Camera(spec.camera)
    pose = lambda i: tuple(float(v) for v in traj[min(i, len(traj) - 1)][:3])  # noqa: E731
    tmp = path.with_name(path.name + ".part.mp4")
    gen, n, size = None, 0, None
    j = -1
    try:
        from tqdm import tqdm
        for k, frame in tqdm(replay.frames(None), total=len(traj), disable=not progress, leave=False,
                             desc=f"video {row.get('id')}", unit="frame", file=sys.stderr, dynamic_ncols=True):
            while j + 1 < len(recs) and recs[j + 1]["step"] <= k:
                j += 1
            rec = recs[j] if j >= 0 else None
            if rec is not None and rec["step"] != k:
                rec = {**rec, "carried": carry_polygons(camera, pose(rec["step"]), pose(k), rec.get("pred_polygons"))}
            latched = last_ground >= 0 and k >= last_ground + every   # grounding stopped: goal latched
            img = compose(frame.rgb, frame.gt_mask, frame_gt_polygons(frame), rec, row, k, dt, mini.draw(k), width,
                          latched)
            if gen is None:
                size = (img.shape[1], img.shape[0])
                gen = imageio_ffmpeg.write_frames(
                    str(tmp), size, fps=fps, codec=CODEC, pix_fmt_in="rgb24", pix_fmt_out="yuv420p", quality=None,
                    macro_block_size=16, ffmpeg_log_level="error",
                    output_params=["-crf", "23", "-preset", "veryfast", "-movflags", "+faststart", "-f", "mp4"])
                gen.send(None)
            gen.send(np.ascontiguousarray(img))
            n += 1
        if gen is not None:
            gen.close()
            gen = None
    except (OSError, RuntimeError, BrokenPipeError) as exc:
        raise VideoError(f"{path}: writing the video failed ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None
    finally:
        if gen is not None:
            try:
                gen.close()
            except Exception:  # noqa: BLE001
                pass
    tmp.replace(path)
    return {"path": str(path), "frames": n, "fps": fps, "size": size}


def write_run_videos(run: RunData | str | Path, ids=None, out_dir=None, max_videos: int | None = None,
                     quiet: bool = False, log=None) -> list[dict]:
    """MP4s for a closed-loop run's episodes into RUN_DIR/videos/<id>.mp4."""
    log = log or (lambda m: None if quiet else print(m, file=sys.stderr))
    check_encoder()
    if not isinstance(run, RunData):
        run = load_run(run)
    if run.kind != CLOSED:
        raise VideoError(f"{run.path}: videos are made of closed-loop episodes; this is an {run.kind} run")
    out = Path(out_dir) if out_dir else run.path / "videos"
    rows = [r for r in run.rows if ids is None or r["id"] in set(ids)]
    rows = [r for r in rows if r.get("trajectory")]
    if max_videos is not None:
        rows = rows[:max_videos]
    done = []
    from tqdm import tqdm
    for row in tqdm(rows, disable=quiet, desc=f"videos {run.name}", unit="ep", file=sys.stderr, dynamic_ncols=True):
        spec = run.scenarios.get(row["id"])
        if spec is None:
            log(f"video: {row['id']}: not in {run.path}/scenarios.yaml; skipped")
            continue
        done.append(write_episode_video(out / video_name(row["id"]), spec, row))
    log(f"video: wrote {len(done)} MP4(s) to {out}")
    return done
