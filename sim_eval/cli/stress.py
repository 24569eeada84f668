"""`sim-eval stress`: the robustness table of a policy (thin; the work is in sim_eval.stress.robustness).

    sim-eval stress --policy P (--suite S [--episodes N] | --split S [--n N]) [--conditions A:S,B ...] --out DIR
"""
from __future__ import annotations

import json

from sim_eval.cli.common import (UserError, add_policy_view_arg, build_policy, controller_config, log_to_stderr,
                                 native_view, positive_int, seed_int)


def _cmd_stress(args) -> int:
    from sim_eval.closed_loop import LoopConfig
    from sim_eval.stress.conditions import parse_condition_list
    from sim_eval.stress.robustness import format_markdown, run_stress
    conds = parse_condition_list(args.conditions) or None      # bad names: one line, before any work
    if args.policy_view is not None and args.suite is None:
        raise UserError(f"--policy-view {args.policy_view}: closed loop only (--suite); open-loop samples are "
                        "rendered at --resolution already")
    policy = build_policy(args)
    getattr(policy, "health_check", lambda: None)()
    cfg = LoopConfig(ground_every=args.ground_every, controller=controller_config(args),
                     render_at_policy_resolution=native_view(args))
    log = log_to_stderr(args)
    table = run_stress(policy, args.out, conds, suite=args.suite, episodes=args.episodes or args.n, cfg=cfg,
                       split=args.split, n=args.n, seed=args.seed, resolution=args.resolution,
                       resume=args.resume, quiet=args.quiet, log=log)
    if args.json:
        print(json.dumps(table))
    else:
        print(format_markdown(table))
        print(f"table: {args.out}/robustness.json  report: {table['report']}")
    return 0


def register(sub) -> None:
    s = sub.add_parser("stress", help="robustness table: clean + each stress condition (docs/stress.md)")
    s.add_argument("--policy", required=True)
    s.add_argument("--checkpoint", default=None)
    s.add_argument("--policy-opt", action="append", metavar="KEY=VALUE")
    s.add_argument("--suite", default=None, help="closed loop: a suite name or file")
    s.add_argument("--split", default=None, help="open loop: generate this split in memory")
    s.add_argument("--n", type=positive_int("--n"), default=None, help="samples (open loop) / episodes (closed loop)")
    s.add_argument("--episodes", type=positive_int("--episodes"), default=None, help="closed loop: first N episodes")
    s.add_argument("--seed", type=seed_int, default=0)
    s.add_argument("--resolution", default=None, help="open loop: WxH (default 640x360)")
    s.add_argument("--conditions", action="append", metavar="A[:S][+B[:S]],...",
                   help="conditions to run (default: every sensor corruption at severities 1, 3, 5)")
    s.add_argument("--ground-every", type=positive_int("--ground-every"), default=2)
    s.add_argument("--controller", action="append", metavar="KEY=VALUE")
    add_policy_view_arg(s)
    s.add_argument("--out", required=True)
    s.add_argument("--resume", action="store_true", help="continue the condition runs already in --out")
    s.add_argument("--json", action="store_true")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=_cmd_stress, mllm_format=None)
