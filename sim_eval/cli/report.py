"""`sim-eval demo` and `sim-eval report` (thin; the work is in sim_eval.report).

    sim-eval demo   [--out DIR] [--quick] [--video] [--checkpoint PATH] [--quiet] [--json]
    sim-eval report RUN_DIR [RUN_DIR ...] [--out FILE] [--video] [--gallery N] [--quiet] [--json]

`run --video` and the report written after `run` and `eval` are in sim_eval.cli.runs.
"""
from __future__ import annotations

import argparse
import json

from sim_eval.cli.common import log_to_stderr, positive_int


def add_video_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--video", action="store_true",
                        help="also write an H.264 MP4 per episode (RUN_DIR/videos/ID.mp4; needs imageio-ffmpeg)")


def check_video(args) -> None:
    """--video without an encoder: one line, before any work."""
    if getattr(args, "video", False):
        from sim_eval.report.video import check_encoder
        check_encoder()


def _cmd_demo(args) -> int:
    from sim_eval.report.demo import format_comparison, run_demo
    from sim_eval.run import format_summary
    quiet = args.quiet or args.json
    res = run_demo(args.out, quick=args.quick, checkpoint=args.checkpoint, video=args.video, quiet=quiet,
                   log=log_to_stderr(args))
    if args.json:
        print(json.dumps(res))
        return 0
    for name in res["policies"]:
        print(format_summary(res["runs"][name]))
        print()
    print(format_comparison([(n, res["runs"][n]) for n in res["policies"]]))
    if res["note"]:
        print(f"note: {res['note']}")
    for v in res["videos"][:3]:
        print(f"video: {v}")
    if len(res["videos"]) > 3:
        print(f"... and {len(res['videos']) - 3} more videos in {res['out']}/*/videos/")
    print(f"demo took {res['seconds']:.0f} s; report: {res['report']}")
    return 0


def _cmd_report(args) -> int:
    from sim_eval.report.html import build_report
    from sim_eval.report.runs import CLOSED, load_run
    quiet = args.quiet or args.json
    log = log_to_stderr(args)
    check_video(args)
    for d in args.runs:                       # fail on a non-run before any work
        load_run(d)
    videos = []
    if args.video:
        from sim_eval.report.video import write_run_videos
        for d in args.runs:
            run = load_run(d)
            if run.kind == CLOSED:
                videos += write_run_videos(run, quiet=quiet, log=log, max_videos=args.max_videos)
            else:
                log(f"video: {d} is an {run.kind} run; no videos")
    res = build_report(args.runs, args.out, gallery_max=args.gallery, quiet=quiet, log=log)
    skipped = {str(r.path): r.skipped for r in res.runs if r.skipped}
    if args.json:
        print(json.dumps({"report": str(res.path), "images": res.images, "skipped_rows": skipped,
                          "problems": res.problems, "videos": [v["path"] for v in videos]}))
    else:
        for path, items in skipped.items():
            print(f"{path}: skipped {len(items)} row(s) (reasons listed in the report)")
        print(f"report: {res.path}")
    return 0


def register(sub) -> None:
    d = sub.add_parser("demo", help="the two-command demo: a small suite closed-loop with GENNAV and "
                                    "baselines, tables and a report")
    d.add_argument("--out", default="sim-eval-demo", help="output directory (default ./sim-eval-demo; "
                                                          "a previous demo there is replaced)")
    d.add_argument("--quick", action="store_true", help="3 episodes at 640x360 (about 20 s)")
    d.add_argument("--checkpoint", default=None, help="GENNAV checkpoint (default: the shipped one)")
    add_video_option(d)
    d.add_argument("--json", action="store_true", help="print the result object on stdout")
    d.add_argument("--quiet", action="store_true", help="no progress bars or logs")
    d.set_defaults(fn=_cmd_demo)

    r = sub.add_parser("report", help="rebuild report.html from runs' results.jsonl; several runs are "
                                      "compared side by side")
    r.add_argument("runs", nargs="+", metavar="RUN_DIR")
    r.add_argument("--out", default=None, help="output .html (default RUN_DIR/report.html, or "
                                               "comparison-report.html beside several runs)")
    add_video_option(r)
    r.add_argument("--max-videos", type=positive_int("--max-videos"), default=None, help="with --video: first N episodes")
    r.add_argument("--gallery", type=positive_int("--gallery"), default=24, help="episodes/samples in the gallery")
    r.add_argument("--json", action="store_true")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(fn=_cmd_report)
