"""The `sim-eval` command line. Thin: parses arguments and calls library
functions; every user error is one line on stderr and exit code 2."""
from __future__ import annotations

import argparse
import json
import os
import sys


class UserError(Exception):
    """An error caused by the user's input: printed as one line, exit 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        self.exit(2, f"{self.prog}: error: {message}\n")


def _cmd_validate(args) -> int:
    from envs.scenario_file import validate_files
    errors = validate_files(args.files)
    for line in errors:
        print(line, file=sys.stderr)
    if not errors:
        print(f"ok: {len(args.files)} file(s) valid")
    return 2 if errors else 0


def _cmd_render(args) -> int:
    from sim_eval.rendering import render_to_file
    info = render_to_file(args.file, args.id, args.out, args.overlay, args.topdown)
    print(json.dumps(info) if args.json else f"wrote {info['out']} ({info['scenario']}: {info['frame_type']})")
    return 0


def _cmd_bench(args) -> int:
    from sim_eval import bench
    if args.what == "render":
        if args.frames <= 0:
            raise UserError(f"--frames {args.frames}: must be a positive integer")
        result = bench.bench_render(frames=args.frames)
    else:
        raise UserError(f"unknown benchmark {args.what!r}; allowed: render")
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:32s} {v}")
    return 0


def _quiet_sdl() -> None:
    """pygame (via highway-env's top-down view) complains without a runtime dir."""
    if "XDG_RUNTIME_DIR" not in os.environ:
        import tempfile
        d = os.path.join(tempfile.gettempdir(), f"sim-eval-xdg-{os.getuid()}")
        os.makedirs(d, mode=0o700, exist_ok=True)
        os.environ["XDG_RUNTIME_DIR"] = d


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="sim-eval", description="Simulation-in-the-loop evaluation of language-grounded driving.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    v = sub.add_parser("validate", help="check scenario files (exit 0 if all valid, 2 otherwise)")
    v.add_argument("files", nargs="+")
    v.set_defaults(fn=_cmd_validate)

    r = sub.add_parser("render", help="render a scripted scenario's first camera frame")
    r.add_argument("file")
    r.add_argument("--id", default=None, help="scenario id (needed when the file has several)")
    r.add_argument("--out", required=True, help="output image (.png/.jpg)")
    r.add_argument("--overlay", action="store_true", help="draw GT regions (red) and landmark boxes")
    r.add_argument("--topdown", action="store_true", help="put highway-env's top-down view beside it")
    r.add_argument("--json", action="store_true")
    r.set_defaults(fn=_cmd_render)

    b = sub.add_parser("bench", help="speed benchmarks")
    b.add_argument("what", choices=["render"])
    b.add_argument("--frames", type=int, default=200)
    b.add_argument("--json", action="store_true")
    b.set_defaults(fn=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
    _quiet_sdl()
    args = build_parser().parse_args(argv)
    from envs.config import ConfigError
    try:
        return int(args.fn(args) or 0)
    except (UserError, ConfigError, ValueError, OSError, KeyError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
        print(f"sim-eval: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sim-eval: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
