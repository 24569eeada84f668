"""Training GENNAV on GRiN-Sim stores (see `policies.gennav.data`).

`train(cfg, train_store, val_store, out)`:

- text: every instruction is embedded once (on-disk cache next to the data);
  the standardisation statistics (sentence and token means/stds) are computed
  on the training instructions and stored in the model;
- LDPM: the patch rectangles fitted on the training set's landmark boxes
  (kept in the store) are stored in the model;
- frozen backbones: features of the image, the LDPM patches and (paper
  f_depth) the depth overlay are computed once and cached as float16 memmaps
  keyed by everything they depend on, so an epoch only runs the trainable part;
- AdamW (betas from the config, paper: 0.9, 0.98), linear warm-up for
  `warmup_epochs`, then constant, x`decay_factor` after `decay_at` of the
  epochs (the paper's 5/100 warm-up and x0.1 after epoch 75, scaled);
- validation msIoU (and existence accuracy) every `val_every` epochs and at
  the end, on 160x90 masks (the polygons clipped to the road as at inference);
  the best checkpoint (with `keep: last`, the last validated epoch's) is
  written to `out` (atomic), the last epoch's full state to `out` + ".last"
  for `resume=True`;
- text augmentation (`text_augment` > 0): each training instruction is read
  back (`parse_instruction`) and re-worded `text_variants` times with the
  "augment" phrasing set (seeded per sample); each epoch a sample uses one of
  its re-wordings with probability `text_augment`; the held-out paraphrase
  wording is never used;
- seeded (torch, numpy; the batch order comes from the seed and the epoch);
- a NaN/inf loss stops training with `TrainingError`, leaving the last good
  checkpoint files untouched.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from envs.errors import InputError
from policies.gennav.checkpoint import read_checkpoint, save_checkpoint
from policies.gennav.config import GennavConfig, config_to_dict
from policies.gennav.data import TYPES, VAL_MASK_SIZE, Store, overlay_depth
from policies.gennav.model import Gennav, gennav_loss
from policies.gennav.policy import select_slots
from policies.gennav.text import TextCache, make_text_encoder, pad_tokens


class TrainingError(RuntimeError):
    pass


# -- text ----------------------------------------------------------------------
def embed_store_texts(store: Store, cache: TextCache) -> tuple[list[int], list]:
    """Per-sample index into a list of unique instruction items."""
    uniq = sorted(set(store.instructions))
    items = cache.get_many(uniq)
    pos = {t: i for i, t in enumerate(uniq)}
    return [pos[t] for t in store.instructions], items


def text_stats(items: list, idx: list[int]):
    s = np.stack([items[i][0] for i in idx]).astype(np.float64)
    toks = np.concatenate([items[i][1].astype(np.float32) for i in sorted(set(idx))], 0).astype(np.float64)
    return (s.mean(0), s.std(0) + 1e-3, toks.mean(0), toks.std(0) + 1e-3)


class TextTable:
    """Padded text items; token states kept as float16 (cast per batch) so that
    tens of thousands of augmented instructions fit in memory."""

    def __init__(self, items: list, max_len: int):
        s, t, m = pad_tokens(items, max_len, dtype=np.float16)
        self.sent, self.tok, self.mask = torch.from_numpy(s), torch.from_numpy(t), torch.from_numpy(m)

    def batch(self, ids: np.ndarray) -> dict:
        ids = torch.as_tensor(ids, dtype=torch.long)
        m = self.mask[ids]
        L = int(m.sum(1).max().item()) if len(ids) else 1
        return {"sent": self.sent[ids], "tokens": self.tok[ids, :L].float(), "tmask": m[:, :L]}


def augment_texts(store: Store, n: int, variants: int, seed: int) -> list[list[str]]:
    """`variants` re-wordings ("augment" phrasing set) of each of the first `n`
    training instructions, seeded per sample; same meaning, same targets."""
    from envs.instructions import parse_instruction, render_instruction
    ann_path = store.root / "annotations.json"
    fams = [a.get("family") for a in json.loads(ann_path.read_text())] if ann_path.exists() else [None] * n
    out = []
    for i in range(n):
        try:
            rel, desc = parse_instruction(store.instructions[i])
        except ValueError as exc:
            raise TrainingError(f"text augmentation: training instruction {i} ({store.instructions[i]!r}) "
                                f"cannot be read back: {exc}") from None
        rng = np.random.default_rng([seed, 17, i])
        out.append([render_instruction(None, rel, desc, rng, "augment", fams[i]) for _ in range(variants)])
    return out


# -- frozen features ---------------------------------------------------------------
def _feature_key(cfg: GennavConfig, store: Store, name: str, n: int) -> str:
    m = cfg.model
    d = {"backbone": config_to_dict(m.backbone), "input": list(m.input_size), "n": n,
         "store": str(store.root.resolve()), "name": name}
    if name == "feat_patches":
        d.update(ldpm=config_to_dict(m.ldpm), rects=store.meta["rects"])
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


def cached_features(model: Gennav, cfg: GennavConfig, store: Store, cache_dir: Path, batch: int = 4,
                    progress: bool = True, n: int | None = None) -> dict:
    """float16 memmaps of the frozen backbone's maps for the first `n` samples of
    `store` (all by default; one cache per map, keyed by what it depends on,
    shared between configs)."""
    from tqdm import tqdm
    m = cfg.model
    names = ["feat_image"] + (["feat_overlay"] if m.depth_on and m.depth_encoder == "overlay" else []) + \
            (["feat_patches"] if m.ldpm.enabled else [])
    n = min(n or store.n, store.n)
    dirs = {k: cache_dir / f"{k}-{store.root.name}-{_feature_key(cfg, store, k, n)}" for k in names}
    pending = [k for k in names if not (dirs[k] / "done").exists()]
    # another process computing a map leaves a lock: wait for it instead of racing
    todo = [k for k in pending if not (dirs[k] / "lock").exists()]
    for k in todo:
        dirs[k].mkdir(parents=True, exist_ok=True)
        (dirs[k] / "lock").write_text(str(os.getpid()))
    if todo:
        arrs = {}
        model.eval()
        bb = model.backbone
        bar = tqdm(total=n, disable=not progress, desc=f"features {store.root.name} {','.join(todo)}",
                   unit="sample", dynamic_ncols=True)
        for i0 in range(0, n, batch):
            sl = slice(i0, min(i0 + batch, n))
            idx = np.arange(sl.start, sl.stop)
            img = store["image"][idx]
            f = {}
            with torch.no_grad():
                if "feat_image" in todo:
                    f["feat_image"] = bb(_t(img).permute(0, 3, 1, 2).float().div_(255))
                if "feat_overlay" in todo:
                    ov = np.stack([overlay_depth(im, p) for im, p in zip(img, store["depth"][idx])])
                    f["feat_overlay"] = bb(_t(ov).permute(0, 3, 1, 2).float().div_(255))
                if "feat_patches" in todo:
                    p = _t(store["patches"][idx]).permute(0, 1, 4, 2, 3).float().div_(255)
                    fp = bb(p.flatten(0, 1))
                    f["feat_patches"] = fp.view(len(idx), -1, *fp.shape[1:])
            for k in todo:
                v = f[k].half().numpy()
                if k not in arrs:
                    dirs[k].mkdir(parents=True, exist_ok=True)
                    arrs[k] = np.lib.format.open_memmap(dirs[k] / "data.npy", mode="w+", dtype=np.float16,
                                                        shape=(n, *v.shape[1:]))
                arrs[k][sl] = v
            bar.update(sl.stop - sl.start)
        bar.close()
        for k, a in arrs.items():
            a.flush()
            (dirs[k] / "done").write_text("ok")
            (dirs[k] / "lock").unlink(missing_ok=True)
    for k in pending:
        if k not in todo:
            while not (dirs[k] / "done").exists():
                time.sleep(5)
    return {k: np.lib.format.open_memmap(dirs[k] / "data.npy", mode="r") for k in names}


# -- batches ----------------------------------------------------------------------
def _t(a) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a))


def _noisy_depth(pd: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    n = rng.normal(0, 6, size=pd.shape)
    return np.clip(pd.astype(np.float32) + n, 0, 255).astype(np.uint8)


def _noisy_road(rd: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    k = np.ones((3, 3), np.uint8)
    out = np.empty_like(rd)
    for i in range(len(rd)):
        out[i] = cv2.erode(rd[i], k) if rng.random() < 0.5 else cv2.dilate(rd[i], k)
    return out


def _raw_batch(cfg: GennavConfig, store: Store, idx: np.ndarray, feats: dict | None = None,
               rng: np.random.Generator | None = None) -> dict:
    m = cfg.model
    b = {}
    if feats is None:
        img = store["image"][idx]
        b["image"] = _t(img).permute(0, 3, 1, 2).float().div_(255)
        if m.ldpm.enabled:
            b["patches"] = _t(store["patches"][idx]).permute(0, 1, 4, 2, 3).float().div_(255)
    else:
        for k, v in feats.items():
            b[k] = _t(v[idx])
    if m.depth_on:
        pd = store["depth"][idx]
        if m.depth_source == "sim-noisy" and rng is not None:
            pd = _noisy_depth(pd, rng)
        if m.depth_encoder == "overlay":
            if feats is None:
                ov = np.stack([overlay_depth(store["image"][i], p) for i, p in zip(idx, pd)])
                b["overlay"] = _t(ov).permute(0, 3, 1, 2).float().div_(255)
        else:
            b["depth"] = 1 - _t(pd)[:, None].float().div_(255)
    if m.road_on:
        rd = store["road"][idx]
        if m.road_source == "sim-noisy" and rng is not None:
            rd = _noisy_road(rd, rng)
        b["road"] = _t(rd)[:, None].float().div_(255)
    return b


def _targets(cfg: GennavConfig, store: Store, idx: np.ndarray) -> dict:
    t = {"type": _t(store["type"][idx].astype(np.int64)), "verts": _t(store["verts"][idx]),
         "n_targets": _t(store["n_targets"][idx].astype(np.int64))}
    if cfg.model.decoder == "pixel":
        w, h = cfg.model.input_size
        g = store["gt_small"][idx].astype(np.uint8)
        g = np.stack([cv2.resize(x, (w // 4, h // 4), interpolation=cv2.INTER_LINEAR)
                      for x in g]).astype(np.float32)
        t["mask"] = _t(g)[:, None]
    return t


# -- validation --------------------------------------------------------------------
def _fill(mask_hw, poly_norm) -> np.ndarray:
    h, w = mask_hw
    m = np.zeros((h, w), np.uint8)
    p = np.asarray(poly_norm, np.float64) * np.array([w, h]) * 16
    if np.all(np.isfinite(p)) and np.all(np.abs(p) < 2**27):
        cv2.fillPoly(m, [np.round(p).astype(np.int32)], 1, shift=4)
    return m


def predictions_to_masks(cfg, out: dict, road_small: np.ndarray | None,
                         threshold: float | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
    """Existence (bool per sample) and predicted masks at VAL_MASK_SIZE."""
    thr = cfg.model.exist_threshold if threshold is None else threshold
    mw, mh = VAL_MASK_SIZE
    lg = out["exist_logits"]
    p = np.exp(lg - lg.max(1, keepdims=True))
    p /= p.sum(1, keepdims=True)
    exists, masks = [], []
    for i in range(len(p)):
        if cfg.model.decoder == "pixel":
            mk = cv2.resize((out["mask_logits"][i, 0] > 0).astype(np.uint8), (mw, mh), interpolation=cv2.INTER_NEAREST)
            e = (1 - p[i, 0]) >= thr
        else:
            pres = 1 / (1 + np.exp(-out["presence_logits"][i]))
            sl = select_slots(p[i], pres, thr)
            mk = np.zeros((mh, mw), np.uint8)
            for s in sl:
                mk |= _fill((mh, mw), out["vertices"][i, s])
            e = bool(sl)
        if road_small is not None and cfg.model.clip_to_road:
            clipped = mk & road_small[i]
            mk = clipped if clipped.any() else mk
        exists.append(bool(e and mk.any()))
        masks.append(mk.astype(bool))
    return np.array(exists), masks


def msiou_rows(exists, masks, gt_masks, types, distances) -> list[dict]:
    rows = []
    for e, m, g, ty, d in zip(exists, masks, gt_masks, types, distances):
        gt_e = ty > 0
        if e and gt_e:
            inter, union = int((m & g).sum()), int((m | g).sum())
            iou = inter / union if union else 0.0
            s = [min(k * iou, 1.0) for k in range(1, 6)]
        elif not e and not gt_e:
            iou, s = 1.0, [1.0] * 5
        else:
            iou, s = 0.0, [0.0] * 5
        rows.append({"type": TYPES[int(ty)], "correct": bool(e) == bool(gt_e), "siou": float(np.mean(s)),
                     "iou": iou, "distance": float(d)})
    return rows


def summarize_rows(rows: list[dict]) -> dict:
    def block(rs):
        if not rs:
            return {"n": 0}
        return {"msIoU": 100 * float(np.mean([r["siou"] for r in rs])),
                "accuracy": 100 * float(np.mean([r["correct"] for r in rs])), "n": len(rs)}
    out = block(rows)
    out["by_type"] = {t: block([r for r in rows if r["type"] == t]) for t in TYPES}
    bins = (("0-25", 0, 25), ("25-40", 25, 40), ("40+", 40, 1e9))
    out["by_distance"] = {n: block([r for r in rows if r["type"] != "no-target" and lo <= r["distance"] < hi])
                          for n, lo, hi in bins}
    return out


def run_model(model: Gennav, cfg: GennavConfig, store: Store, texts: TextTable, tidx: np.ndarray,
              feats: dict | None, batch: int = 128) -> dict:
    model.eval()
    outs: dict[str, list] = {}
    for i0 in range(0, store.n, batch):
        idx = np.arange(i0, min(i0 + batch, store.n))
        b = _raw_batch(cfg, store, idx, feats)
        b.update(texts.batch(tidx[idx]))
        with torch.no_grad():
            o = model(b)
        for k, v in o.items():
            outs.setdefault(k, []).append(v.float().numpy())
    return {k: np.concatenate(v) for k, v in outs.items()}


def _road_small(cfg, store):
    if not cfg.model.clip_to_road:
        return None
    mw, mh = VAL_MASK_SIZE
    return np.stack([cv2.resize(r, (mw, mh), interpolation=cv2.INTER_AREA) > 127
                     for r in store["road"][:]]).astype(np.uint8)


def validate(model, cfg, store: Store, texts: TextTable, tidx, feats, out: dict | None = None,
             threshold: float | None = None, road_small=None) -> dict:
    out = out if out is not None else run_model(model, cfg, store, texts, tidx, feats)
    road_small = road_small if road_small is not None else _road_small(cfg, store)
    exists, masks = predictions_to_masks(cfg, out, road_small, threshold)
    rows = msiou_rows(exists, masks, store["gt_small"][:], store["type"][:], store["distance"][:])
    return summarize_rows(rows)


THRESHOLDS = tuple(round(x, 2) for x in np.arange(0.30, 0.86, 0.05))


def tune_threshold(ckpt: str | Path, val_store: Store, cache_dir: str | Path, log=None) -> dict:
    """Pick the existence threshold with the best validation msIoU for the checkpoint
    at `ckpt` and write it back into the checkpoint's config (and meta)."""
    import dataclasses
    from policies.gennav.checkpoint import load_checkpoint
    model, cfg, meta = load_checkpoint(ckpt)
    cache_dir = Path(cache_dir)
    enc = make_text_encoder(cfg.model.text)
    tcache = TextCache(enc, cache_dir / f"text-{enc.key()}.pt")
    va_idx, va_items = embed_store_texts(val_store, tcache)
    texts = TextTable(va_items, cfg.model.text.max_tokens)
    feats = cached_features(model, cfg, val_store, cache_dir, progress=False) if model.frozen_backbone() else None
    out = run_model(model, cfg, val_store, texts, np.asarray(va_idx), feats)
    rs = _road_small(cfg, val_store)
    scores = {t: validate(model, cfg, val_store, texts, va_idx, feats, out, t, rs) for t in THRESHOLDS}
    best_t = max(scores, key=lambda t: (scores[t]["msIoU"], -abs(t - 0.5)))
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, exist_threshold=float(best_t)))
    model.cfg = cfg.model
    meta = dict(meta, val_at_0_5=scores[0.5], val=scores[best_t], exist_threshold=float(best_t),
                threshold_sweep={str(t): round(v["msIoU"], 3) for t, v in scores.items()})
    save_checkpoint(ckpt, model, cfg, meta)
    if log:
        log(json.dumps({"tuned_threshold": best_t, "val_msIoU": scores[best_t]["msIoU"],
                        "val_msIoU_at_0.5": scores[0.5]["msIoU"]}))
    return meta


# -- schedule ------------------------------------------------------------------------
def lr_factor(step: int, steps_per_epoch: int, tc) -> float:
    e = step / max(1, steps_per_epoch)
    if tc.warmup_epochs > 0 and e < tc.warmup_epochs:
        return max(1e-3, e / tc.warmup_epochs)
    return tc.decay_factor if e >= tc.decay_at * tc.epochs else 1.0


# -- main entry ----------------------------------------------------------------------
def build_model(cfg: GennavConfig, train_store: Store, text_items, text_idx) -> Gennav:
    model = Gennav(cfg.model)
    if cfg.model.ldpm.enabled:
        rects = np.asarray(train_store.meta["rects"], np.float32)
        if len(rects) != cfg.model.ldpm.n_patches:
            raise InputError(f"store has {len(rects)} LDPM patches, config wants {cfg.model.ldpm.n_patches}")
        model.set_ldpm_rects(rects)
    if cfg.model.text.standardize:
        model.text.set_stats(*text_stats(text_items, text_idx))
    return model


def _check_store(cfg: GennavConfig, store: Store) -> None:
    m = cfg.model
    if tuple(store.meta["input_size"]) != tuple(m.input_size):
        raise InputError(f"store {store.root}: input_size {store.meta['input_size']} != config {list(m.input_size)}")
    if m.ldpm.enabled and tuple(store.meta["patch_size"]) != tuple(m.ldpm.patch_size):
        raise InputError(f"store {store.root}: patch_size {store.meta['patch_size']} != config "
                         f"{list(m.ldpm.patch_size)}")
    if store.meta["n_slots"] != m.n_slots or store.meta["n_vertices"] != m.n_vertices:
        raise InputError(f"store {store.root}: slots/vertices {store.meta['n_slots']}/{store.meta['n_vertices']} "
                         f"!= config {m.n_slots}/{m.n_vertices}")


@dataclass
class _Texts:
    """The embedded instructions of a run: rows of `train` for each training
    sample (`train_idx`) and its re-wordings (`augmented`, [sample, variant],
    None without text augmentation); rows of `val` for each validation sample."""

    train: TextTable
    val: TextTable
    train_idx: np.ndarray
    val_idx: np.ndarray
    augmented: np.ndarray | None

    def train_batch(self, idx: np.ndarray, rng: np.random.Generator, share: float) -> dict:
        """Text inputs of training samples `idx`: each one's re-wording with probability `share`."""
        tids = self.train_idx[idx]
        if self.augmented is not None:
            use = rng.random(len(idx)) < share
            pick = self.augmented[idx, rng.integers(self.augmented.shape[1], size=len(idx))]
            tids = np.where(use, pick, tids)
        return self.train.batch(tids)


def _add_augmented_texts(train_store: Store, n_train: int, tc, tcache: TextCache, items: list,
                         log) -> tuple[list, np.ndarray]:
    """`items` followed by the embedded re-wordings of the first `n_train`
    instructions, and each sample's re-wordings as rows of the result."""
    variants = augment_texts(train_store, n_train, tc.text_variants, tc.seed)
    uniq = sorted({t for vs in variants for t in vs})
    log(f"text augmentation: {len(uniq)} re-worded instructions")
    pos = {t: len(items) + j for j, t in enumerate(uniq)}
    return items + tcache.get_many(uniq), np.asarray([[pos[t] for t in vs] for vs in variants])


def _init_weights(model: Gennav, cfg: GennavConfig, init_from: str | Path, log) -> None:
    """Fine-tuning: start from a trained checkpoint of the same architecture."""
    from policies.gennav.checkpoint import load_checkpoint
    init, _, _ = load_checkpoint(init_from, expect=cfg)
    model.load_state_dict(init.state_dict(), strict=True)
    log(f"initialised from {init_from}")


def _frozen_features(model: Gennav, cfg: GennavConfig, train_store: Store, val_store: Store, cache_dir: Path,
                     progress: bool, limit_train: int | None) -> tuple[dict | None, dict | None]:
    """Cached backbone maps of the training (in RAM) and validation stores; None for a trained backbone."""
    if not model.frozen_backbone():
        return None, None
    feats_tr = cached_features(model, cfg, train_store, cache_dir, progress=progress, n=limit_train)
    feats_va = cached_features(model, cfg, val_store, cache_dir, progress=progress)
    if feats_tr:   # load into RAM: memmap gathers are slow
        feats_tr = {k: np.asarray(v) for k, v in feats_tr.items()}
    return feats_tr, feats_va


class _InMemory:
    """A store whose arrays a training epoch reads are held in RAM (the rest read through)."""

    def __init__(self, store: Store, keys):
        self.meta, self.root, self.n = store.meta, store.root, store.n
        self._store = store
        self._arrays = {k: np.asarray(store[k]) for k in keys}

    def __getitem__(self, k):
        return self._arrays[k] if k in self._arrays else self._store[k]


def _in_memory(store: Store, frozen: bool) -> _InMemory:
    """The arrays a batch reads: targets, and the inputs the backbone features do not replace."""
    inputs = ("depth", "road") if frozen else ("image", "patches", "depth", "road")
    return _InMemory(store, ("type", "verts", "n_targets") + inputs)


@dataclass
class _Run:
    """Everything a training epoch uses."""

    cfg: GennavConfig
    model: Gennav
    data: _InMemory
    texts: _Texts
    feats: dict | None
    params: list
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LambdaLR
    n_train: int
    per_epoch: int
    steps_per_epoch: int


def _optimizer(model: Gennav, tc, steps_per_epoch: int):
    """The trainable parameters, AdamW over them and the learning-rate schedule (lr_factor)."""
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=tc.lr, betas=tuple(tc.betas), weight_decay=tc.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, steps_per_epoch, tc))
    return params, opt, sched


def _resume(run: _Run, last: Path, log) -> tuple[int, float, list]:
    """Load the full state saved after the last epoch: (next epoch, best val msIoU, history)."""
    blob = read_checkpoint(last, weights_only=False)
    if blob.get("config") != config_to_dict(run.cfg):
        raise InputError(f"{last}: was trained with another config; remove it or use the same --config")
    run.model.load_state_dict(blob["full_state"], strict=True)
    run.opt.load_state_dict(blob["optimizer"])
    run.sched.load_state_dict(blob["scheduler"])
    start_epoch = blob["epoch"] + 1
    log(f"resumed from {last} at epoch {start_epoch}")
    return start_epoch, blob["best"], blob["history"]


def _train_epoch(run: _Run, epoch: int, best: float, progress: bool, out: Path, last: Path) -> float:
    """One epoch over a seeded permutation of the training samples; returns the smoothed loss."""
    from tqdm import tqdm
    cfg, tc = run.cfg, run.cfg.train
    run.model.train()
    rng = np.random.default_rng([tc.seed, epoch])
    perm = rng.permutation(run.n_train)[:run.per_epoch]
    text_rng = np.random.default_rng([tc.seed, epoch, 29])
    bar = tqdm(range(run.steps_per_epoch), disable=not progress, desc=f"epoch {epoch + 1}/{tc.epochs}",
               unit="batch", dynamic_ncols=True, leave=False)
    smoothed = 0.0
    for bi in bar:
        idx = perm[bi * tc.batch_size:(bi + 1) * tc.batch_size]
        b = _raw_batch(cfg, run.data, idx, run.feats, rng)
        b.update(run.texts.train_batch(idx, text_rng, tc.text_augment))
        tgt = _targets(cfg, run.data, idx)
        loss, _ = gennav_loss(run.model(b), tgt, cfg.model, tc)
        if not torch.isfinite(loss):
            raise TrainingError(f"loss is {loss.item()} at epoch {epoch + 1} batch {bi + 1}: training stopped; "
                                f"the last good checkpoints are kept ({out}, {last})")
        run.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(run.params, tc.grad_clip)
        run.opt.step()
        run.sched.step()
        smoothed = 0.9 * smoothed + 0.1 * loss.item() if bi else loss.item()
        bar.set_postfix(loss=f"{smoothed:.3f}", val_msIoU=f"{best:.1f}" if best >= 0 else "-")
    bar.close()
    return smoothed


def _validate_and_keep_best(run: _Run, val_store: Store, feats_va: dict | None, rec: dict, best: float, out: Path,
                            meta: dict | None) -> float:
    """Validate into `rec`; write the checkpoint to `out` if it beats `best` (or always, with
    `train.keep` "last"); returns the new best (the saved epoch's msIoU with "last")."""
    rec["val"] = v = validate(run.model, run.cfg, val_store, run.texts.val, run.texts.val_idx, feats_va)
    if v["msIoU"] <= best and run.cfg.train.keep == "best":
        return best
    save_checkpoint(out, run.model, run.cfg, {**(meta or {}), "epoch": rec["epoch"], "val": v,
                                              "train_minutes": rec["minutes"], "n_train": run.n_train})
    rec["saved"] = True
    return v["msIoU"]


def _log_epoch(rec: dict, best: float, epochs: int, progress: bool, log) -> None:
    log(json.dumps({k: (v if k != "val" else {"msIoU": v["msIoU"], "accuracy": v["accuracy"]})
                    for k, v in rec.items()}))
    if progress:
        from tqdm import tqdm
        vs = f" val msIoU {rec['val']['msIoU']:.2f} acc {rec['val']['accuracy']:.2f}" if "val" in rec else ""
        tqdm.write(f"epoch {rec['epoch']}/{epochs} loss {rec['loss']:.4f}{vs} (best {best:.2f})")


def _save_last(run: _Run, last: Path, epoch: int, best: float, history: list) -> None:
    """The full state after `epoch` (weights, optimizer, schedule, best, history), for resume=True."""
    save_checkpoint(last, run.model, run.cfg, {"epoch": epoch + 1},
                    extra={"full_state": run.model.state_dict(), "optimizer": run.opt.state_dict(),
                           "scheduler": run.sched.state_dict(), "epoch": epoch, "best": best, "history": history})


def train(cfg: GennavConfig, train_store: Store, val_store: Store, out: str | Path, resume: bool = False,
          cache_dir: str | Path | None = None, progress: bool = True, log=None, meta: dict | None = None,
          limit_train: int | None = None, epoch_samples: int | None = None,
          init_from: str | Path | None = None) -> dict:
    """Train GENNAV (module docstring); returns the best validation msIoU, the history and the time taken."""
    tc = cfg.train
    out = Path(out)
    last = out.with_name(out.name + ".last")
    cache_dir = Path(cache_dir or train_store.root.parent / "cache")
    cache_dir.mkdir(parents=True, exist_ok=True)
    _check_store(cfg, train_store)
    _check_store(cfg, val_store)
    torch.manual_seed(tc.seed)
    np.random.seed(tc.seed)
    log = log or (lambda s: None)

    # data and feature preparation
    enc = make_text_encoder(cfg.model.text)
    tcache = TextCache(enc, cache_dir / f"text-{enc.key()}.pt")
    tr_idx, tr_items = embed_store_texts(train_store, tcache)
    va_idx, va_items = embed_store_texts(val_store, tcache)
    n_train = min(train_store.n, limit_train or train_store.n)
    model = build_model(cfg, train_store, tr_items, list(tr_idx))   # text statistics: the instructions as given
    aug_idx = None
    if tc.text_augment > 0:
        tr_items, aug_idx = _add_augmented_texts(train_store, n_train, tc, tcache, tr_items, log)
    tcache.save()
    texts = _Texts(TextTable(tr_items, cfg.model.text.max_tokens), TextTable(va_items, cfg.model.text.max_tokens),
                   np.asarray(tr_idx), np.asarray(va_idx), aug_idx)
    if init_from is not None:
        _init_weights(model, cfg, init_from, log)
    feats_tr, feats_va = _frozen_features(model, cfg, train_store, val_store, cache_dir, progress, limit_train)

    # training
    t_start = time.time()   # the time budget counts training, not data/feature preparation
    per_epoch = min(n_train, epoch_samples or n_train)
    spe = max(1, per_epoch // tc.batch_size)
    params, opt, sched = _optimizer(model, tc, spe)
    run = _Run(cfg, model, _in_memory(train_store, model.frozen_backbone()), texts, feats_tr, params, opt, sched,
               n_train, per_epoch, spe)
    start_epoch, best, history = _resume(run, last, log) if resume and last.exists() else (0, -1.0, [])
    stopped = None
    for epoch in range(start_epoch, tc.epochs):
        loss = _train_epoch(run, epoch, best, progress, out, last)
        minutes = (time.time() - t_start) / 60
        rec = {"epoch": epoch + 1, "loss": loss, "lr": sched.get_last_lr()[0], "minutes": minutes}
        over_time = tc.max_minutes is not None and minutes > tc.max_minutes
        if (epoch + 1) % tc.val_every == 0 or epoch + 1 == tc.epochs or over_time:
            best = _validate_and_keep_best(run, val_store, feats_va, rec, best, out, meta)
        history.append(rec)
        _log_epoch(rec, best, tc.epochs, progress, log)
        _save_last(run, last, epoch, best, history)
        if over_time:
            stopped = f"max_minutes {tc.max_minutes} reached after epoch {epoch + 1}"
            break
    return {"best_val_msIoU": best, "history": history, "minutes": (time.time() - t_start) / 60,
            "stopped": stopped, "out": str(out)}
