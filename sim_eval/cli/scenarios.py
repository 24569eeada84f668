"""`sim-eval validate FILE...` and `sim-eval render FILE --out IMAGE` (scenario files)."""
from __future__ import annotations

import json
import sys


def _cmd_validate(args) -> int:
    from envs.scenario_file import validate_files
    from sim_eval.solvability import file_warnings
    errors = validate_files(args.files)
    for line in errors:
        print(line, file=sys.stderr)
    warnings = file_warnings(args.files)   # target episodes no policy can be credited with
    for line in warnings:
        print(f"{'error' if args.strict else 'warning'}: {line}", file=sys.stderr)
    if not errors and not (warnings and args.strict):
        print(f"ok: {len(args.files)} file(s) valid" + (f" ({len(warnings)} warning(s))" if warnings else ""))
    return 2 if errors or (warnings and args.strict) else 0


def _cmd_render(args) -> int:
    from sim_eval.rendering import render_to_file
    info = render_to_file(args.file, args.id, args.out, args.overlay, args.topdown)
    print(json.dumps(info) if args.json else f"wrote {info['out']} ({info['scenario']}: {info['frame_type']})")
    return 0


def register(sub) -> None:
    v = sub.add_parser("validate", help="check scenario files (exit 0 if all valid, 2 otherwise)")
    v.add_argument("files", nargs="+")
    v.add_argument("--strict", action="store_true", help="an unsolvable target episode is an error (exit 2)")
    v.set_defaults(fn=_cmd_validate)

    r = sub.add_parser("render", help="render a scripted scenario's first camera frame")
    r.add_argument("file")
    r.add_argument("--id", default=None, help="scenario id (needed when the file has several)")
    r.add_argument("--out", required=True, help="output image (.png/.jpg)")
    r.add_argument("--overlay", action="store_true", help="draw GT regions (red) and landmark boxes")
    r.add_argument("--topdown", action="store_true", help="put highway-env's top-down view beside it")
    r.add_argument("--json", action="store_true")
    r.set_defaults(fn=_cmd_render)
