"""The `sim-eval` command line. Thin: each command module registers its
subcommands and parses arguments, then calls library functions; every user
error is one line on stderr and exit code 2 (sim_eval.cli.common)."""
from __future__ import annotations

import argparse
import os
import sys

from sim_eval.cli import bench, compare, correlate, dataset, policies, report, runs, scenarios, stress, train
from sim_eval.cli.common import USER_ERRORS, Parser

# the order of `sim-eval --help`
COMMANDS = (scenarios, runs, bench, train, dataset, policies, report, compare, correlate, stress)


def _quiet_sdl() -> None:
    """pygame (via highway-env's top-down view) complains without a runtime dir."""
    if "XDG_RUNTIME_DIR" not in os.environ:
        import tempfile
        d = os.path.join(tempfile.gettempdir(), f"sim-eval-xdg-{os.getuid()}")
        os.makedirs(d, mode=0o700, exist_ok=True)
        os.environ["XDG_RUNTIME_DIR"] = d


def _quiet_libraries() -> None:
    """OpenCV's and matplotlib's warnings are not the user's business: errors only."""
    import logging
    import warnings
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    os.environ.setdefault("MPLBACKEND", "Agg")
    logging.getLogger("matplotlib").setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", module="matplotlib")
    warnings.filterwarnings("ignore", module="cv2")


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="sim-eval", description="Simulation-in-the-loop evaluation of language-grounded driving.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    for module in COMMANDS:
        module.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
    _quiet_sdl()
    _quiet_libraries()
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except USER_ERRORS as exc:   # anything else (a KeyError, a ValueError deep in the library) is a bug: traceback
        msg = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
        print(f"sim-eval: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sim-eval: interrupted", file=sys.stderr)
        return 130
