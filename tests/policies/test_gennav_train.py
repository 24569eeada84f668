"""GENNAV training loop on a tiny synthetic store: best checkpoint written,
resumable, NaN stops training and keeps the last good checkpoint; CLI errors."""
import json

import pytest
import torch

from policies.gennav.checkpoint import load_checkpoint
from policies.gennav.testing import synthetic_store, tiny_config
from policies.gennav.train import TrainingError, lr_factor, train


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)   # small tensors: 1 thread is faster, and immune to busy cores
    yield
    torch.set_num_threads(n)



@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    d = tmp_path_factory.mktemp("stores")
    cfg = tiny_config()
    return synthetic_store(d / "train", 16, cfg), synthetic_store(d / "val", 8, cfg, seed=1)


def test_train_writes_best_and_resumes(tmp_path, stores):
    tr, va = stores
    cfg = tiny_config(train={"epochs": 2})
    r = train(cfg, tr, va, tmp_path / "m.pt", progress=False)
    assert len(r["history"]) == 2 and (tmp_path / "m.pt").exists() and (tmp_path / "m.pt.last").exists()
    model, c, meta = load_checkpoint(tmp_path / "m.pt")
    assert "val" in meta and 0 <= meta["val"]["msIoU"] <= 100
    cfg3 = tiny_config(train={"epochs": 3})
    with pytest.raises(ValueError, match="another config"):
        train(cfg3, tr, va, tmp_path / "m.pt", resume=True, progress=False)
    r2 = train(cfg, tr, va, tmp_path / "m.pt", resume=True, progress=False)
    assert len(r2["history"]) == 2      # nothing left to do: resumed after the last epoch


def test_nan_loss_stops_and_keeps_checkpoint(tmp_path, stores, monkeypatch):
    tr, va = stores
    cfg = tiny_config(train={"epochs": 3})
    import policies.gennav.train as T
    real = T.gennav_loss
    calls = {"n": 0}

    def bad(*a, **k):
        calls["n"] += 1
        loss, parts = real(*a, **k)
        return (loss * float("nan"), parts) if calls["n"] > 4 else (loss, parts)
    monkeypatch.setattr(T, "gennav_loss", bad)
    with pytest.raises(TrainingError, match="loss is nan"):
        train(cfg, tr, va, tmp_path / "m.pt", progress=False)
    load_checkpoint(tmp_path / "m.pt")   # the last good one is intact


def test_schedule_warmup_and_decay():
    tc = tiny_config(train={"epochs": 100, "warmup_epochs": 5, "decay_at": 0.75}).train
    assert lr_factor(0, 10, tc) < 0.01 and lr_factor(25, 10, tc) == pytest.approx(0.5)
    assert lr_factor(100, 10, tc) == 1.0 and lr_factor(760, 10, tc) == pytest.approx(0.1)


def test_cli_train_user_errors(tmp_path, capsys):
    from sim_eval.cli import main
    assert main(["train", "--out", str(tmp_path / "m.pt")]) == 2
    assert "exactly one of" in capsys.readouterr().err
    bad = tmp_path / "c.json"
    bad.write_text(json.dumps({"model": {"nope": 1}}))
    assert main(["train", "--split", "train", "--n", "4", "--config", str(bad), "--out", str(tmp_path / "m.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert "model.nope" in err and str(bad) in err and "\n" not in err
    assert main(["bench", "model", "--checkpoint", str(tmp_path / "none.pt"), "--json"]) == 2
    assert "not found" in capsys.readouterr().err


def test_text_augmentation_rewords_each_instruction_and_trains(tmp_path, stores):
    """Re-wordings keep the relation and descriptor (the targets stay right), use
    the augment set, are seeded, and a training run with them goes through."""
    from envs.instructions import parse_instruction
    from policies.gennav.train import augment_texts
    tr, va = stores
    v1 = augment_texts(tr, tr.n, 3, seed=0)
    assert v1 == augment_texts(tr, tr.n, 3, seed=0) and v1 != augment_texts(tr, tr.n, 3, seed=1)
    for text, variants in zip(tr.instructions, v1):
        assert len(variants) == 3
        for v in variants:
            assert parse_instruction(v) == parse_instruction(text), (text, v)
    assert len({v for vs in v1 for v in vs} - set(tr.instructions)) > tr.n   # really re-worded
    cfg = tiny_config(train={"epochs": 1, "text_augment": 0.5})
    r = train(cfg, tr, va, tmp_path / "aug.pt", progress=False)
    assert r["history"][0]["loss"] > 0 and (tmp_path / "aug.pt").exists()
