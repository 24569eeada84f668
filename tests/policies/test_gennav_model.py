"""GENNAV network: output shapes for every switch combination, loss, matching,
an overfit check on 8 synthetic samples, LDPM, config strictness."""
import itertools

import numpy as np
import pytest
import torch

from envs.config import ConfigError
from policies.gennav.config import config_from_dict, preset
from policies.gennav.ldpm import crop_patches, fit_patches, paste
from policies.gennav.model import Gennav, gennav_loss, match_slots
from policies.gennav.testing import tiny_config


def _batch(cfg, B=3, L=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    m = cfg.model
    w, h = m.input_size
    pw, ph = m.ldpm.patch_size
    return {"image": torch.rand(B, 3, h, w, generator=g), "overlay": torch.rand(B, 3, h, w, generator=g),
            "depth": torch.rand(B, 1, h, w, generator=g), "road": (torch.rand(B, 1, h, w, generator=g) > .5).float(),
            "patches": torch.rand(B, m.ldpm.n_patches, 3, ph, pw, generator=g),
            "sent": torch.randn(B, m.text.dim, generator=g), "tokens": torch.randn(B, L, m.text.dim, generator=g),
            "tmask": torch.ones(B, L, dtype=torch.bool)}


COMBOS = list(itertools.product([True, False], [True, False], [True, False], ["polygon", "pixel"]))


@pytest.mark.parametrize("ldpm,depth,road,decoder", COMBOS)
def test_output_shapes_every_switch(ldpm, depth, road, decoder):
    cfg = tiny_config({"ldpm": {"enabled": ldpm}, "use_depth": depth, "use_road": road, "decoder": decoder})
    net = Gennav(cfg.model).eval()
    with torch.no_grad():
        out = net(_batch(cfg))
    assert out["exist_logits"].shape == (3, 3)
    if decoder == "polygon":
        assert out["vertices"].shape == (3, 2, 4, 2)
        assert out["presence_logits"].shape == (3, 2)
    else:
        assert out["mask_logits"].shape == (3, 1, 8, 16)
    assert all(torch.isfinite(v).all() for v in out.values())
    assert (net.f_ldp is not None) == ldpm and (net.f_depth is not None) == depth and (net.f_road is not None) == road


@pytest.mark.parametrize("variant", [{"head": "flatten"}, {"depth_encoder": "overlay"}, {"film": False},
                                     {"text": {"tokens": False}}, {"depth_source": "none"}, {"road_source": "none"}])
def test_output_shapes_other_switches(variant):
    cfg = tiny_config(variant)
    net = Gennav(cfg.model).eval()
    with torch.no_grad():
        out = net(_batch(cfg))
    assert out["vertices"].shape == (3, 2, 4, 2)


def test_loss_is_finite_and_backprops():
    cfg = tiny_config()
    net = Gennav(cfg.model)
    out = net(_batch(cfg))
    tgt = {"type": torch.tensor([0, 1, 2]), "verts": torch.rand(3, 2, 4, 2), "n_targets": torch.tensor([0, 1, 2])}
    loss, parts = gennav_loss(out, tgt, cfg.model, cfg.train)
    loss.backward()
    assert torch.isfinite(loss) and set(parts) == {"ce", "l1", "pres"}


def test_matching_picks_the_cheapest_permutation():
    pred = torch.tensor([[[[0.9, 0.9]] * 4, [[0.1, 0.1]] * 4, [[0.5, 0.5]] * 4]])
    tgt = torch.tensor([[[[0.1, 0.1]] * 4, [[0.9, 0.9]] * 4, [[0, 0]] * 4]])
    slot_of = match_slots(pred, tgt, torch.tensor([2]))
    assert slot_of[0, :2].tolist() == [1, 0]


@pytest.fixture(autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)   # small tensors: 1 thread is faster, and immune to busy cores
    yield
    torch.set_num_threads(n)


def test_overfit_eight_samples(tmp_path, one_thread):
    from policies.gennav.testing import synthetic_store
    from policies.gennav.train import TextTable, _raw_batch, _targets, embed_store_texts, build_model
    from policies.gennav.text import TextCache, make_text_encoder
    torch.manual_seed(0)
    cfg = tiny_config({"backbone": {"widths": [16, 16, 24, 32]}, "dim": 32})
    st = synthetic_store(tmp_path / "s", 8, cfg)
    cache = TextCache(make_text_encoder(cfg.model.text))
    idx, items = embed_store_texts(st, cache)
    net = build_model(cfg, st, items, idx)
    tt = TextTable(items, 64)
    allidx = np.arange(8)
    b = _raw_batch(cfg, st, allidx)
    b.update(tt.batch(np.asarray(idx)))
    tgt = _targets(cfg, st, allidx)
    opt = torch.optim.AdamW(net.parameters(), 5e-3)
    losses = []
    for _ in range(150):
        net.train()
        loss, _ = gennav_loss(net(b), tgt, cfg.model, cfg.train)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]
    net.eval()
    with torch.no_grad():
        out = net(b)
    assert out["exist_logits"].argmax(1).tolist() == tgt["type"].tolist()
    has = tgt["n_targets"] > 0
    err = (out["vertices"][has][:, :1] - tgt["verts"][has][:, :1]).abs()
    # the matched slot: min over slots of the error to the first target
    per_slot = (out["vertices"][has] - tgt["verts"][has][:, :1]).abs().mean((-1, -2)).min(1).values
    assert float(per_slot.max()) < 0.05, (err, per_slot)


def test_ldpm_fit_places_patches_on_clusters():
    rng = np.random.default_rng(0)
    a = np.c_[rng.uniform(0.1, 0.2, 50), rng.uniform(0.45, 0.5, 50)]
    b = np.c_[rng.uniform(0.7, 0.8, 50), rng.uniform(0.45, 0.5, 50)]
    c = np.r_[a, b]
    boxes = np.c_[c, c + 0.03]
    rects = fit_patches(boxes, 2, aspect=2.0, image_aspect=16 / 9)
    assert rects.shape == (2, 4)
    cx, cy = c[:, 0] + 0.015, c[:, 1] + 0.015
    inside = np.zeros(len(c), bool)
    for x0, y0, x1, y1 in rects:
        inside |= (cx >= x0) & (cx <= x1) & (cy >= y0) & (cy <= y1)
    assert inside.mean() >= 0.9
    assert rects[0, 2] < 0.5 < rects[1, 0]          # one patch per cluster, left to right
    assert np.all((rects >= 0) & (rects <= 1))
    img = rng.integers(0, 255, (90, 160, 3), dtype=np.uint8)
    assert crop_patches(img, rects, (32, 16)).shape == (2, 16, 32, 3)
    f = torch.ones(1, 2, 4, 2, 4)
    out = paste(f, torch.as_tensor(rects), (9, 16))
    assert out.shape == (1, 4, 9, 16) and float(out.max()) <= 1.0 + 1e-6


def test_config_rejects_unknown_keys_and_bad_values():
    with pytest.raises(ConfigError, match="model.bogus"):
        config_from_dict({"model": {"bogus": 1}})
    with pytest.raises(ConfigError, match="decoder"):
        config_from_dict({"model": {"decoder": "mesh"}})
    with pytest.raises(ConfigError, match="input_size"):
        config_from_dict({"model": {"input_size": [100, 50]}})
    with pytest.raises(ConfigError, match="path"):
        config_from_dict({"model": {"backbone": {"kind": "hf"}}})
    assert preset("gennav").model.backbone.kind == "effnet-lite0"
    assert preset("gennav-paper").model.depth_encoder == "overlay"
    with pytest.raises(ConfigError, match="preset"):
        config_from_dict({"preset": "nope"})
