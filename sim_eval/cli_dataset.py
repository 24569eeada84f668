"""`sim-eval dataset ...` and `sim-eval bench dataset`: argument parsing only;
the work is in sim_eval.dataset.

    sim-eval dataset --split train|val|test|test-paraphrase [--n N] [--seed S] --out DIR
                     [--resolution WxH] [--mix TYPE=SHARE,...] [--workers K] [--overwrite] [--quiet]
    sim-eval dataset stats DIR [--json]
    sim-eval dataset check DIR [--decoder auto|pycocotools|sim-eval] [--json]
    sim-eval bench dataset [--n N] [--workers K] [--resolution WxH] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys


def _user_error():
    from sim_eval.cli import UserError
    return UserError


def _int(name: str, minimum: int | None = None):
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


def cmd_dataset(args) -> int:
    from sim_eval import dataset
    UserError = _user_error()
    if args.action:
        if args.action[0] not in ("stats", "check") or len(args.action) != 2:
            raise UserError(f"unknown dataset action {' '.join(args.action)!r}; use: sim-eval dataset stats DIR, "
                            "sim-eval dataset check DIR, or sim-eval dataset --split S --out DIR")
        if args.action[0] == "check":
            return cmd_dataset_check(args.action[1], args.decoder, args.json)
        try:
            st = dataset.dataset_stats(args.action[1])
        except dataset.DatasetError as exc:
            raise UserError(str(exc)) from None
        print(json.dumps(st) if args.json else dataset.format_stats(st))
        return 0
    require_export_args(args)
    try:
        summary = dataset.export_dataset(args.out, args.split, args.n, seed=args.seed, resolution=args.resolution,
                                         mix=args.mix, workers=args.workers, overwrite=args.overwrite,
                                         quiet=args.quiet or args.json)
    except dataset.DatasetError as exc:
        raise UserError(str(exc)) from None
    return print_export_summary(args, summary)


def cmd_dataset_check(root: str, decoder: str, as_json: bool) -> int:
    """`sim-eval dataset check DIR`: one line per problem, then a summary; exit 0 if clean, else 2."""
    from sim_eval.coco_check import CheckError, check_export
    try:
        res = check_export(root, decoder=decoder)
    except CheckError as exc:
        raise _user_error()(str(exc)) from None
    if as_json:
        print(json.dumps(res.to_dict()))
    else:
        for line in res.problems:
            print(line)
        print(("ok: " if res.ok else "FAILED: ") + res.summary())
    return 0 if res.ok else 2


def require_export_args(args) -> None:
    """--split and --out are required for an export (not for `dataset stats`)."""
    UserError = _user_error()
    if args.split is None:
        raise UserError("--split is required (train, val, test, test-paraphrase)")
    if args.out is None:
        raise UserError("--out DIR is required")


def print_export_summary(args, summary: dict) -> int:
    """The export's summary as JSON (--json), one line, or nothing (--quiet); exit code 0."""
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        types = ", ".join(f"{k}: {v}" for k, v in summary["types"].items())
        check = summary.get("check") or {}
        checked = (f"; COCO annotations checked against the gt PNGs ({check['ms_per_sample']:.1f} ms/sample)"
                   if check else "")
        print(f"wrote {summary['n']} {summary['split']} samples ({types}) to {summary['out']} "
              f"in {summary['seconds']:.1f} s ({summary['samples_per_s']} samples/s){checked}")
    return 0


def add_dataset_parser(sub) -> argparse.ArgumentParser:
    """Register `dataset` on the CLI's subparsers."""
    from envs.samples import SPLITS
    d = sub.add_parser("dataset", help="export the GRiN-Sim benchmark (or: dataset stats|check DIR)",
                       description="Export a GRiN-Sim split: images, depth and road maps, COCO-style "
                                   "annotations. `sim-eval dataset stats DIR` prints its statistics; "
                                   "`sim-eval dataset check DIR` decodes every COCO annotation and compares "
                                   "it with the gt PNG (exit 0 when exact, 2 otherwise).")
    d.add_argument("action", nargs="*", metavar="stats|check DIR",
                   help="print the statistics of an exported directory, or check its COCO annotations")
    d.add_argument("--decoder", choices=["auto", "pycocotools", "sim-eval"], default="auto",
                   help="check: who decodes the segmentations (auto: pycocotools if installed, else sim-eval's)")
    d.add_argument("--split", choices=SPLITS, default=None)
    d.add_argument("--n", type=_int("--n", 1), default=None,
                   help="samples (default: GRiN-Drive's size: train 14973, val 1413, test 758)")
    d.add_argument("--seed", type=_int("--seed", 0), default=0)
    d.add_argument("--out", default=None, help="output directory (must not exist or be empty)")
    d.add_argument("--resolution", default="640x360", help="WxH (default 640x360; 1600x900 like the paper)")
    d.add_argument("--mix", default=None,
                   help="type shares, e.g. no-target=0.34,single-target=0.44,multi-target=0.22 (the default)")
    d.add_argument("--workers", type=_int("--workers", 1), default=1, help="processes (order and output unchanged)")
    d.add_argument("--overwrite", action="store_true", help="replace an existing dataset directory")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.add_argument("--json", action="store_true")
    d.set_defaults(fn=cmd_dataset)
    return d


def bench_dataset_args(args) -> dict:
    from sim_eval import dataset
    UserError = _user_error()
    n = getattr(args, "n", None) or 400
    try:
        return dataset.bench_dataset(n=n, workers=getattr(args, "workers", None) or 1,
                                     resolution=getattr(args, "resolution", None))
    except dataset.DatasetError as exc:
        raise UserError(str(exc)) from None


def add_bench_dataset(bench_parser: argparse.ArgumentParser) -> None:
    """Teach the `bench` subcommand `dataset`: extends its `what` choices and
    options, and dispatches to bench_dataset (other benchmarks unchanged)."""
    for action in bench_parser._actions:
        if action.dest == "what" and action.choices is not None and "dataset" not in action.choices:
            action.choices = list(action.choices) + ["dataset"]
    known = set(bench_parser._option_string_actions)   # options another benchmark may already define
    if "--n" not in known:
        bench_parser.add_argument("--n", type=_int("--n", 1), default=None, help="dataset: samples (default 400)")
    if "--workers" not in known:
        bench_parser.add_argument("--workers", type=_int("--workers", 1), default=1, help="dataset: processes")
    if "--resolution" not in known:
        bench_parser.add_argument("--resolution", default="640x360", help="dataset: WxH")
    previous = bench_parser.get_default("fn")

    def fn(args) -> int:
        if args.what != "dataset":
            return previous(args)
        result = bench_dataset_args(args)
        if args.json:
            print(json.dumps(result))
        else:
            for k, v in result.items():
                print(f"{k:32s} {v}")
        return 0

    bench_parser.set_defaults(fn=fn)


def register(sub, bench_parser: argparse.ArgumentParser | None = None) -> None:
    """Both hooks at once (what sim_eval.cli.build_parser calls)."""
    add_dataset_parser(sub)
    if bench_parser is not None:
        add_bench_dataset(bench_parser)


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use: sim-eval dataset ...")
