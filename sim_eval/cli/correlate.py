"""`sim-eval correlate RUN_DIR...`: open-loop metrics against closed-loop ones (sim_eval/correlate.py)."""
from __future__ import annotations

import json


def _cmd_correlate(args) -> int:
    from sim_eval.correlate import as_json, format_table, run_correlate
    points, rows = run_correlate(args.runs, args.plot, args.bootstrap, args.seed)
    print(json.dumps(as_json(points, rows)) if args.json else format_table(points, rows))
    if args.plot and not args.json:
        print(f"scatter: {args.plot}")
    return 0


def register(sub) -> None:
    c = sub.add_parser("correlate", help="open-loop metrics against closed-loop ones across policies")
    c.add_argument("runs", nargs="+", help="open-loop (eval) and closed-loop (run) run directories")
    c.add_argument("--plot", default=None, metavar="PNG", help="write the scatter plots here")
    c.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples (default 2000)")
    c.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    c.add_argument("--json", action="store_true")
    c.set_defaults(fn=_cmd_correlate)
