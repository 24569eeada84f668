"""`sim-eval dataset ...`: argument parsing only; the work is in sim_eval.dataset
(and sim_eval.backends for `--backend ray`). `sim-eval bench dataset` is in
sim_eval.cli.bench.

    sim-eval dataset --split train|val|test|test-paraphrase [--n N] [--seed S] --out DIR
                     [--resolution WxH] [--mix TYPE=SHARE,...] [--workers K] [--overwrite] [--quiet]
                     [--backend local|ray] [--ray-address ADDR]
    sim-eval dataset stats DIR [--json]
    sim-eval dataset check DIR [--decoder auto|pycocotools|sim-eval] [--json]
"""
from __future__ import annotations

import json

from sim_eval.cli.common import UserError, int_at_least


def cmd_dataset(args) -> int:
    from sim_eval import dataset
    from sim_eval.backends import check_backend
    check_backend(args.backend, args.workers, args.ray_address)
    if args.action:
        if args.action[0] not in ("stats", "check") or len(args.action) != 2:
            raise UserError(f"unknown dataset action {' '.join(args.action)!r}; use: sim-eval dataset stats DIR, "
                            "sim-eval dataset check DIR, or sim-eval dataset --split S --out DIR")
        if args.action[0] == "check":
            return cmd_dataset_check(args.action[1], args.decoder, args.json)
        st = dataset.dataset_stats(args.action[1])
        print(json.dumps(st) if args.json else dataset.format_stats(st))
        return 0
    if args.split is None:       # --split and --out are required for an export (not for `dataset stats`)
        raise UserError("--split is required (train, val, test, test-paraphrase)")
    if args.out is None:
        raise UserError("--out DIR is required")
    quiet = args.quiet or args.json
    if args.backend == "local":
        summary = dataset.export_dataset(args.out, args.split, args.n, seed=args.seed, resolution=args.resolution,
                                         mix=args.mix, workers=args.workers or 1, overwrite=args.overwrite,
                                         quiet=quiet)
    else:
        from sim_eval.backends import export_dataset_parallel
        summary = export_dataset_parallel(args.out, args.split, args.n, seed=args.seed, resolution=args.resolution,
                                          mix=args.mix, backend="ray", workers=args.workers,
                                          overwrite=args.overwrite, quiet=quiet, address=args.ray_address)
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        print(dataset.format_export_summary(summary))
    return 0


def cmd_dataset_check(root: str, decoder: str, as_json: bool) -> int:
    """`sim-eval dataset check DIR`: one line per problem, then a summary; exit 0 if clean, else 2."""
    from sim_eval.coco_check import check_export
    res = check_export(root, decoder=decoder)
    if as_json:
        print(json.dumps(res.to_dict()))
    else:
        for line in res.problems:
            print(line)
        print(("ok: " if res.ok else "FAILED: ") + res.summary())
    return 0 if res.ok else 2


def register(sub) -> None:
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
    d.add_argument("--n", type=int_at_least("--n", 1), default=None,
                   help="samples (default: GRiN-Drive's size: train 14973, val 1413, test 758)")
    d.add_argument("--seed", type=int_at_least("--seed", 0), default=0)
    d.add_argument("--out", default=None, help="output directory (must not exist or be empty)")
    d.add_argument("--resolution", default="640x360", help="WxH (default 640x360; 1600x900 like the paper)")
    d.add_argument("--mix", default=None,
                   help="type shares, e.g. no-target=0.34,single-target=0.44,multi-target=0.22 (the default)")
    d.add_argument("--workers", type=int_at_least("--workers", 1), default=None,
                   help="processes (order and output unchanged; default 1, with --backend ray the cluster's CPUs)")
    d.add_argument("--overwrite", action="store_true", help="replace an existing dataset directory")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.add_argument("--json", action="store_true")
    d.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local (--workers processes) or ray (workers send the files back; the driver writes them)")
    d.add_argument("--ray-address", default=None, metavar="ADDR", help="join this Ray cluster (with --backend ray)")
    d.set_defaults(fn=cmd_dataset)
