"""How much of the held-out paraphrase wording a frozen text encoder carries over.

Linear probes read an instruction's slots (category, colour, side, relation)
from the encoder's features (sentence vector and mean token state, z-scored on
the training set). They are trained on base and augment wording and scored on
fresh base wording and on the `paraphrase` wording of the test-paraphrase
split. A slot the probes read on base wording but not on paraphrases is one
no model on this encoder can be expected to ground from paraphrases: this is
the check to run on a candidate encoder (`model.text.kind=hf`) before
training GENNAV on it. `sim-eval text-probe` runs it.
"""
from __future__ import annotations

import numpy as np

from envs.errors import InputError
from envs.fastrng import pick
from envs.instructions import Descriptor, render_instruction
from envs.vocab import CATEGORIES, COLORS, RELATIONS, SIDES

SLOTS = {"category": tuple(CATEGORIES), "color": ("none",) + tuple(COLORS),
         "side": ("none",) + tuple(SIDES), "relation": tuple(RELATIONS)}


def probe_instructions(n: int, phrasing: str, rng: np.random.Generator) -> list[tuple[str, dict]]:
    """`n` instructions of one phrasing set with their slot labels (colour in 60%,
    side in 50% of them; "none" when absent)."""
    out = []
    for _ in range(n):
        slots = {"category": pick(rng, CATEGORIES),
                 "color": pick(rng, COLORS) if rng.random() < 0.6 else "none",
                 "side": pick(rng, SIDES) if rng.random() < 0.5 else "none",
                 "relation": pick(rng, RELATIONS)}
        d = Descriptor(slots["category"], None if slots["color"] == "none" else slots["color"],
                       None if slots["side"] == "none" else slots["side"])
        family = "parking" if rng.random() < 0.5 else "curbside"
        out.append((render_instruction(None, slots["relation"], d, rng, phrasing, family), slots))
    return out


def features(encoder, texts: list[str]) -> np.ndarray:
    """Sentence vector and mean token state side by side: (N, 2D)."""
    sents, toks = [], []
    for i in range(0, len(texts), 128):
        s, t = encoder.encode(texts[i:i + 128])
        sents.append(s)
        toks.extend(x.astype(np.float32).mean(0) for x in t)
    return np.concatenate([np.concatenate(sents), np.stack(toks)], 1).astype(np.float32)


def linear_probe(x_train: np.ndarray, y_train: np.ndarray, n_classes: int, steps: int = 300,
                 seed: int = 0):
    """A softmax-regression probe (AdamW, full batch); returns predict(x) -> labels."""
    import torch
    g = torch.Generator().manual_seed(seed)
    lin = torch.nn.Linear(x_train.shape[1], n_classes)
    with torch.no_grad():
        lin.weight.copy_(torch.randn(lin.weight.shape, generator=g) * 0.01)
        lin.bias.zero_()
    opt = torch.optim.AdamW(lin.parameters(), lr=1e-2, weight_decay=0.01)
    x, y = torch.from_numpy(x_train), torch.from_numpy(np.asarray(y_train, np.int64))
    for _ in range(steps):
        opt.zero_grad()
        torch.nn.functional.cross_entropy(lin(x), y).backward()
        opt.step()

    def predict(xs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return lin(torch.from_numpy(xs)).argmax(1).numpy()
    return predict


def run_text_probe(encoder, n_train: int = 3000, n_test: int = 800, seed: int = 0) -> dict:
    """Per slot, probe accuracy (%) on base and on paraphrase wording."""
    if n_train < 10 or n_test < 1:
        raise InputError(f"text probe sizes n_train={n_train}, n_test={n_test}; allowed: n_train >= 10, n_test >= 1")
    rng = np.random.default_rng(seed)
    train = probe_instructions(n_train, "base", rng) + probe_instructions(n_train, "augment", rng)
    tests = {"base": probe_instructions(n_test, "base", rng), "paraphrase": probe_instructions(n_test, "paraphrase", rng)}
    x_train = features(encoder, [t for t, _ in train])
    mu, sd = x_train.mean(0), x_train.std(0) + 1e-6
    x_train = (x_train - mu) / sd
    x_tests = {k: (features(encoder, [t for t, _ in v]) - mu) / sd for k, v in tests.items()}
    result = {}
    for slot, vocab in SLOTS.items():
        predict = linear_probe(x_train, np.array([vocab.index(s[slot]) for _, s in train]), len(vocab), seed=seed)
        result[slot] = {k: round(100.0 * float(np.mean(predict(x_tests[k]) ==
                                                       np.array([vocab.index(s[slot]) for _, s in v]))), 1)
                        for k, v in tests.items()}
    return {"encoder": encoder.key(), "n_train": 2 * n_train, "n_test": n_test, "seed": seed, "accuracy": result}
