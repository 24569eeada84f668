"""What the command modules share: the parser class, the user errors (one
line, exit 2), argument validators, `KEY=VALUE` options, the policy, backend,
stress and output options, and the run epilogue (`finish`)."""
from __future__ import annotations

import argparse
import json
import math
import sys

from envs.errors import InputError
from sim_eval.errors import UserError

# the user's errors: bad input (files, flags, options: InputError and its kinds) and paths that cannot be used
USER_ERRORS = (InputError, FileNotFoundError, FileExistsError, PermissionError, IsADirectoryError,
               NotADirectoryError)


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        self.exit(2, f"{self.prog}: error: {message}\n")


# -- argument validators (checked by argparse before any work) -----------------
def positive_int(name):
    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: expected a positive integer") from None
        if v <= 0:
            raise argparse.ArgumentTypeError(f"{name} {v}: must be a positive integer")
        return v
    return conv


def int_at_least(name: str, minimum: int | None = None):
    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: expected an integer") from None
        if minimum is not None and v < minimum:
            what = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
            raise argparse.ArgumentTypeError(f"{name} {v}: must be {what}")
        return v
    return conv


def number_in(name, lo: float, hi: float, lo_open: bool = False):
    """A finite number in [lo, hi] (or (lo, hi]), checked by argparse before any work."""
    def conv(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: expected a number") from None
        if not math.isfinite(v) or v > hi or v < lo or (lo_open and v == lo):
            raise argparse.ArgumentTypeError(f"{name} {text}: allowed: {'>' if lo_open else '>='} {lo:g} "
                                             f"and <= {hi:g}")
        return v
    return conv


def share(name):
    return number_in(name, 0.0, 1.0)


def seed_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed {text!r}: expected a non-negative integer") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"--seed {v}: must be a non-negative integer")
    return v


def workers_list(text) -> list[int]:
    if isinstance(text, int):
        return [text]
    out = []
    for part in str(text).split(","):
        try:
            v = int(part)
        except ValueError:
            raise UserError(f"--workers {text!r}: expected positive integers, e.g. 1,2") from None
        if v <= 0:
            raise UserError(f"--workers {v}: must be a positive integer")
        out.append(v)
    return out


# -- KEY=VALUE options -----------------------------------------------------------
def parse_value(v: str):
    for conv in (int, float):
        try:
            return conv(v)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(v.lower(), v)


def key_values(items, flag: str) -> dict:
    """Repeated `FLAG KEY=VALUE` arguments as a dict (values parsed as int, float, bool or text)."""
    opts = {}
    # `KEY=VALUE,KEY=VALUE` in one flag too (when every comma-separated piece is a KEY=VALUE)
    items = [p for kv in items or [] for p in (kv.split(",") if all("=" in q for q in kv.split(",")) else [kv])]
    for kv in items:
        if "=" not in kv:
            raise UserError(f"{flag} {kv!r}: expected KEY=VALUE")
        k, v = kv.split("=", 1)
        opts[k] = parse_value(v)
    return opts


# -- the policy -----------------------------------------------------------------
def add_policy_args(parser, positional: bool = False, mllm_format: bool = False) -> None:
    """--policy (or POLICY), --checkpoint, --policy-opt (and --mllm-format)."""
    if positional:
        parser.add_argument("policy", metavar="POLICY", help="registry name or package.module:factory")
    else:
        parser.add_argument("--policy", required=True, help="registry name or package.module:factory")
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--policy-opt", action="append", metavar="KEY=VALUE", help="policy option (repeatable)")
    if mllm_format:
        parser.add_argument("--mllm-format", choices=["bbox", "polygon"], default=None,
                            help="mllm policy: the paper's prompt")


def policy_options(args) -> dict:
    opts = key_values(getattr(args, "policy_opt", None), "--policy-opt")
    if getattr(args, "mllm_format", None):   # --mllm-format is the mllm policy's `format` option
        opts["format"] = args.mllm_format
    return opts


def build_policy(args):
    from policies.registry import make_policy
    return make_policy(args.policy, checkpoint=args.checkpoint, **policy_options(args))


def policy_spec(args):
    """The policy by name and options, for workers to build (sim_eval.backends)."""
    from sim_eval.backends import PolicySpec
    return PolicySpec.of(args.policy, args.checkpoint, policy_options(args))


def controller_config(args):
    """`--controller KEY=VALUE` options as a ControllerConfig (unknown keys and bad values: UserError)."""
    from envs.config import ConfigError, from_dict
    from policies.controller import ControllerConfig
    try:
        return from_dict(ControllerConfig, key_values(getattr(args, "controller", None), "--controller"),
                         "--controller")
    except ConfigError as exc:
        raise UserError(str(exc)) from None


# -- backends -------------------------------------------------------------------
def add_backend_args(parser, what: str = "episodes") -> None:
    parser.add_argument("--backend", choices=["local", "ray"], default="local",
                        help=f"where {what} run: local (in-process, or --workers processes) or ray")
    parser.add_argument("--workers", type=positive_int("--workers"), default=None,
                        help="worker processes / Ray actors (local default 1 = in-process; ray: the cluster's free CPUs)")
    parser.add_argument("--ray-address", default=None, metavar="ADDR",
                        help="join this Ray cluster (HOST:PORT, ray://HOST:10001, auto); default: start a local Ray")
    parser.add_argument("--workers-unsafe", action="store_true",
                        help="allow more --workers than 4x the cores (each worker holds 150-700 MB)")
    parser.add_argument("--max-error-rate", type=share("--max-error-rate"), default=0.5, metavar="R",
                        help="exit 3 when more than this share (0-1) of the policy calls failed (default 0.5)")


def wants_parallel(args) -> bool:
    """Whether --backend / --workers ask for sim_eval.backends; checks them
    (Ray installed, --ray-address reachable) in one line before any work."""
    from sim_eval.backends.parallel import check_backend
    check_backend(args.backend, args.workers, args.ray_address, getattr(args, "workers_unsafe", False))
    return args.backend != "local" or (args.workers or 1) > 1


# -- stress -----------------------------------------------------------------------
def add_stress_arg(parser) -> None:
    parser.add_argument("--stress", action="append", metavar="NAME[:SEVERITY]",
                        help="stress condition on what the policy receives (repeatable, A+B combines; severity 1-5, "
                             "default 3); see docs/stress.md")


def stress_labels(args) -> tuple:
    """`--stress NAME[:SEVERITY]` values (repeatable, combined with +) as canonical labels."""
    from sim_eval.stress.conditions import parse_stress
    return parse_stress(getattr(args, "stress", None) or []).labels


# -- policy view ------------------------------------------------------------------
POLICY_VIEWS = ("resized", "native")


def add_policy_view_arg(parser) -> None:
    parser.add_argument("--policy-view", choices=POLICY_VIEWS, default=None,
                        help="closed loop: how a policy that declares another resolution gets its frame: native "
                             "(rendered at its resolution by a second camera, default) or resized (the scenario's "
                             "frame area-resized, the default before 2026-12-18); see docs/closed-loop.md")


def native_view(args) -> bool:
    """`--policy-view` (default native): LoopConfig.render_at_policy_resolution."""
    return (getattr(args, "policy_view", None) or "native") == "native"


# -- output -----------------------------------------------------------------------
def print_result(result: dict, as_json: bool, width: int = 32) -> None:
    """A benchmark's result: one JSON object, or `key value` lines."""
    if as_json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:{width}s} {v}")


def log_to_stderr(args):
    """Progress lines on stderr, or nothing with --quiet / --json."""
    quiet = getattr(args, "quiet", False) or getattr(args, "json", False)
    return (lambda m: None) if quiet else (lambda m: print(m, file=sys.stderr))


def finish(args, summary: dict) -> int:
    """Rows moved aside on resume are listed; too many failed policy calls: one line, exit 3."""
    from sim_eval.failures import ERROR_RATE_EXIT, error_rate_exceeded
    for why in summary.get("rejected_rows") or []:
        print(f"sim-eval: resume: moved a bad row to results.rejected.jsonl and re-ran it: {why}", file=sys.stderr)
    msg = error_rate_exceeded(summary, args.max_error_rate)
    if msg:
        print(f"sim-eval: error: {msg}", file=sys.stderr)
        return ERROR_RATE_EXIT
    return 0
