"""The GENNAV network (paper section 4) with switchable parts.

Modules, as in the paper:

- h_inst: the instruction feature. The sentence embedding is standardised
  (z-scored with training-set statistics kept in the model: MiniLM puts
  "... on the left" and "... on the right" at cosine 0.99, z-scoring spreads
  the dimensions that differ) and passed through an MLP; with
  `text.tokens=true` learned queries also attention-pool the token states
  (side, colour and category words get their own evidence) and the two are fused.
- LDPM: K patches placed where landmarks are dense (`ldpm.py`), each encoded by
  the backbone + its own CNN (f_ldp), integrated into the global grid: h_ldp.
- VLSiM: f_vis(image), f_depth(image overlaid with pseudo-depth), f_road(road
  mask); h_mm = h_inst * (f_vis + f_depth) * (f_road + f_depth).
  Ablations drop a term: without f_depth h_mm = h_inst * f_vis * f_road; without
  f_road the second factor is f_depth alone (and 1 if both are off).
- ExPo: h_cmm = h_ldp * h_inst + h_mm; a head over [h_cmm; f_road] gives the
  3-way existence logits (no / single / multi target) and, per polygon slot,
  a presence logit and `n_vertices` vertices (normalised image coordinates,
  clockwise from the top-left). `head="attn"`: each slot attends over the grid
  (its soft-argmax is the polygon's anchor, an MLP of the attended features the
  vertex offsets); `head="flatten"`: the paper's literal MLP on the flattened map.
  `decoder="pixel"` (ablation iv) replaces the polygon slots with an upsampling
  mask decoder (stride 4).

Loss: CE(existence) + lambda_pt * L1(matched vertices) + presence BCE (slots
matched to targets by the minimum-L1 permutation); pixel decoder: BCE + dice.

A forward takes a dict of tensors (see `Gennav.forward`). Frozen backbones'
features may be passed precomputed (`feat_image`, `feat_overlay`,
`feat_patches`) so training can cache them.
"""
from __future__ import annotations

import itertools

import torch
import torch.nn as nn
import torch.nn.functional as F

from policies.gennav.backbones import FiLM, conv_bn, make_backbone
from policies.gennav.config import ModelConfig
from policies.gennav.ldpm import default_rects, paste


def _coords(h: int, w: int, ref: torch.Tensor) -> torch.Tensor:
    ys = (torch.arange(h, dtype=ref.dtype, device=ref.device) + 0.5) / h
    xs = (torch.arange(w, dtype=ref.dtype, device=ref.device) + 0.5) / w
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy])     # (2, h, w): x, y in [0, 1]


class TextModule(nn.Module):
    def __init__(self, text_dim: int, dim: int, tokens: bool, n_queries: int):
        super().__init__()
        self.tokens = tokens
        self.register_buffer("s_mean", torch.zeros(text_dim))
        self.register_buffer("s_std", torch.ones(text_dim))
        self.register_buffer("t_mean", torch.zeros(text_dim))
        self.register_buffer("t_std", torch.ones(text_dim))
        self.sent = nn.Sequential(nn.Linear(text_dim, 2 * dim), nn.ReLU(inplace=True), nn.Linear(2 * dim, dim))
        if tokens:
            self.tok = nn.Linear(text_dim, dim)
            self.queries = nn.Parameter(torch.randn(n_queries, dim) / dim ** 0.5)
            self.qcond = nn.Linear(dim, n_queries * dim)
            self.fuse = nn.Sequential(nn.Linear(dim * (1 + n_queries), 2 * dim), nn.ReLU(inplace=True),
                                      nn.Linear(2 * dim, dim))
        self.dim = dim

    def set_stats(self, s_mean, s_std, t_mean, t_std) -> None:
        for name, v in (("s_mean", s_mean), ("s_std", s_std), ("t_mean", t_mean), ("t_std", t_std)):
            getattr(self, name).copy_(torch.as_tensor(v, dtype=torch.float32))

    def forward(self, sent: torch.Tensor, tokens: torch.Tensor | None, tmask: torch.Tensor | None) -> torch.Tensor:
        s = self.sent((sent - self.s_mean) / self.s_std)
        if not self.tokens:
            return s
        t = self.tok((tokens - self.t_mean) / self.t_std)                # (B, L, dim)
        q = self.queries[None] + self.qcond(s).view(s.shape[0], -1, self.dim)   # (B, Q, dim)
        att = torch.einsum("bqd,bld->bql", q, t) / self.dim ** 0.5
        att = att.masked_fill(~tmask[:, None, :], -1e4).softmax(-1)
        pooled = torch.einsum("bql,bld->bqd", att, t).flatten(1)
        return self.fuse(torch.cat([s, pooled], 1)) + s


def _adapter(cin: int, dim: int) -> nn.Sequential:
    """The CNN after the backbone (paper: 'DINOv2 followed by a CNN')."""
    return nn.Sequential(conv_bn(cin, dim), nn.Conv2d(dim, dim, 1), nn.BatchNorm2d(dim))


class MapCNN(nn.Module):
    """A one-channel map (road mask for f_road, inverse depth for f_depth='map')
    down to the stride-16 grid."""

    def __init__(self, dim: int):
        super().__init__()
        self.net = nn.Sequential(conv_bn(1, 8, 2), conv_bn(8, 16, 2), conv_bn(16, 32, 2), conv_bn(32, dim, 2),
                                 nn.Conv2d(dim, dim, 1), nn.BatchNorm2d(dim))

    def forward(self, m: torch.Tensor) -> torch.Tensor:
        return self.net(m * 2 - 1)


RoadCNN = MapCNN


class FilmTower(nn.Module):
    def __init__(self, cin: int, d: int, film: bool):
        super().__init__()
        self.bn = nn.BatchNorm2d(cin)
        self.c1, self.c2 = conv_bn(cin, d), conv_bn(d, d)
        self.films = nn.ModuleList([FiLM(d, d), FiLM(d, d)]) if film else None

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        x = self.c1(self.bn(x))
        if self.films is not None:
            x = self.films[0](x, cond)
        x = self.c2(x)
        if self.films is not None:
            x = self.films[1](x, cond)
        return x


class Gennav(nn.Module):
    def __init__(self, cfg: ModelConfig, build_backbone: bool = True):
        super().__init__()
        self.cfg = cfg
        d = cfg.dim
        self.text = TextModule(cfg.text.dim, d, cfg.text.tokens, cfg.text.n_queries)
        film = cfg.film and cfg.backbone.kind == "smallcnn"
        self.backbone = make_backbone(cfg.backbone, d if film else None) if build_backbone else None
        cb = self.backbone.out_channels if self.backbone is not None else _known_channels(cfg)
        self.f_vis = _adapter(cb, d)
        if not cfg.depth_on:
            self.f_depth = None
        else:
            self.f_depth = _adapter(cb, d) if cfg.depth_encoder == "overlay" else MapCNN(d)
        self.f_road = RoadCNN(d) if cfg.road_on else None
        if cfg.ldpm.enabled:
            self.f_ldp = _adapter(cb, d)
            self.register_buffer("ldpm_rects", torch.as_tensor(default_rects(cfg.ldpm.n_patches)))
        else:
            self.f_ldp = None
        cin = d * (2 if cfg.road_on else 1) + 2
        self.tower = FilmTower(cin, d, cfg.film)
        self.exist = nn.Sequential(nn.Linear(3 * d, d), nn.ReLU(inplace=True), nn.Dropout(cfg.dropout),
                                   nn.Linear(d, 3))
        S, nv = cfg.n_slots, cfg.n_vertices
        w, h = cfg.input_size
        self.grid_hw = (h // 16, w // 16)
        if cfg.decoder == "polygon":
            if cfg.head == "attn":
                self.slot_att = nn.Conv2d(d, S, 1)
                self.slot_emb = nn.Parameter(torch.randn(S, d) * 0.1)
                self.slot_mlp = nn.Sequential(nn.Linear(2 * d + 2, 2 * d), nn.ReLU(inplace=True),
                                              nn.Linear(2 * d, 1 + 2 * nv))
                nn.init.normal_(self.slot_mlp[-1].weight, std=1e-3)
                nn.init.zeros_(self.slot_mlp[-1].bias)
            else:
                gh, gw = self.grid_hw
                self.reduce = conv_bn(d, 16, k=1)
                self.flat_mlp = nn.Sequential(nn.Linear(16 * gh * gw + d, 4 * d), nn.ReLU(inplace=True),
                                              nn.Dropout(cfg.dropout), nn.Linear(4 * d, S * (1 + 2 * nv)))
        else:
            self.pix = nn.Sequential(nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
                                     conv_bn(d, d // 2),
                                     nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
                                     conv_bn(d // 2, d // 4), nn.Conv2d(d // 4, 1, 1))

    # -- parts -----------------------------------------------------------
    def set_ldpm_rects(self, rects) -> None:
        if self.f_ldp is not None:
            self.ldpm_rects.copy_(torch.as_tensor(rects, dtype=torch.float32))

    def frozen_backbone(self) -> bool:
        return self.backbone is not None and getattr(self.backbone, "frozen", False)

    def backbone_features(self, batch: dict, cond: torch.Tensor | None = None) -> dict:
        """Backbone maps of the image, the depth overlay and the LDPM patches."""
        out = {}
        bb = self.backbone
        out["feat_image"] = bb(batch["image"], cond)
        if self.f_depth is not None and self.cfg.depth_encoder == "overlay":
            out["feat_overlay"] = bb(batch["overlay"], cond)
        if self.f_ldp is not None:
            p = batch["patches"]
            B, K = p.shape[:2]
            c = cond.repeat_interleave(K, 0) if cond is not None else None
            f = bb(p.flatten(0, 1), c)
            out["feat_patches"] = f.view(B, K, *f.shape[1:])
        return out

    def forward(self, batch: dict) -> dict:
        """batch: image (B,3,H,W) in [0,1]; overlay (B,3,H,W) if f_depth on the overlay,
        depth (B,1,H,W) inverse depth in [0,1] if f_depth on the map; road (B,1,H,W)
        if f_road; patches (B,K,3,ph,pw) if LDPM; sent (B,D); tokens (B,L,D) and tmask
        (B,L) if text.tokens. Frozen-backbone features may replace image/overlay/patches."""
        cfg = self.cfg
        h_inst = self.text(batch["sent"], batch.get("tokens"), batch.get("tmask"))
        if "feat_image" in batch:
            feats = batch
        else:
            cond = h_inst if (cfg.film and cfg.backbone.kind == "smallcnn") else None
            feats = self.backbone_features(batch, cond)
        gh, gw = self.grid_hw
        fi = feats["feat_image"].float()
        if tuple(fi.shape[-2:]) != (gh, gw):
            raise ValueError(f"backbone grid {tuple(fi.shape[-2:])} != expected {(gh, gw)}")
        hi = h_inst[:, :, None, None]
        f_vis = self.f_vis(fi)
        if self.f_depth is None:
            f_depth = None
        elif cfg.depth_encoder == "overlay":
            f_depth = self.f_depth(feats["feat_overlay"].float())
        else:
            f_depth = self.f_depth(batch["depth"])
        f_road = self.f_road(batch["road"]) if self.f_road is not None else None
        a = f_vis if f_depth is None else f_vis + f_depth
        if f_road is not None and f_depth is not None:
            b = f_road + f_depth
        else:
            b = f_road if f_road is not None else f_depth
        h_mm = hi * a * (b if b is not None else 1.0)
        if self.f_ldp is not None:
            fp = feats["feat_patches"].float()
            B, K = fp.shape[:2]
            fl = self.f_ldp(fp.flatten(0, 1))
            h_ldp = paste(fl.view(B, K, *fl.shape[1:]), self.ldpm_rects, (gh, gw))
            h_cmm = h_ldp * hi + h_mm
        else:
            h_cmm = h_mm
        x = [h_cmm] + ([f_road] if f_road is not None else [])
        coords = _coords(gh, gw, h_cmm)
        x = torch.cat(x + [coords[None].expand(h_cmm.shape[0], -1, -1, -1)], 1)
        t = self.tower(x, h_inst)
        g = torch.cat([t.amax((2, 3)), t.mean((2, 3)), h_inst], 1)
        out = {"exist_logits": self.exist(g)}
        S, nv = cfg.n_slots, cfg.n_vertices
        if cfg.decoder == "pixel":
            out["mask_logits"] = self.pix(t)
            return out
        if cfg.head == "attn":
            att = self.slot_att(t).flatten(2).softmax(-1)                     # (B, S, hw)
            tf = t.flatten(2)                                                # (B, d, hw)
            pooled = torch.einsum("bsn,bdn->bsd", att, tf)
            anchor = torch.einsum("bsn,cn->bsc", att, coords.flatten(1))      # (B, S, 2)
            z = torch.cat([pooled, h_inst[:, None].expand(-1, S, -1) + self.slot_emb[None], anchor], -1)
            o = self.slot_mlp(z)
            out["presence_logits"] = o[..., 0]
            out["vertices"] = anchor[:, :, None, :] + o[..., 1:].view(-1, S, nv, 2)
            out["anchor"] = anchor
        else:
            r = self.reduce(t).flatten(1)
            o = self.flat_mlp(torch.cat([r, h_inst], 1)).view(-1, S, 1 + 2 * nv)
            out["presence_logits"] = o[..., 0]
            out["vertices"] = 0.5 + o[..., 1:].view(-1, S, nv, 2)
        return out


def _known_channels(cfg: ModelConfig) -> int:
    if cfg.backbone.kind == "smallcnn":
        return cfg.backbone.widths[-1]
    if cfg.backbone.kind == "effnet-lite0":
        return 112
    if cfg.backbone.out_channels:
        return cfg.backbone.out_channels
    raise ValueError("backbone channels unknown: set model.backbone.out_channels")


# -- loss -------------------------------------------------------------------
_PERMS: dict[int, torch.Tensor] = {}


def _perms(S: int) -> torch.Tensor:
    if S not in _PERMS:
        _PERMS[S] = torch.tensor(list(itertools.permutations(range(S))), dtype=torch.long)
    return _PERMS[S]


def match_slots(pred_v: torch.Tensor, tgt_v: torch.Tensor, n_tgt: torch.Tensor) -> torch.Tensor:
    """For each sample, the slot assigned to each target (B, S) minimising the total
    vertex L1 (brute force over slot permutations; targets beyond n_tgt are free)."""
    B, S = pred_v.shape[:2]
    cost = (pred_v[:, :, None] - tgt_v[:, None]).abs().mean((-1, -2))   # (B, S_pred, S_tgt)
    P = _perms(S).to(pred_v.device)                                       # (P, S)
    valid = (torch.arange(S, device=pred_v.device)[None] < n_tgt[:, None]).float()   # (B, S_tgt)
    # perm p assigns target t to slot P[p, t]
    idx = P[None].expand(B, -1, -1)                                        # (B, P, S)
    ct = torch.stack([cost[:, :, t].gather(1, idx[:, :, t]) for t in range(S)], -1)   # (B, P, S)
    tot = (ct * valid[:, None]).sum(-1)
    best = tot.argmin(1)
    return P[best]                                                         # (B, S): slot of target t


def gennav_loss(out: dict, tgt: dict, cfg, tcfg) -> tuple[torch.Tensor, dict]:
    """tgt: type (B,) in {0,1,2}; verts (B,S,nv,2); n_targets (B,); mask (B,1,h,w) for pixel."""
    ce = F.cross_entropy(out["exist_logits"], tgt["type"])
    parts = {"ce": ce.detach()}
    loss = ce
    has = (tgt["type"] > 0).float()
    if cfg.decoder == "pixel":
        m = tgt["mask"]
        lg = out["mask_logits"]
        if m.shape[-2:] != lg.shape[-2:]:
            m = F.interpolate(m, size=lg.shape[-2:], mode="area")
        bce = (F.binary_cross_entropy_with_logits(lg, m, reduction="none").mean((1, 2, 3)) * has).sum() / has.sum().clamp(min=1)
        p = lg.sigmoid()
        dice = 1 - (2 * (p * m).sum((1, 2, 3)) + 1) / (p.sum((1, 2, 3)) + m.sum((1, 2, 3)) + 1)
        dice = (dice * has).sum() / has.sum().clamp(min=1)
        loss = loss + tcfg.lambda_mask * (bce * 5 + dice)
        parts["mask"] = (bce + dice).detach()
        return loss, parts
    pv, tv, n = out["vertices"], tgt["verts"], tgt["n_targets"]
    B, S = pv.shape[:2]
    with torch.no_grad():
        slot_of = match_slots(pv.detach(), tv, n)                         # (B, S) slot for target t
    valid = (torch.arange(S, device=pv.device)[None] < n[:, None]).float()
    matched = pv.gather(1, slot_of[:, :, None, None].expand(-1, -1, *pv.shape[2:]))   # (B, S_tgt, nv, 2)
    l1 = ((matched - tv).abs().sum((-1, -2)) * valid).sum(1) / valid.sum(1).clamp(min=1)
    l1 = (l1 * has).sum() / has.sum().clamp(min=1)
    pres_t = torch.zeros(B, S, device=pv.device)
    pres_t.scatter_(1, slot_of, valid)
    pres = F.binary_cross_entropy_with_logits(out["presence_logits"], pres_t, reduction="none").mean(1)
    pres = (pres * has).sum() / has.sum().clamp(min=1)
    loss = loss + tcfg.lambda_pt * l1 + tcfg.lambda_presence * pres
    parts.update(l1=l1.detach(), pres=pres.detach())
    return loss, parts
