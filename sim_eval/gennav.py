"""GENNAV on the harness's data (what `sim-eval train` and `sim-eval gennav-eval`
call): the training feature stores, built once from an exported or generated
split and reused from a cache; a training run with its threshold tuning; and
the open-loop evaluation of GENNAV checkpoints (full model and ablations)
beside registry baselines on one generated split.

Here rather than in policies/gennav/ because it reads exported datasets and
scores with the harness (sim_eval.dataset, sim_eval.open_loop), and policies do
not import the harness."""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from sim_eval.errors import UserError
from sim_eval.gennav_augment import augment_samples, store_key_part

DEFAULT_CACHE = Path(os.environ.get("SIM_EVAL_CACHE", Path.home() / ".cache" / "sim-eval")) / "gennav"

_CHECKPOINTS = Path(__file__).resolve().parent.parent / "policies" / "checkpoints"   # from the package, any cwd
ABLATIONS = {
    "gennav": str(_CHECKPOINTS / "gennav.pt"),
    "gennav-paper": str(_CHECKPOINTS / "gennav-paper.pt"),
}


def _store_key(cfg, what: dict) -> str:
    m = cfg.model
    d = {"input": list(m.input_size), "patch": list(m.ldpm.patch_size), "k": m.ldpm.n_patches,
         "slots": m.n_slots, "nv": m.n_vertices, **what}
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:10]


def prepare_stores(cfg, data=None, val_data=None, split=None, n=None, val_n=1000, seed=0, workers=2,
                   cache=None, progress=True):
    """(train store, val store) for `sim-eval train`, built once and reused from the cache.
    With `cfg.data.augment_stress` the training store holds stressed RGB
    (sim_eval.gennav_augment; part of the cache key); the validation store stays clean."""
    import itertools

    from policies.gennav.data import Store, build_store, fit_rects_from_samples, prepare_split_stores
    cache = Path(cache or DEFAULT_CACHE)
    aug = cfg.data.augment_stress
    if data is not None:
        from sim_eval.dataset import load_dataset
        ds = load_dataset(data)
        key = _store_key(cfg, {"data": str(Path(data).resolve()), "n": len(ds),
                               "val": str(Path(val_data).resolve()) if val_data else None, **store_key_part(aug)})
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
        labels: list = []
        if aug is not None:   # the first n_tr items are the training part; the held-out rest stays clean
            items = itertools.chain(augment_samples(itertools.islice(items, n_tr), aug, labels), items)
        tr = build_store(root / "train", items, n_tr, cfg.model, rects, seed, progress)
        if aug is not None:
            _write_labels(root / "train", labels)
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
                           "generator": generator_fingerprint(), **store_key_part(aug)})
    root = cache / f"gen-{key}"
    if (root / "train" / "meta.json").exists() and (root / "val" / "meta.json").exists():
        return Store(root / "train"), Store(root / "val")
    labels: list = []
    transforms = {"train": lambda gen: augment_samples(gen, aug, labels)} if aug is not None else None
    st = prepare_split_stores(root, cfg.model, {"train": n, "val": val_n}, seed=seed, workers=workers,
                              progress=progress, transforms=transforms)
    if aug is not None:
        _write_labels(root / "train", labels)
    return st["train"], st["val"]


def _write_labels(store_root: Path, labels: list) -> None:
    """The stress condition of each stored training sample (`clean` or NAME:SEVERITY), for inspection."""
    (Path(store_root) / "augment.json").write_text(json.dumps(labels))


def open_stores(root) -> tuple:
    """(train store, val store) already built under `root` (its train/ and val/)."""
    from policies.gennav.data import Store
    return Store(Path(root) / "train"), Store(Path(root) / "val")


def line_logger(path):
    """A log function appending each line to the JSON-lines file at `path` (its directory made)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def log(line: str) -> None:
        with open(path, "a") as fh:
            fh.write(line + "\n")
    return log


def tune_only(out, val_store, cache=None, log=None) -> dict:
    """Tune the existence threshold of the checkpoint at `out` on `val_store`."""
    from policies.gennav.train import tune_threshold
    meta = tune_threshold(out, val_store, Path(cache or DEFAULT_CACHE) / "features", log=log)
    return {"exist_threshold": meta["exist_threshold"], "val_msIoU": meta["val"]["msIoU"],
            "val_accuracy": meta["val"]["accuracy"]}


def train_and_tune(cfg, train_store, val_store, out, *, resume=False, cache=None, progress=True, log=None,
                   meta=None, limit_train=None, epoch_samples=None, init_from=None, tune=True) -> dict:
    """Train GENNAV into `out`, then (with `tune`) tune its existence threshold on the
    validation store. A training that cannot go on is a UserError."""
    from policies.gennav.train import TrainingError, train, tune_threshold
    features = Path(cache or DEFAULT_CACHE) / "features"
    try:
        res = train(cfg, train_store, val_store, out, resume=resume, cache_dir=features, progress=progress,
                    log=log, meta=meta, limit_train=limit_train, epoch_samples=epoch_samples, init_from=init_from)
    except TrainingError as exc:
        raise UserError(str(exc)) from None
    if tune and Path(out).exists():
        tuned = tune_threshold(out, val_store, features, log=log)
        res["exist_threshold"], res["best_val_msIoU"] = tuned["exist_threshold"], tuned["val"]["msIoU"]
    return res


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
