"""`sim-eval train`, `sim-eval bench model` and `sim-eval gennav-eval` (GENNAV).

Wiring (in sim_eval.cli.build_parser): `add_train_parser(sub)`,
`add_gennav_eval_parser(sub)`, `add_text_probe_parser(sub)` and `add_bench_model(bench_parser)` (adds the
`model` choice to `sim-eval bench`).

    sim-eval train --split train --n 24000 --out policies/checkpoints/gennav.pt --preset gennav
    sim-eval train --data DIR [--val-data DIR] --out PATH [--config FILE] [--resume]
    sim-eval bench model [--policy gennav] [--checkpoint PATH] --json
    sim-eval gennav-eval --split test --n 758 --out DIR [--checkpoint NAME=PATH ...]
    sim-eval text-probe [--text-kind minilm|hf|hash] [--text-path DIR] [--json]
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

from sim_eval.cli import UserError as _CliUserError


class UserError(_CliUserError, ValueError):
    """sim_eval.cli's UserError (one line, exit 2), also a ValueError so that it is
    reported the same way when the CLI runs as `python -m sim_eval.cli`."""

DEFAULT_CACHE = Path(os.environ.get("SIM_EVAL_CACHE", Path.home() / ".cache" / "sim-eval")) / "gennav"


def _cfg(args):
    from policies.gennav.config import config_from_dict, load_config
    over = {}
    if args.epochs is not None:
        over.setdefault("train", {})["epochs"] = args.epochs
    if args.seed is not None:
        over.setdefault("train", {})["seed"] = args.seed
    if args.max_minutes is not None:
        over.setdefault("train", {})["max_minutes"] = args.max_minutes
    if args.config:
        base = load_config(args.config, base=args.preset)
        from policies.gennav.config import config_to_dict
        from policies.gennav.config import _merge
        return config_from_dict(_merge(config_to_dict(base), over))
    return config_from_dict(over, base=args.preset)


def _store_key(cfg, what: dict) -> str:
    m = cfg.model
    d = {"input": list(m.input_size), "patch": list(m.ldpm.patch_size), "k": m.ldpm.n_patches,
         "slots": m.n_slots, "nv": m.n_vertices, **what}
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:10]


def prepare_stores(cfg, data=None, val_data=None, split=None, n=None, val_n=1000, seed=0, workers=2,
                   cache=None, progress=True):
    """(train store, val store) for `sim-eval train`, built once and reused from the cache."""
    import itertools

    from policies.gennav.data import Store, build_store, fit_rects_from_samples, prepare_split_stores
    cache = Path(cache or DEFAULT_CACHE)
    if data is not None:
        from sim_eval.dataset import load_dataset
        ds = load_dataset(data)
        key = _store_key(cfg, {"data": str(Path(data).resolve()), "n": len(ds),
                               "val": str(Path(val_data).resolve()) if val_data else None})
        root = cache / f"data-{key}"
        if (root / "train" / "meta.json").exists() and (root / "val" / "meta.json").exists():
            return Store(root / "train"), Store(root / "val")
        items = (ds[i] for i in range(len(ds)))
        if val_data is None:
            n_val = max(1, min(1000, len(ds) // 20))
            n_tr = len(ds) - n_val
            if n_tr < 1:
                raise UserError(f"--data {data}: {len(ds)} samples are too few to hold out a validation part")
        else:
            n_tr, n_val = len(ds), None
        head = [ds[i] for i in range(min(2000, n_tr))]
        from types import SimpleNamespace
        rects = fit_rects_from_samples([SimpleNamespace(annotation=h["annotation"], rgb=h["rgb"]) for h in head],
                                       cfg.model)
        items = itertools.chain(head, (ds[i] for i in range(len(head), len(ds))))
        tr = build_store(root / "train", items, n_tr, cfg.model, rects, seed, progress)
        if val_data is None:
            va = build_store(root / "val", items, n_val, cfg.model, rects, seed, progress)
        else:
            vd = load_dataset(val_data)
            va = build_store(root / "val", iter(vd), len(vd), cfg.model, rects, seed, progress)
        return tr, va
    if split != "train":
        raise UserError(f"--split {split!r}: training uses --split train")
    from envs.samples import generator_fingerprint
    key = _store_key(cfg, {"split": split, "n": n, "val_n": val_n, "seed": seed,
                           "generator": generator_fingerprint()})
    root = cache / f"gen-{key}"
    if (root / "train" / "meta.json").exists() and (root / "val" / "meta.json").exists():
        return Store(root / "train"), Store(root / "val")
    st = prepare_split_stores(root, cfg.model, {"train": n, "val": val_n}, seed=seed, workers=workers,
                              progress=progress)
    return st["train"], st["val"]


def _cmd_train(args) -> int:
    from policies.gennav.train import TrainingError, train
    if not args.store and (args.data is None) == (args.split is None):
        raise UserError("give exactly one of --data DIR or --split train --n N")
    if args.split is not None and args.n is None:
        raise UserError("--split needs --n N")
    cfg = _cfg(args)
    if args.threads:
        import torch
        torch.set_num_threads(args.threads)
    if args.store:
        from policies.gennav.data import Store
        tr, va = Store(Path(args.store) / "train"), Store(Path(args.store) / "val")
    else:
        tr, va = prepare_stores(cfg, args.data, args.val_data, args.split, args.n, args.val_n, args.data_seed,
                                args.workers, args.cache, progress=not args.quiet)
    log_path = Path(args.out).with_suffix(".log.jsonl") if args.log is None else Path(args.log)
    log_path.parent.mkdir(parents=True, exist_ok=True)

    def log(line: str) -> None:
        with open(log_path, "a") as fh:
            fh.write(line + "\n")
    command = "sim-eval " + " ".join(sys.argv[1:]) if sys.argv and "sim-eval" in sys.argv[0] else \
        "sim-eval " + " ".join(args._argv or [])
    if args.tune_only:
        from policies.gennav.train import tune_threshold
        meta = tune_threshold(args.out, va, Path(args.cache or DEFAULT_CACHE) / "features", log=log)
        print(json.dumps({"exist_threshold": meta["exist_threshold"], "val_msIoU": meta["val"]["msIoU"],
                          "val_accuracy": meta["val"]["accuracy"]}))
        return 0
    try:
        res = train(cfg, tr, va, args.out, resume=args.resume, cache_dir=Path(args.cache or DEFAULT_CACHE) / "features",
                    progress=not args.quiet, log=log, meta={"command": command, "preset": args.preset},
                    limit_train=args.limit, epoch_samples=args.epoch_samples, init_from=args.init_from)
    except TrainingError as exc:
        raise UserError(str(exc)) from None
    if not args.no_tune and Path(args.out).exists():
        from policies.gennav.train import tune_threshold
        meta = tune_threshold(args.out, va, Path(args.cache or DEFAULT_CACHE) / "features", log=log)
        res["exist_threshold"], res["best_val_msIoU"] = meta["exist_threshold"], meta["val"]["msIoU"]
    print(json.dumps({k: v for k, v in res.items() if k != "history"}) if args.json else
          f"best val msIoU {res['best_val_msIoU']:.2f} in {res['minutes']:.1f} min -> {res['out']}")
    return 0


def add_train_parser(sub) -> None:
    t = sub.add_parser("train", help="train GENNAV on GRiN-Sim (generated or exported)")
    t.add_argument("--data", default=None, help="an exported GRiN-Sim directory (train split)")
    t.add_argument("--val-data", default=None, help="an exported validation directory (default: hold out 5%%)")
    t.add_argument("--split", default=None, help="generate: train")
    t.add_argument("--n", type=int, default=None, help="training samples to generate")
    t.add_argument("--val-n", type=int, default=1000, help="validation samples to generate (split val)")
    t.add_argument("--data-seed", type=int, default=0)
    t.add_argument("--store", default=None, help=argparseSUPPRESS())
    t.add_argument("--out", required=True, help="checkpoint path (.pt); the resumable state goes to PATH.last")
    t.add_argument("--preset", default="gennav", choices=["gennav", "gennav-paper"])
    t.add_argument("--config", default=None, help="YAML/JSON config on top of the preset (unknown keys are errors)")
    t.add_argument("--epochs", type=int, default=None)
    t.add_argument("--seed", type=int, default=None)
    t.add_argument("--max-minutes", type=float, default=None)
    t.add_argument("--limit", type=int, default=None, help="use only the first N training samples")
    t.add_argument("--epoch-samples", type=int, default=None,
                   help="samples per epoch (a seeded random subset of the training samples)")
    t.add_argument("--workers", type=int, default=2)
    t.add_argument("--threads", type=int, default=None,
                   help="torch threads (1 is faster when other processes share the cores)")
    t.add_argument("--cache", default=None, help=f"data/feature cache (default {DEFAULT_CACHE})")
    t.add_argument("--log", default=None, help="JSON-lines log (default OUT with .log.jsonl)")
    t.add_argument("--resume", action="store_true")
    t.add_argument("--init-from", default=None, help="fine-tune: start from this checkpoint (same architecture)")
    t.add_argument("--no-tune", action="store_true", help="keep the existence threshold at 0.5")
    t.add_argument("--tune-only", action="store_true",
                   help="only tune the existence threshold of the checkpoint at --out on the validation data")
    t.add_argument("--json", action="store_true")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(fn=_cmd_train, _argv=None)


def argparseSUPPRESS():
    import argparse
    return argparse.SUPPRESS


# -- bench model ----------------------------------------------------------------
def _cmd_bench_model(args) -> int:
    from policies.registry import make_policy
    args.policy = args.policy or "gennav"
    policy = make_policy(args.policy, checkpoint=args.checkpoint)
    from policies.gennav.policy import GennavPolicy, bench_model
    if not isinstance(policy, GennavPolicy):
        raise UserError(f"bench model: {args.policy!r} is not a GENNAV policy")
    res = bench_model(policy, n=args.frames if args.frames != 200 else 30, threads=args.threads)
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:32s} {v}")
    return 0


def add_bench_model(bench_parser) -> None:
    """Extend `sim-eval bench` with `model` (GENNAV speed and size)."""
    for a in bench_parser._actions:
        if a.dest == "what" and a.choices is not None and "model" not in a.choices:
            a.choices = list(a.choices) + ["model"]
    bench_parser.add_argument("--policy", default=None,
                              help="bench model: gennav | gennav-paper (default gennav); bench loop: one policy "
                                   "(default: the oracle and gennav)")
    bench_parser.add_argument("--checkpoint", default=None, help="bench model: checkpoint path")
    bench_parser.add_argument("--threads", type=int, default=2, help="bench model: torch threads")
    prev = bench_parser.get_default("fn")

    def fn(args):
        if args.what == "model":
            return _cmd_bench_model(args)
        return prev(args)
    bench_parser.set_defaults(fn=fn)


# -- text probe ----------------------------------------------------------------------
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


def add_text_probe_parser(sub) -> None:
    t = sub.add_parser("text-probe", help="linear probes: does a frozen text encoder carry slots over to the "
                                          "held-out paraphrase wording?")
    t.add_argument("--text-kind", default="minilm", choices=["minilm", "hf", "sentence-transformers", "hash"])
    t.add_argument("--text-path", default=None, help="local directory of an hf / sentence-transformers encoder")
    t.add_argument("--n", type=int, default=3000, help="training instructions per phrasing set (base, augment)")
    t.add_argument("--n-test", type=int, default=800, help="test instructions per phrasing set (base, paraphrase)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--json", action="store_true")
    t.set_defaults(fn=_cmd_text_probe)


# -- GENNAV + ablations on a split --------------------------------------------------
_CHECKPOINTS = Path(__file__).resolve().parent.parent / "policies" / "checkpoints"   # from the package, any cwd
ABLATIONS = {
    "gennav": str(_CHECKPOINTS / "gennav.pt"),
    "gennav-paper": str(_CHECKPOINTS / "gennav-paper.pt"),
}


def evaluate_gennav_suite(checkpoints: dict[str, str], split: str = "test", n: int | None = None, seed: int = 0,
                          out: str | Path = "runs/gennav-eval", quiet: bool = False,
                          baselines: tuple[str, ...] = (), threads: int | None = None) -> dict:
    """Open-loop evaluation of several GENNAV checkpoints (full model and ablations)
    and registry baselines on one generated split (generated once), with the
    harness's scoring. Returns {name: summary}."""
    from policies.gennav.policy import GennavPolicy
    from sim_eval.open_loop import EvalSample, evaluate
    from sim_eval.eval_data import split_row_id
    from envs.samples import DEFAULT_SIZES, generate_split
    n = n or DEFAULT_SIZES[split]
    samples = list(generate_split(split, n, seed=seed, workers=2))
    from envs.spec import CameraSpec

    def ev(s):
        c = s.scenario.camera
        dists = [t.get("landmark_distance_m") for t in s.annotation["targets"]]
        return EvalSample(split_row_id(s.id, seed), s.type, s.scenario.family, s.instruction, s.rgb, s.depth, s.road, s.gt_mask,
                          s.polygons, c if isinstance(c, CameraSpec) else CameraSpec(width=s.rgb.shape[1],
                                                                                      height=s.rgb.shape[0]),
                          float(min(dists)) if dists else None)
    evs = [ev(s) for s in samples]
    source = {"split": split, "n": n, "seed": seed, "resolution": None}
    results = {}
    from policies.registry import make_policy
    for name in baselines:
        results[name] = evaluate(make_policy(name), evs, Path(out) / name, resume=True, total=len(evs), quiet=quiet,
                                 source=source)
    for name, path in checkpoints.items():
        pol = GennavPolicy(checkpoint=path, preset=name if name in ("gennav", "gennav-paper") else "gennav",
                           threads=threads)
        pol.name = name
        results[name] = evaluate(pol, evs, Path(out) / name, resume=True, total=len(evs), quiet=quiet,
                                 source=source)
    (Path(out) / "table.json").write_text(json.dumps(results, indent=1, default=str))
    return results


def _cmd_gennav_eval(args) -> int:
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


def add_gennav_eval_parser(sub) -> None:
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
