"""The GENNAV config's closed-loop approach switch (data.approach) and the shipped gennav-cl.pt."""
import hashlib
import json

import pytest

import policies.gennav.train as T
from envs.config import ConfigError
from policies.gennav.checkpoint import checkpoint_config, load_checkpoint, read_checkpoint
from policies.gennav.config import APPROACH_SUITES, ApproachConfig, config_from_dict, config_to_dict, preset
from policies.gennav.policy import default_checkpoint
from policies.gennav.testing import synthetic_store, tiny_config
from policies.registry import make_policy
from sim_eval.suites import SUITES, TEST_DRAWS


def test_off_by_default_and_old_checkpoints_load_unchanged():
    assert preset("gennav").data.approach is None and preset("gennav-paper").data.approach is None
    blob = read_checkpoint("policies/checkpoints/gennav.pt")
    assert checkpoint_config(blob, "gennav.pt").data.approach is None


def test_strict_fields_and_ranges():
    cfg = config_from_dict({"data": {"approach": {"n": 10, "suites": ["parking-reach"]}}}, base="gennav")
    assert cfg.data.approach == ApproachConfig(n=10, suites=("parking-reach",))
    assert config_from_dict(config_to_dict(cfg)) == cfg
    for bad, where in [({"frames": 3}, "data.approach.frames"), ({"n": 0}, "data.approach.n"),
                       ({"keep": 0}, "data.approach.keep"), ({"suites": ["smoke"]}, "data.approach.suites"),
                       ({"suites": []}, "data.approach.suites"), ({"draw_start": 3}, "data.approach.draw_start")]:
        with pytest.raises(ConfigError, match=where.replace(".", r"\.")):
            config_from_dict({"data": {"approach": bad}}, base="gennav")


def test_suites_are_builders_and_draws_stay_clear_of_dev_and_test():
    assert set(APPROACH_SUITES) <= set(SUITES)
    for d in [*TEST_DRAWS, 0, 9]:
        with pytest.raises(ConfigError):
            ApproachConfig(draw_start=d)._validate("data.approach")


def test_the_shipped_approach_checkpoint_loads_by_name():
    p = make_policy("gennav-cl")
    assert p.name == "gennav-cl" and p.checkpoint.endswith("gennav-cl.pt")
    assert p.cfg.data.approach == ApproachConfig(n=8000, suites=("core", "parking-reach"), draw_start=5000,
                                                 mine_with="policies/checkpoints/gennav.pt")
    path = default_checkpoint("gennav-cl")
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["command"].startswith("sim-eval train ") and "--approach-n 8000" in meta["command"]
    assert "finetune-approach-mined.json" in meta["command"] and meta["command"] == p.meta["command"]
    assert meta["mix"]["approach_share"] == 0.5 and meta["mix"]["key"]["view"] == "native"
    assert meta["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert meta["exist_threshold"] == p.cfg.model.exist_threshold


@pytest.mark.parametrize("keep, epoch", [("best", 1), ("last", 3)])
def test_keep_last_writes_the_last_validated_epoch(keep, epoch, tmp_path, monkeypatch):
    tr, va = synthetic_store(tmp_path / "train", 8, tiny_config()), synthetic_store(tmp_path / "val", 4, tiny_config(),
                                                                                     seed=1)
    scores = iter([50.0, 40.0, 30.0])      # validation gets worse every epoch
    monkeypatch.setattr(T, "validate", lambda *a, **k: {"msIoU": next(scores), "accuracy": 50.0})
    r = T.train(tiny_config(train={"epochs": 3, "val_every": 1, "keep": keep}), tr, va, tmp_path / "m.pt",
                progress=False)
    _, _, meta = load_checkpoint(tmp_path / "m.pt")
    assert meta["epoch"] == epoch and r["best_val_msIoU"] == {1: 50.0, 3: 30.0}[epoch]
    with pytest.raises(ConfigError, match=r"train\.keep"):
        config_from_dict({"train": {"keep": "first"}}, base="gennav")
