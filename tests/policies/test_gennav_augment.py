"""Stress augmentation of GENNAV training samples (sim_eval.gennav_augment):
deterministic per seed and index, only the RGB changes (GT, depth and road
untouched), off by default, and part of the store (and so feature) cache key."""
import json

import numpy as np
import pytest

from envs.config import ConfigError
from envs.samples import generate_split
from policies.gennav.checkpoint import checkpoint_config, read_checkpoint
from policies.gennav.config import AugmentStressConfig, config_from_dict, config_with_overrides, preset
from policies.gennav.policy import default_checkpoint
from sim_eval.cli import main
from sim_eval.gennav import prepare_stores
from sim_eval.gennav_augment import CLEAN, POOLS, augment_rgb, augment_samples, condition_for

AUG = AugmentStressConfig(share=0.7, conditions="default", seed=0)


@pytest.fixture(scope="module")
def samples():
    return list(generate_split("train", 6, seed=0))


def test_conditions_are_deterministic_per_seed_and_index_and_cover_the_share():
    a = [condition_for(i, AUG) for i in range(2000)]
    assert a == [condition_for(i, AugmentStressConfig(seed=0)) for i in range(2000)]
    other = [condition_for(i, AugmentStressConfig(seed=1)) for i in range(2000)]
    assert a != other
    clean = sum(c is None for c in a) / len(a)
    assert 0.25 < clean < 0.35                                   # share 0.7 stressed
    assert {c.name for c in a if c is not None} == {c.name for c in POOLS["default"]}
    assert "camera_crash" not in {c.name for c in POOLS["default"]}
    assert all(condition_for(i, AugmentStressConfig(share=0.0)) is None for i in range(200))
    assert all(condition_for(i, AugmentStressConfig(share=1.0)) is not None for i in range(200))
    assert all(condition_for(i, None) is None for i in range(10))
    assert {c.name for i in range(500) if (c := condition_for(i, AugmentStressConfig(conditions="appearance")))} \
        == {"dusk", "night", "fog", "rain", "sun_glare"}


def test_only_the_rgb_changes_and_the_same_seed_gives_the_same_frames(samples):
    keep = [(s.rgb.copy(), s.depth.copy(), s.road.copy(), s.gt_mask.copy(), json.dumps(s.annotation))
            for s in samples]
    labels, labels2 = [], []
    out = list(augment_samples(samples, AugmentStressConfig(share=1.0), labels))
    out2 = list(augment_samples(samples, AugmentStressConfig(share=1.0), labels2))
    assert labels == labels2 and CLEAN not in labels
    for s, o, o2, (rgb, depth, road, gt, ann) in zip(samples, out, out2, keep):
        assert np.array_equal(s.rgb, rgb)                        # the input is never written
        assert not np.array_equal(o.rgb, rgb) and np.array_equal(o.rgb, o2.rgb)
        assert o.rgb.shape == rgb.shape and o.rgb.dtype == np.uint8
        assert np.array_equal(o.depth, depth) and np.array_equal(o.road, road) and np.array_equal(o.gt_mask, gt)
        assert json.dumps(o.annotation) == ann and o.index == s.index
    s = samples[0]
    assert augment_rgb(s.rgb, s.depth, s.road, 0, AugmentStressConfig(share=0.0))[0] is s.rgb


def test_off_by_default_and_old_checkpoint_configs_still_load():
    assert preset("gennav").data.augment_stress is None
    assert preset("gennav-paper").data.augment_stress is None
    blob = read_checkpoint(default_checkpoint("gennav"))
    assert "data" not in blob["config"]                          # made before the switch existed
    assert checkpoint_config(blob, "gennav.pt").data.augment_stress is None
    cfg = config_from_dict({"data": {"augment_stress": {"share": 0.5}}}, base="gennav")
    assert cfg.data.augment_stress == AugmentStressConfig(share=0.5)
    with pytest.raises(ConfigError, match=r"data\.augment_stress\.shares"):
        config_from_dict({"data": {"augment_stress": {"shares": 0.5}}}, base="gennav")
    with pytest.raises(ConfigError, match=r"data\.augment_stress\.share"):
        config_from_dict({"data": {"augment_stress": {"share": 1.5}}}, base="gennav")
    with pytest.raises(ConfigError, match=r"data\.augment_stress\.conditions"):
        config_from_dict({"data": {"augment_stress": {"conditions": "typos"}}}, base="gennav")
    assert config_with_overrides("gennav", "policies/gennav/configs/finetune-augment.json").data.augment_stress \
        == AugmentStressConfig(share=0.7, conditions="default", seed=0)


def test_store_key_differs_and_the_store_holds_the_stressed_rgb_only(tmp_path):
    clean_cfg = preset("gennav")
    aug_cfg = config_from_dict({"data": {"augment_stress": {"share": 1.0}}}, base="gennav")
    tr0, va0 = prepare_stores(clean_cfg, split="train", n=3, val_n=2, workers=1, cache=tmp_path, progress=False)
    tr1, va1 = prepare_stores(aug_cfg, split="train", n=3, val_n=2, workers=1, cache=tmp_path, progress=False)
    assert tr0.root != tr1.root and tr0.root.parent != tr1.root.parent
    assert not np.array_equal(tr0["image"][:], tr1["image"][:])
    assert not np.array_equal(tr0["patches"][:], tr1["patches"][:])
    for k in ("depth", "road", "verts", "n_targets", "type", "gt_small"):
        assert np.array_equal(tr0[k][:], tr1[k][:]), k
    assert np.array_equal(va0["image"][:], va1["image"][:])      # validation stays clean
    labels = json.loads((tr1.root / "augment.json").read_text())
    assert len(labels) == 3 and CLEAN not in labels
    assert not (tr0.root / "augment.json").exists()
    again, _ = prepare_stores(aug_cfg, split="train", n=3, val_n=2, workers=1, cache=tmp_path, progress=False)
    assert again.root == tr1.root                                 # reused from the cache


def test_cli_flag_sets_the_config_and_rejects_a_bad_share(capsys):
    import argparse

    from sim_eval.cli.train import _add_train, _cfg
    p = argparse.ArgumentParser()
    _add_train(p.add_subparsers())
    args = p.parse_args(["train", "--out", "x.pt", "--augment-stress"])
    assert _cfg(args).data.augment_stress == AugmentStressConfig(share=0.7)
    args = p.parse_args(["train", "--out", "x.pt", "--augment-stress", "0.4"])
    assert _cfg(args).data.augment_stress.share == 0.4
    assert _cfg(p.parse_args(["train", "--out", "x.pt"])).data.augment_stress is None
    with pytest.raises(SystemExit) as e:
        main(["train", "--split", "train", "--n", "4", "--out", "x.pt", "--augment-stress", "2"])
    assert e.value.code == 2 and "expected a share 0-1" in capsys.readouterr().err


def test_the_shipped_augmented_checkpoint_loads_by_name():
    from policies.registry import make_policy
    p = make_policy("gennav-aug")
    assert p.name == "gennav-aug" and p.checkpoint.endswith("gennav-aug.pt")
    assert p.cfg.data.augment_stress == AugmentStressConfig(share=0.7, conditions="default", seed=0)
    meta = json.loads(default_checkpoint("gennav-aug").with_suffix(".json").read_text())
    assert meta["command"].startswith("sim-eval train ") and "finetune-augment.json" in meta["command"]
