"""GENNAV checkpoints: save/load round trip gives identical outputs; every bad
checkpoint fails with one line naming the file and the problem."""
import numpy as np
import pytest
import torch

from policies.gennav.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from policies.gennav.config import config_to_dict
from policies.gennav.model import Gennav
from policies.gennav.testing import synthetic_sample, tiny_config


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)   # small tensors: 1 thread is faster, and immune to busy cores
    yield
    torch.set_num_threads(n)



def _batch(cfg, B=2, seed=1):
    g = torch.Generator().manual_seed(seed)
    m = cfg.model
    w, h = m.input_size
    pw, ph = m.ldpm.patch_size
    return {"image": torch.rand(B, 3, h, w, generator=g), "depth": torch.rand(B, 1, h, w, generator=g),
            "road": torch.rand(B, 1, h, w, generator=g), "patches": torch.rand(B, 2, 3, ph, pw, generator=g),
            "sent": torch.randn(B, 32, generator=g), "tokens": torch.randn(B, 4, 32, generator=g),
            "tmask": torch.ones(B, 4, dtype=torch.bool)}


def _net(tmp_path):
    torch.manual_seed(0)
    cfg = tiny_config()
    net = Gennav(cfg.model)
    net.set_ldpm_rects(np.array([[0, 0.2, 0.5, 0.8], [0.5, 0.2, 1, 0.8]], np.float32))
    net.text.set_stats(np.full(32, 0.1), np.full(32, 2.0), np.zeros(32), np.ones(32))
    net.train()
    with torch.no_grad():
        for _ in range(3):
            net(_batch(cfg, 4, seed=5))
    return cfg, net.eval()


def test_round_trip_identical_outputs(tmp_path):
    cfg, net = _net(tmp_path)
    p = save_checkpoint(tmp_path / "m.pt", net, cfg, {"val": {"msIoU": 1.0}})
    net2, cfg2, meta = load_checkpoint(p)
    assert config_to_dict(cfg2) == config_to_dict(cfg) and meta["val"]["msIoU"] == 1.0
    b = _batch(cfg)
    with torch.no_grad():
        o1, o2 = net(b), net2(b)
    for k in o1:
        assert torch.equal(o1[k], o2[k]), k
    assert torch.equal(net2.ldpm_rects, net.ldpm_rects)


def test_policy_round_trip_identical_predictions(tmp_path):
    from envs.spec import CameraSpec
    from policies.base import Observation
    from policies.gennav.policy import GennavPolicy
    cfg, net = _net(tmp_path)
    p = save_checkpoint(tmp_path / "m.pt", net, cfg)
    a = GennavPolicy(model=net, cfg=cfg)
    b = GennavPolicy(checkpoint=p)
    s = synthetic_sample(3)
    o = Observation(s["annotation"]["instruction"], s["rgb"], CameraSpec(width=128, height=64), s["depth"], s["road"])
    pa, pb = a.predict(o), b.predict(o)
    assert pa.exist_prob == pb.exist_prob
    assert len(pa.polygons) == len(pb.polygons)
    for x, y in zip(pa.polygons, pb.polygons):
        assert np.array_equal(x, y)


def test_exist_threshold_option_moves_the_decision(tmp_path):
    """`exist_threshold` (a policy option) replaces the checkpoint's tuned threshold: the same raw p(target)
    maps to 0.5 at the given threshold, so a lower one says "a target" at least as often."""
    from envs.spec import CameraSpec
    from policies.base import Observation
    from policies.gennav.policy import GennavPolicy
    from policies.registry import PolicyError, make_policy
    cfg, net = _net(tmp_path)
    p = save_checkpoint(tmp_path / "m.pt", net, cfg)
    probs = {}
    for t in (0.02, None, 0.98):
        pol = GennavPolicy(checkpoint=p, exist_threshold=t)
        assert pol.cfg.model.exist_threshold == (cfg.model.exist_threshold if t is None else t)
        s = synthetic_sample(3)
        o = Observation(s["annotation"]["instruction"], s["rgb"], CameraSpec(width=128, height=64), s["depth"],
                        s["road"])
        probs[t] = pol.predict(o).exist_prob
    assert probs[0.02] > probs[None] > probs[0.98]
    with pytest.raises(PolicyError, match="exist_threshold"):
        make_policy("gennav", exist_threshold=1.5)


def _one_line(exc, path):
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_missing_file(tmp_path):
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(tmp_path / "nope.pt")
    assert "not found" in _one_line(e, tmp_path / "nope.pt")


def test_truncated_file(tmp_path):
    cfg, net = _net(tmp_path)
    p = save_checkpoint(tmp_path / "m.pt", net, cfg)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(p)
    assert "unreadable" in _one_line(e, p)


def test_garbage_and_foreign_files(tmp_path):
    g = tmp_path / "g.pt"
    g.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(g)
    _one_line(e, g)
    f = tmp_path / "f.pt"
    torch.save({"weights": torch.zeros(3)}, f)
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(f)
    assert "not a GENNAV checkpoint" in _one_line(e, f)


def test_wrong_version_and_bad_config(tmp_path):
    cfg, net = _net(tmp_path)
    p = save_checkpoint(tmp_path / "m.pt", net, cfg)
    blob = torch.load(p, weights_only=True)
    blob["version"] = 99
    torch.save(blob, tmp_path / "v.pt")
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(tmp_path / "v.pt")
    assert "version 99" in _one_line(e, tmp_path / "v.pt")
    blob["version"] = 1
    blob["config"]["model"]["warp_drive"] = True
    torch.save(blob, tmp_path / "c.pt")
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(tmp_path / "c.pt")
    assert "warp_drive" in _one_line(e, tmp_path / "c.pt")


def test_wrong_architecture(tmp_path):
    cfg, net = _net(tmp_path)
    p = save_checkpoint(tmp_path / "m.pt", net, cfg)
    blob = torch.load(p, weights_only=True)
    blob["config"]["model"]["dim"] = 24          # weights are for dim 16
    torch.save(blob, tmp_path / "a.pt")
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(tmp_path / "a.pt")
    assert "do not match the architecture" in _one_line(e, tmp_path / "a.pt")
    blob["config"]["model"]["dim"] = 16
    blob["config"]["model"]["ldpm"]["enabled"] = False   # extra LDPM weights
    torch.save(blob, tmp_path / "b.pt")
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(tmp_path / "b.pt")
    assert "unexpected" in _one_line(e, tmp_path / "b.pt")


def test_config_mismatch_with_expected(tmp_path):
    cfg, net = _net(tmp_path)
    p = save_checkpoint(tmp_path / "m.pt", net, cfg)
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(p, expect=tiny_config({"decoder": "pixel"}))
    assert "config mismatch at model.decoder" in _one_line(e, p)


def test_policy_factory_reports_bad_checkpoint(tmp_path):
    from policies.registry import make_policy
    with pytest.raises(CheckpointError, match="not found"):
        make_policy("gennav", checkpoint=str(tmp_path / "x.pt"))
