"""`sim-eval bench render|loop|model|dataset|remote`: speed benchmarks, one
subcommand each with its own flags; the work is in sim_eval.bench,
sim_eval.dataset, policies.gennav.policy and sim_eval.bench_remote.

    sim-eval bench render [--frames N] [--json]
    sim-eval bench loop [--policy P] [--suite S] [--episodes N] [--workers 1,2 [--backend local|ray|both]]
                        [--policy-view resized|native] [--json]
    sim-eval bench model [--policy gennav] [--checkpoint PATH] [--threads T] [--json]
    sim-eval bench dataset [--n N] [--workers K] [--resolution WxH] [--json]
    sim-eval bench remote [--calls N] [--suite S] [--episodes N] [--json]
"""
from __future__ import annotations

from sim_eval.cli.common import (Parser, UserError, add_policy_view_arg, int_at_least, native_view, positive_int,
                                 print_result, workers_list)


def _cmd_render(args) -> int:
    from sim_eval import bench
    if args.frames <= 0:
        raise UserError(f"--frames {args.frames}: must be a positive integer")
    print_result(bench.bench_render(frames=args.frames), args.json)
    return 0


def _cmd_loop(args) -> int:
    from sim_eval import bench
    if args.workers:   # --workers 1,2: scaling on local and/or Ray
        result = bench.bench_loop_scaling(args.policy or "gennav", args.suite, args.episodes, args.checkpoint,
                                          workers=workers_list(args.workers), backend=args.backend or "both",
                                          address=args.ray_address, native_view=native_view(args))
    else:
        result = bench.bench_loop(args.policy or ("oracle", "gennav"), args.suite, args.episodes, args.checkpoint,
                                  native_view=native_view(args))
    print_result(result, args.json)
    return 0


def _cmd_model(args) -> int:
    from policies.gennav.policy import GennavPolicy, bench_model
    from policies.registry import make_policy
    policy = make_policy(args.policy, checkpoint=args.checkpoint)
    if not isinstance(policy, GennavPolicy):
        raise UserError(f"bench model: {args.policy!r} is not a GENNAV policy")
    print_result(bench_model(policy, n=args.frames, threads=args.threads), args.json)
    return 0


def _cmd_dataset(args) -> int:
    from sim_eval.dataset import bench_dataset
    print_result(bench_dataset(n=args.n, workers=args.workers, resolution=args.resolution), args.json)
    return 0


def _cmd_remote(args) -> int:
    from sim_eval.bench_remote import bench_remote
    result = bench_remote(calls=args.calls, suite=args.suite, episodes=args.episodes, loop_policy=args.policy,
                          checkpoint=args.checkpoint)
    print_result(result, args.json, width=40)
    return 0


def register(sub) -> None:
    b = sub.add_parser("bench", help="speed benchmarks")
    what = b.add_subparsers(dest="what", required=True, metavar="render|loop|model|dataset|remote",
                            parser_class=Parser)

    r = what.add_parser("render", help="renderer frames/s, highway-env's top-down view, sensor corruptions")
    r.add_argument("--frames", type=int, default=200, help="frames to time")
    r.add_argument("--json", action="store_true")
    r.set_defaults(fn=_cmd_render)

    lp = what.add_parser("loop", help="closed-loop episodes/min of a policy on a suite (and worker scaling)")
    lp.add_argument("--policy", default=None, help="one policy (default: the oracle and gennav in one run; "
                    "with --workers: gennav)")
    lp.add_argument("--checkpoint", default=None)
    lp.add_argument("--suite", default="smoke", help="suite name or file")
    lp.add_argument("--episodes", type=positive_int("--episodes"), default=None, help="first N episodes")
    lp.add_argument("--workers", default=None, metavar="N[,N...]",
                    help="worker counts to compare (e.g. 1,2) on --backend")
    lp.add_argument("--backend", choices=["local", "ray", "both"], default=None, help="with --workers: default both")
    lp.add_argument("--ray-address", default=None, metavar="ADDR", help="with --workers: join this Ray cluster")
    add_policy_view_arg(lp)
    lp.add_argument("--json", action="store_true")
    lp.set_defaults(fn=_cmd_loop)

    m = what.add_parser("model", help="GENNAV speed and size")
    m.add_argument("--policy", default="gennav", help="gennav | gennav-paper")
    m.add_argument("--checkpoint", default=None, help="checkpoint path")
    m.add_argument("--threads", type=int, default=2, help="torch threads")
    m.add_argument("--frames", type=int, default=30, help="frames to time")
    m.add_argument("--json", action="store_true")
    m.set_defaults(fn=_cmd_model)

    d = what.add_parser("dataset", help="samples/s of a full dataset export")
    d.add_argument("--n", type=int_at_least("--n", 1), default=400, help="samples (default 400)")
    d.add_argument("--workers", type=int_at_least("--workers", 1), default=1, help="processes")
    d.add_argument("--resolution", default="640x360", help="WxH")
    d.add_argument("--json", action="store_true")
    d.set_defaults(fn=_cmd_dataset)

    rm = what.add_parser("remote", help="remote policy protocol: call latency and closed-loop throughput")
    rm.add_argument("--calls", type=positive_int("--calls"), default=60, help="calls timed per configuration")
    rm.add_argument("--suite", default="smoke", help="suite name or file")
    rm.add_argument("--episodes", type=positive_int("--episodes"), default=None, help="first N episodes")
    rm.add_argument("--policy", default="gennav", help="the policy served and driven")
    rm.add_argument("--checkpoint", default=None)
    rm.add_argument("--json", action="store_true")
    rm.set_defaults(fn=_cmd_remote)
