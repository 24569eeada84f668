"""`sim-eval train`, `sim-eval gennav-eval` and `sim-eval text-probe` (GENNAV):
argument parsing only; the work is in sim_eval.gennav and policies.gennav.
(`sim-eval bench model` is in sim_eval.cli.bench.)

    sim-eval train --split train --n 24000 --out policies/checkpoints/gennav.pt --preset gennav
    sim-eval train --data DIR [--val-data DIR] --out PATH [--config FILE] [--resume]
    sim-eval train --split train --n 8000 --approach-n 8000 --init-from CKPT --out PATH
    sim-eval gennav-eval --split test --n 758 --out DIR [--checkpoint NAME=PATH ...]
    sim-eval text-probe [--text-kind minilm|hf|hash] [--text-path DIR] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sim_eval.cli.common import UserError, positive_int
from sim_eval.gennav import DEFAULT_CACHE


def _cfg(args):
    from policies.gennav.config import config_with_overrides
    over = {}
    if args.epochs is not None:
        over.setdefault("train", {})["epochs"] = args.epochs
    if args.seed is not None:
        over.setdefault("train", {})["seed"] = args.seed
    if args.max_minutes is not None:
        over.setdefault("train", {})["max_minutes"] = args.max_minutes
    if args.augment_stress is not None:
        over.setdefault("data", {})["augment_stress"] = {"share": args.augment_stress}
    if args.approach_n is not None:
        over.setdefault("data", {}).setdefault("approach", {})["n"] = args.approach_n
    return config_with_overrides(args.preset, args.config, over)


def _share(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a share 0-1")
    return v


def _cmd_train(args) -> int:
    from sim_eval.gennav import line_logger, open_stores, prepare_stores, train_and_tune, tune_only
    if not args.store and (args.data is None) == (args.split is None):
        raise UserError("give exactly one of --data DIR or --split train --n N")
    if args.split is not None and args.n is None:
        raise UserError("--split needs --n N")
    cfg = _cfg(args)
    if args.threads:
        import torch
        torch.set_num_threads(args.threads)
    if cfg.data.approach is not None:
        tr, va = _approach_stores(args, cfg)
    elif args.store:
        tr, va = open_stores(args.store)
    else:
        tr, va = prepare_stores(cfg, args.data, args.val_data, args.split, args.n, args.val_n, args.data_seed,
                                args.workers, args.cache, progress=not args.quiet)
    log = line_logger(Path(args.out).with_suffix(".log.jsonl") if args.log is None else Path(args.log))
    command = "sim-eval " + " ".join(sys.argv[1:]) if sys.argv and "sim-eval" in sys.argv[0] else \
        "sim-eval " + " ".join(args._argv or [])
    if args.tune_only:
        print(json.dumps(tune_only(args.out, va, args.cache, log=log)))
        return 0
    res = train_and_tune(cfg, tr, va, args.out, resume=args.resume, cache=args.cache, progress=not args.quiet,
                         log=log, meta={"command": command, "preset": args.preset}, limit_train=args.limit,
                         epoch_samples=args.epoch_samples, init_from=args.init_from, tune=not args.no_tune)
    print(json.dumps({k: v for k, v in res.items() if k != "history"}) if args.json else
          f"best val msIoU {res['best_val_msIoU']:.2f} in {res['minutes']:.1f} min -> {res['out']}")
    return 0


def _approach_stores(args, cfg):
    """The mixed training store (open-loop samples, then closed-loop approach frames) and the val store."""
    from sim_eval.approach_frames import prepare_approach_stores
    if args.split is None or args.store:
        raise UserError("--approach-n (data.approach) needs --split train --n N (the open-loop part); "
                        "--data / --store are not allowed with it")
    if args.split != "train":
        raise UserError(f"--split {args.split!r}: training uses --split train")
    if cfg.data.augment_stress is not None:
        raise UserError("--approach-n and --augment-stress (data.approach, data.augment_stress): give one of them")
    return prepare_approach_stores(cfg, args.n, args.val_n, args.data_seed, args.workers, args.cache,
                                   progress=not args.quiet)


def _add_train(sub) -> None:
    t = sub.add_parser("train", help="train GENNAV on GRiN-Sim (generated or exported)")
    t.add_argument("--data", default=None, help="an exported GRiN-Sim directory (train split)")
    t.add_argument("--val-data", default=None, help="an exported validation directory (default: hold out 5%%)")
    t.add_argument("--split", default=None, help="generate: train")
    t.add_argument("--n", type=int, default=None, help="training samples to generate")
    t.add_argument("--val-n", type=int, default=1000, help="validation samples to generate (split val)")
    t.add_argument("--data-seed", type=int, default=0)
    t.add_argument("--store", default=None, help=argparse.SUPPRESS)
    t.add_argument("--out", required=True, help="checkpoint path (.pt); the resumable state goes to PATH.last")
    t.add_argument("--preset", default="gennav", choices=["gennav", "gennav-paper"])
    t.add_argument("--config", default=None, help="YAML/JSON config on top of the preset (unknown keys are errors)")
    t.add_argument("--epochs", type=int, default=None)
    t.add_argument("--seed", type=int, default=None)
    t.add_argument("--max-minutes", type=float, default=None)
    t.add_argument("--augment-stress", type=_share, nargs="?", const=0.7, default=None, metavar="SHARE",
                   help="stress augmentation: this share of the training samples (default 0.7) get a sensor "
                        "corruption or scene appearance (data.augment_stress; docs/results.md)")
    t.add_argument("--approach-n", type=positive_int("--approach-n"), default=None, metavar="N",
                   help="add N closed-loop approach frames (the oracle driving train-only suite draws) after "
                        "the --n open-loop samples (data.approach; policies/gennav/README.md)")
    t.add_argument("--limit", type=int, default=None, help="use only the first N training samples")
    t.add_argument("--epoch-samples", type=int, default=None,
                   help="samples per epoch (a seeded random subset of the training samples)")
    t.add_argument("--workers", type=int, default=2)
    t.add_argument("--threads", type=int, default=None,
                   help="torch threads (1 is faster when other processes share the cores)")
    t.add_argument("--cache", default=None, help=f"data/feature cache (default {DEFAULT_CACHE})")
    t.add_argument("--log", default=None, help="JSON-lines log (default OUT with .log.jsonl)")
    t.add_argument("--resume", action="store_true")
    t.add_argument("--init-from", "--init", default=None, help="fine-tune: start from this checkpoint (same architecture)")
    t.add_argument("--no-tune", action="store_true", help="keep the existence threshold at 0.5")
    t.add_argument("--tune-only", action="store_true",
                   help="only tune the existence threshold of the checkpoint at --out on the validation data")
    t.add_argument("--json", action="store_true")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(fn=_cmd_train, _argv=None)


def _cmd_text_probe(args) -> int:
    from policies.gennav.config import ConfigError, TextConfig
    from policies.gennav.text import make_text_encoder
    from policies.gennav.text_probe import run_text_probe
    if args.n < 10 or args.n_test < 1:
        raise UserError(f"text-probe: --n {args.n} / --n-test {args.n_test}; allowed: --n >= 10, --n-test >= 1")
    try:
        cfg = TextConfig(kind=args.text_kind, path=args.text_path)
        cfg._validate("text")
        encoder = make_text_encoder(cfg)
    except (ConfigError, FileNotFoundError, OSError, ImportError, ValueError) as e:
        raise UserError(f"text-probe: text encoder {args.text_kind!r}: {str(e).splitlines()[0]}") from None
    res = run_text_probe(encoder, args.n, args.n_test, args.seed)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"{'slot':10s} {'base %':>7s} {'paraphrase %':>13s}   ({res['encoder']}, {res['n_train']} training instructions)")
        for slot, acc in res["accuracy"].items():
            print(f"{slot:10s} {acc['base']:7.1f} {acc['paraphrase']:13.1f}")
    return 0


def _add_text_probe(sub) -> None:
    t = sub.add_parser("text-probe", help="linear probes: does a frozen text encoder carry slots over to the "
                                          "held-out paraphrase wording?")
    t.add_argument("--text-kind", default="minilm", choices=["minilm", "hf", "sentence-transformers", "hash"])
    t.add_argument("--text-path", default=None, help="local directory of an hf / sentence-transformers encoder")
    t.add_argument("--n", type=int, default=3000, help="training instructions per phrasing set (base, augment)")
    t.add_argument("--n-test", type=int, default=800, help="test instructions per phrasing set (base, paraphrase)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--json", action="store_true")
    t.set_defaults(fn=_cmd_text_probe)


def _cmd_gennav_eval(args) -> int:
    from sim_eval.gennav import ABLATIONS, evaluate_gennav_suite
    cks = dict(ABLATIONS)
    for kv in args.checkpoint or []:
        if "=" not in kv:
            raise UserError(f"--checkpoint {kv!r}: expected NAME=PATH")
        k, v = kv.split("=", 1)
        cks[k] = v
    if args.only:
        cks = {k: v for k, v in cks.items() if k in args.only.split(",")}
    for k, v in cks.items():
        if not Path(v).exists():
            raise UserError(f"checkpoint {v} ({k}): file not found")
    bl = tuple(b for b in (args.baselines or "").split(",") if b)
    res = evaluate_gennav_suite(cks, args.split, args.n, args.seed, args.out, quiet=args.quiet or args.json,
                                baselines=bl, threads=args.threads)
    if args.json:
        print(json.dumps({k: {m: v.get(m) for m in ("msIoU", "P@0.1", "P@0.2", "accuracy", "ms_per_sample")}
                          for k, v in res.items()}))
    else:
        from sim_eval.open_loop import format_table
        print(format_table(list(res.items())))
    return 0


def _add_gennav_eval(sub) -> None:
    g = sub.add_parser("gennav-eval", help="evaluate GENNAV and its ablation checkpoints on a generated split")
    g.add_argument("--split", default="test")
    g.add_argument("--n", type=int, default=None)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--out", required=True)
    g.add_argument("--checkpoint", action="append", metavar="NAME=PATH",
                   help="extra/overriding checkpoints, e.g. no-ldpm=policies/checkpoints/ablations/no-ldpm.pt")
    g.add_argument("--only", default=None, help="comma-separated checkpoint names to evaluate")
    g.add_argument("--baselines", default="no-target,lane-ahead,random,gt-existence+lane,oracle",
                   help="comma-separated registry baselines to evaluate on the same samples ('' for none)")
    g.add_argument("--threads", type=int, default=None, help="torch threads for the GENNAV policies")
    g.add_argument("--json", action="store_true")
    g.add_argument("--quiet", action="store_true")
    g.set_defaults(fn=_cmd_gennav_eval)


def register(sub) -> None:
    _add_train(sub)
    _add_gennav_eval(sub)
    _add_text_probe(sub)
