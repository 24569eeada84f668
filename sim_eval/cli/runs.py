"""`sim-eval eval` (open loop) and `sim-eval run` (closed loop): parse, run
(in-process or on sim_eval.backends), then run.json, videos and report.html.

    sim-eval eval --policy P (--data DIR | --split S --n N [--seed K]) --out DIR [--no-report] ...
    sim-eval run --suite S --policy P --out DIR [--video] [--no-report] ...
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from sim_eval.cli.common import (UserError, add_backend_args, add_policy_args, add_policy_view_arg, add_stress_arg,
                                 build_policy, controller_config, finish, log_to_stderr, native_view, number_in,
                                 policy_spec, positive_int, seed_int, stress_labels, wants_parallel)
from sim_eval.cli.report import add_video_option, check_video


def _report(args) -> None:
    """report.html into --out (unless --no-report)."""
    if not args.no_report:
        from sim_eval.report.html import build_report
        res = build_report([args.out], quiet=args.quiet or args.json, log=log_to_stderr(args))
        if not args.json:
            print(f"report: {res.path}")


def _cmd_eval(args) -> int:
    from sim_eval.eval_data import eval_samples
    from sim_eval.open_loop import evaluate, format_breakdown, format_table
    from sim_eval.report.runs import write_open_run_info
    if (args.data is None) == (args.split is None):
        raise UserError("give exactly one of --data DIR or --split S (with --n N --seed K)")
    stress = stress_labels(args)
    if wants_parallel(args):   # --workers N / --backend ray: sim_eval.backends (same rows and summary)
        from sim_eval.backends import evaluate_parallel
        summary = evaluate_parallel(policy_spec(args), args.out, data=args.data, split=args.split, n=args.n,
                                    seed=args.seed, resolution=args.resolution, backend=args.backend,
                                    workers=args.workers, resume=args.resume, quiet=args.quiet or args.json,
                                    address=args.ray_address, stress=stress)
        policy = argparse.Namespace(name=summary.get("policy"))
    else:
        policy = build_policy(args)
        getattr(policy, "health_check", lambda: None)()   # e.g. an MLLM server: fail in one line, before any sample
        samples, total = eval_samples(data=args.data, split=args.split, n=args.n, seed=args.seed,
                                      resolution=args.resolution, stress=stress)
        summary = evaluate(policy, samples, args.out, resume=args.resume, total=total, quiet=args.quiet or args.json,
                           source={"data": args.data} if args.data else
                           {"split": args.split, "n": args.n, "seed": args.seed, "resolution": args.resolution},
                           stress=stress)
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_table([(policy.name, summary)]))
        print(format_breakdown(summary))
        print(f"rows: {args.out}/results.jsonl  summary: {args.out}/summary.json")
    rc = finish(args, summary)
    write_open_run_info(args.out, args.policy, args.checkpoint, data=args.data, split=args.split, n=args.n,
                        seed=args.seed, resolution=args.resolution)
    _report(args)
    return rc


def _cmd_run(args) -> int:
    from sim_eval.closed_loop import LoopConfig
    from sim_eval.draws import load_suite, parse_suite
    from sim_eval.report.runs import write_closed_run_info
    from sim_eval.run import format_summary, run_suite
    check_video(args)                            # --video without an encoder: one line, before any work
    parallel = wants_parallel(args)   # --workers N / --backend ray: checked before anything else
    ref = parse_suite(args.suite, args.draws)    # core, core@7, core@test, --draws 1-5 (sim_eval.draws)
    specs = load_suite(ref, args.episodes)       # a bad suite file fails here, before any episode
    args.suite = ref.label                       # the run identity records the suite and its draws
    cfg = LoopConfig(ground_every=args.ground_every, policy_timeout_s=args.policy_timeout,
                     controller=controller_config(args), stress=stress_labels(args),
                     render_at_policy_resolution=native_view(args))
    if parallel:   # each worker builds the policy once (and health-checks it) before any episode
        from sim_eval.backends import run_parallel
        summary = run_parallel(specs, policy_spec(args), args.out, backend=args.backend, workers=args.workers,
                               resume=args.resume, cfg=cfg, quiet=args.quiet or args.json, address=args.ray_address,
                               suite=args.suite)
    else:
        policy = build_policy(args)
        getattr(policy, "health_check", lambda: None)()   # fail in one line, before any episode
        summary = run_suite(specs, policy, args.out, resume=args.resume, cfg=cfg, quiet=args.quiet or args.json,
                            suite=args.suite)
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_summary(summary))
        print(f"rows: {args.out}/results.jsonl  summary: {args.out}/summary.json")
    rc = finish(args, summary)
    write_closed_run_info(args.out, args.suite, args.policy, args.checkpoint, args.episodes, args.ground_every)
    if args.video:
        from sim_eval.report.video import write_run_videos
        paths = write_run_videos(args.out, quiet=args.quiet or args.json, log=log_to_stderr(args))
        if not args.json:
            print(f"videos: {len(paths)} in {Path(args.out) / 'videos'}")
    _report(args)
    return rc


def register(sub) -> None:
    e = sub.add_parser("eval", help="open-loop evaluation of a policy on benchmark samples")
    add_policy_args(e, mllm_format=True)
    e.add_argument("--data", default=None, help="an exported dataset directory")
    e.add_argument("--split", default=None, help="generate in memory: train|val|test|test-paraphrase")
    e.add_argument("--n", type=positive_int("--n"), default=None)
    e.add_argument("--seed", type=seed_int, default=0)
    e.add_argument("--resolution", default=None, help="WxH for in-memory samples (default 640x360)")
    e.add_argument("--out", required=True)
    e.add_argument("--resume", action="store_true")
    e.add_argument("--json", action="store_true", help="print the summary object on stdout")
    e.add_argument("--quiet", action="store_true")
    add_backend_args(e, "samples")
    add_stress_arg(e)
    e.add_argument("--no-report", action="store_true", help="do not write OUT/report.html")
    e.set_defaults(fn=_cmd_eval)

    rn = sub.add_parser("run", help="closed-loop episodes: ground, drive, measure goal reach")
    rn.add_argument("--suite", required=True, help="smoke | core | no-target-stress | goal-reach | parking-reach | paired "
                    "| FILE; NAME@7 a fresh draw, NAME@test the test draws (docs/suites.md)")
    rn.add_argument("--draws", default=None, metavar="D", help="run several draws pooled: 1-5, 1,4,9 or test")
    add_policy_args(rn, mllm_format=True)
    rn.add_argument("--out", required=True)
    rn.add_argument("--episodes", type=positive_int("--episodes"), default=None, help="only the first N episodes")
    rn.add_argument("--resume", action="store_true", help="skip episodes already in results.jsonl")
    rn.add_argument("--ground-every", type=positive_int("--ground-every"), default=2,
                    help="control steps between groundings (policy at 5 Hz)")
    rn.add_argument("--policy-timeout", type=number_in("--policy-timeout", 0.0, 3600.0, lo_open=True), default=30.0,
                    help="seconds per policy call (> 0, at most 3600)")
    rn.add_argument("--controller", action="append", metavar="KEY=VALUE",
                    help="controller setting (repeatable), e.g. commit_evidence=7; see policies/controller.py")
    rn.add_argument("--json", action="store_true")
    rn.add_argument("--quiet", action="store_true")
    add_backend_args(rn)
    add_stress_arg(rn)
    add_policy_view_arg(rn)
    add_video_option(rn)
    rn.add_argument("--no-report", action="store_true", help="do not write OUT/report.html")
    rn.set_defaults(fn=_cmd_run)
