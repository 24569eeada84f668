"""The `sim-eval` command line. Thin: parses arguments and calls library
functions; every user error is one line on stderr and exit code 2."""
from __future__ import annotations

import argparse
import json
import os
import sys

from envs.errors import InputError
from sim_eval.errors import UserError

# the user's errors: bad input (files, flags, options: InputError and its kinds) and paths that cannot be used
USER_ERRORS = (InputError, FileNotFoundError, FileExistsError, PermissionError, IsADirectoryError,
               NotADirectoryError)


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
    elif args.what == "loop" and getattr(args, "workers", None):   # --workers 1,2: scaling on local and/or Ray
        result = bench.bench_loop_scaling(getattr(args, "policy", None) or "gennav", args.suite, args.episodes,
                                          getattr(args, "checkpoint", None), workers=_workers_list(args.workers),
                                          backend=args.backend or "both", address=args.ray_address)
    elif args.what == "loop":
        result = bench.bench_loop(getattr(args, "policy", None) or ("oracle", "gennav"), args.suite, args.episodes,
                                  getattr(args, "checkpoint", None))
    else:
        raise UserError(f"unknown benchmark {args.what!r}; allowed: render, loop")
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


def _quiet_libraries() -> None:
    """OpenCV's and matplotlib's warnings are not the user's business: errors only."""
    import logging
    import warnings
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    os.environ.setdefault("MPLBACKEND", "Agg")
    logging.getLogger("matplotlib").setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", module="matplotlib")
    warnings.filterwarnings("ignore", module="cv2")


def _policy(args):
    from policies.registry import make_policy
    return make_policy(args.policy, checkpoint=args.checkpoint, **_policy_options(args))


def _key_values(items, flag: str) -> dict:
    """Repeated `FLAG KEY=VALUE` arguments as a dict (values parsed as int, float, bool or text)."""
    opts = {}
    for kv in items or []:
        if "=" not in kv:
            raise UserError(f"{flag} {kv!r}: expected KEY=VALUE")
        k, v = kv.split("=", 1)
        opts[k] = _parse_value(v)
    return opts


def _policy_options(args) -> dict:
    opts = _key_values(getattr(args, "policy_opt", None), "--policy-opt")
    if getattr(args, "mllm_format", None):   # --mllm-format is the mllm policy's `format` option
        opts["format"] = args.mllm_format
    return opts


def _controller_config(args):
    """`--controller KEY=VALUE` options as a ControllerConfig (unknown keys and bad values: UserError)."""
    from envs.config import ConfigError, from_dict
    from policies.controller import ControllerConfig
    try:
        return from_dict(ControllerConfig, _key_values(getattr(args, "controller", None), "--controller"),
                         "--controller")
    except ConfigError as exc:
        raise UserError(str(exc)) from None


def _parse_value(v: str):
    for conv in (int, float):
        try:
            return conv(v)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(v.lower(), v)


def _positive(name):
    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: expected a positive integer") from None
        if v <= 0:
            raise argparse.ArgumentTypeError(f"{name} {v}: must be a positive integer")
        return v
    return conv


def _number(name, lo: float, hi: float, lo_open: bool = False):
    """A finite number in [lo, hi] (or (lo, hi]), checked by argparse before any work."""
    def conv(text):
        import math
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: expected a number") from None
        if not math.isfinite(v) or v > hi or v < lo or (lo_open and v == lo):
            raise argparse.ArgumentTypeError(f"{name} {text}: allowed: {'>' if lo_open else '>='} {lo:g} "
                                             f"and <= {hi:g}")
        return v
    return conv


def _rate(name):
    return _number(name, 0.0, 1.0)


def _seed(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed {text!r}: expected a non-negative integer") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"--seed {v}: must be a non-negative integer")
    return v


def _finish(args, summary: dict) -> int:
    """Rows moved aside on resume are listed; too many failed policy calls: one line, exit 3."""
    from sim_eval.failures import ERROR_RATE_EXIT, error_rate_exceeded
    for why in summary.get("rejected_rows") or []:
        print(f"sim-eval: resume: moved a bad row to results.rejected.jsonl and re-ran it: {why}", file=sys.stderr)
    msg = error_rate_exceeded(summary, args.max_error_rate)
    if msg:
        print(f"sim-eval: error: {msg}", file=sys.stderr)
        return ERROR_RATE_EXIT
    return 0


def _policy_spec(args):
    """The policy by name and options, for workers to build (sim_eval.backends)."""
    from sim_eval.backends import PolicySpec
    return PolicySpec.of(args.policy, args.checkpoint, _policy_options(args))


def _parallel(args) -> bool:
    """Whether --backend / --workers ask for sim_eval.backends; checks them
    (Ray installed, --ray-address reachable) in one line before any work."""
    from sim_eval.backends.parallel import check_backend
    check_backend(args.backend, args.workers, args.ray_address, getattr(args, "workers_unsafe", False))
    return args.backend != "local" or (args.workers or 1) > 1


def _workers_list(text) -> list[int]:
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


def _add_backend_args(parser, what: str = "episodes") -> None:
    parser.add_argument("--backend", choices=["local", "ray"], default="local",
                        help=f"where {what} run: local (in-process, or --workers processes) or ray")
    parser.add_argument("--workers", type=_positive("--workers"), default=None,
                        help="worker processes / Ray actors (local default 1 = in-process; ray: the cluster's free CPUs)")
    parser.add_argument("--ray-address", default=None, metavar="ADDR",
                        help="join this Ray cluster (HOST:PORT, ray://HOST:10001, auto); default: start a local Ray")
    parser.add_argument("--workers-unsafe", action="store_true",
                        help="allow more --workers than 4x the cores (each worker holds 150-700 MB)")
    parser.add_argument("--max-error-rate", type=_rate("--max-error-rate"), default=0.5, metavar="R",
                        help="exit 3 when more than this share (0-1) of the policy calls failed (default 0.5)")


def _add_dataset_backend(sub) -> None:
    """`dataset --backend ray [--ray-address ADDR]`; its --workers is its own
    (default 1 for local; for ray, the cluster's CPUs)."""
    d = sub.choices.get("dataset")
    if d is None or "--backend" in d._option_string_actions:
        return
    d.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local (--workers processes) or ray (workers send the files back; the driver writes them)")
    d.add_argument("--ray-address", default=None, metavar="ADDR", help="join this Ray cluster (with --backend ray)")
    d.set_defaults(workers=None)
    previous = d.get_default("fn")

    def fn(args) -> int:
        from sim_eval.backends import check_backend
        check_backend(args.backend, args.workers, args.ray_address)
        if args.backend == "local" or args.action:
            args.workers = args.workers or 1
            return previous(args)
        from sim_eval.backends import export_dataset_parallel
        from sim_eval.dataset import DatasetError
        from sim_eval.cli_dataset import print_export_summary, require_export_args
        require_export_args(args)
        try:
            summary = export_dataset_parallel(args.out, args.split, args.n, seed=args.seed, resolution=args.resolution,
                                              mix=args.mix, backend="ray", workers=args.workers,
                                              overwrite=args.overwrite, quiet=args.quiet or args.json,
                                              address=args.ray_address)
        except DatasetError as exc:
            raise UserError(str(exc)) from None
        return print_export_summary(args, summary)

    d.set_defaults(fn=fn)


def _bench_workers_compat(b) -> None:
    """`bench --workers` is a list (loop: 1,2); other benchmarks take one count."""
    previous = b.get_default("fn")

    def fn(args) -> int:
        if args.what != "loop" and isinstance(getattr(args, "workers", None), str):
            counts = _workers_list(args.workers)
            if len(counts) != 1:
                raise UserError(f"--workers {args.workers}: bench {args.what} takes one count")
            args.workers = counts[0]
        return previous(args)

    b.set_defaults(fn=fn)


def _cmd_eval(args) -> int:
    from sim_eval.eval_data import eval_samples
    from sim_eval.open_loop import evaluate, format_breakdown, format_table
    if (args.data is None) == (args.split is None):
        raise UserError("give exactly one of --data DIR or --split S (with --n N --seed K)")
    if _parallel(args):   # --workers N / --backend ray: sim_eval.backends (same rows and summary)
        from sim_eval.backends import evaluate_parallel
        summary = evaluate_parallel(_policy_spec(args), args.out, data=args.data, split=args.split, n=args.n,
                                    seed=args.seed, resolution=args.resolution, backend=args.backend,
                                    workers=args.workers, resume=args.resume, quiet=args.quiet or args.json,
                                    address=args.ray_address)
        policy = argparse.Namespace(name=summary.get("policy"))
    else:
        policy = _policy(args)
        getattr(policy, "health_check", lambda: None)()   # e.g. an MLLM server: fail in one line, before any sample
        samples, total = eval_samples(data=args.data, split=args.split, n=args.n, seed=args.seed,
                                      resolution=args.resolution)
        summary = evaluate(policy, samples, args.out, resume=args.resume, total=total, quiet=args.quiet or args.json,
                           source={"data": args.data} if args.data else
                           {"split": args.split, "n": args.n, "seed": args.seed, "resolution": args.resolution})
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_table([(policy.name, summary)]))
        print(format_breakdown(summary))
        print(f"rows: {args.out}/results.jsonl  summary: {args.out}/summary.json")
    return _finish(args, summary)


def _cmd_run(args) -> int:
    from sim_eval.closed_loop import LoopConfig
    from sim_eval.run import format_summary, load_episodes, run_suite
    from sim_eval.suites import suite_path
    parallel = _parallel(args)   # --workers N / --backend ray: checked before anything else
    path = suite_path(args.suite)
    specs = load_episodes(path, args.episodes)   # a bad suite file fails here, before any episode
    cfg = LoopConfig(ground_every=args.ground_every, policy_timeout_s=args.policy_timeout,
                     controller=_controller_config(args))
    if parallel:   # each worker builds the policy once (and health-checks it) before any episode
        from sim_eval.backends import run_parallel
        summary = run_parallel(specs, _policy_spec(args), args.out, backend=args.backend, workers=args.workers,
                               resume=args.resume, cfg=cfg, quiet=args.quiet or args.json, address=args.ray_address,
                               suite=args.suite)
    else:
        policy = _policy(args)
        getattr(policy, "health_check", lambda: None)()   # fail in one line, before any episode
        summary = run_suite(specs, policy, args.out, resume=args.resume, cfg=cfg, quiet=args.quiet or args.json,
                            suite=args.suite)
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_summary(summary))
        print(f"rows: {args.out}/results.jsonl  summary: {args.out}/summary.json")
    return _finish(args, summary)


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

    e = sub.add_parser("eval", help="open-loop evaluation of a policy on benchmark samples")
    e.add_argument("--policy", required=True)
    e.add_argument("--checkpoint", default=None)
    e.add_argument("--policy-opt", action="append", metavar="KEY=VALUE", help="policy option (repeatable)")
    e.add_argument("--mllm-format", choices=["bbox", "polygon"], default=None, help="mllm policy: the paper's prompt")
    e.add_argument("--data", default=None, help="an exported dataset directory")
    e.add_argument("--split", default=None, help="generate in memory: train|val|test|test-paraphrase")
    e.add_argument("--n", type=_positive("--n"), default=None)
    e.add_argument("--seed", type=_seed, default=0)
    e.add_argument("--resolution", default=None, help="WxH for in-memory samples (default 640x360)")
    e.add_argument("--out", required=True)
    e.add_argument("--resume", action="store_true")
    e.add_argument("--json", action="store_true", help="print the summary object on stdout")
    e.add_argument("--quiet", action="store_true")
    _add_backend_args(e, "samples")
    e.set_defaults(fn=_cmd_eval)

    rn = sub.add_parser("run", help="closed-loop episodes: ground, drive, measure goal reach")
    rn.add_argument("--suite", required=True, help="smoke | core | no-target-stress | goal-reach | parking-reach | FILE")
    rn.add_argument("--policy", required=True)
    rn.add_argument("--checkpoint", default=None)
    rn.add_argument("--policy-opt", action="append", metavar="KEY=VALUE")
    rn.add_argument("--mllm-format", choices=["bbox", "polygon"], default=None, help="mllm policy: the paper's prompt")
    rn.add_argument("--out", required=True)
    rn.add_argument("--episodes", type=_positive("--episodes"), default=None, help="only the first N episodes")
    rn.add_argument("--resume", action="store_true", help="skip episodes already in results.jsonl")
    rn.add_argument("--ground-every", type=_positive("--ground-every"), default=2,
                    help="control steps between groundings (policy at 5 Hz)")
    rn.add_argument("--policy-timeout", type=_number("--policy-timeout", 0.0, 3600.0, lo_open=True), default=30.0,
                    help="seconds per policy call (> 0, at most 3600)")
    rn.add_argument("--controller", action="append", metavar="KEY=VALUE",
                    help="controller setting (repeatable), e.g. commit_evidence=7; see policies/controller.py")
    rn.add_argument("--json", action="store_true")
    rn.add_argument("--quiet", action="store_true")
    _add_backend_args(rn)
    rn.set_defaults(fn=_cmd_run)

    b = sub.add_parser("bench", help="speed benchmarks")
    b.add_argument("what", choices=["render", "loop"])
    b.add_argument("--frames", type=int, default=200, help="render: frames to time")
    b.add_argument("--suite", default="smoke", help="loop: suite name or file")
    b.add_argument("--episodes", type=_positive("--episodes"), default=None, help="loop: first N episodes")
    b.add_argument("--json", action="store_true")
    b.add_argument("--workers", default=None, metavar="N[,N...]",
                   help="loop: worker counts to compare (e.g. 1,2) on --backend; dataset: processes")
    b.add_argument("--backend", choices=["local", "ray", "both"], default=None, help="loop --workers: default both")
    b.add_argument("--ray-address", default=None, metavar="ADDR", help="loop --workers: join this Ray cluster")
    b.set_defaults(fn=_cmd_bench)
    from sim_eval.cli_train import add_bench_model, add_gennav_eval_parser, add_text_probe_parser, add_train_parser
    add_bench_model(b)
    add_train_parser(sub)
    add_gennav_eval_parser(sub)
    add_text_probe_parser(sub)
    from sim_eval.cli_dataset import register as register_dataset
    register_dataset(sub, b)
    _add_dataset_backend(sub)
    _bench_workers_compat(b)
    from sim_eval.cli_policies import register as register_policies
    register_policies(sub, b)
    from sim_eval.cli_report import add_report_parsers; add_report_parsers(sub)  # noqa: E702 (demo, report, --video)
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


if __name__ == "__main__":
    sys.exit(main())
