"""`sim-eval compare RUN_A RUN_B [--json] [--html FILE]` (sim_eval/compare.py)."""
from __future__ import annotations

import json


def _cmd_compare(args) -> int:
    from sim_eval.compare import compare_runs, format_comparison, write_comparison_html
    c = compare_runs(args.run_a, args.run_b)
    page = write_comparison_html(c, args.html) if args.html else None
    if args.json:
        print(json.dumps({**c.as_dict(), "html": None if page is None else str(page)}))
    else:
        print(format_comparison(c))
        if page is not None:
            print(f"page: {page}")
    return 0


def register(sub) -> None:
    c = sub.add_parser("compare", help="paired per-episode comparison of two closed-loop runs of the same episodes")
    c.add_argument("run_a")
    c.add_argument("run_b")
    c.add_argument("--json", action="store_true", help="print the comparison object on stdout")
    c.add_argument("--html", default=None, metavar="FILE", help="also write a page linking the changed episodes")
    c.set_defaults(fn=_cmd_compare)
