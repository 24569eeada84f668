"""The text probe: labelled instructions, probes that read what the encoder carries, the CLI."""
import numpy as np
import pytest

from envs.instructions import parse_instruction
from policies.gennav.config import TextConfig
from policies.gennav.text import make_text_encoder
from policies.gennav.text_probe import SLOTS, probe_instructions, run_text_probe
from sim_eval.cli import main


@pytest.mark.parametrize("phrasing", ["base", "augment", "paraphrase"])
def test_probe_instructions_carry_their_slot_labels(phrasing):
    for text, slots in probe_instructions(60, phrasing, np.random.default_rng(1)):
        relation, d = parse_instruction(text)
        assert (relation, d.category) == (slots["relation"], slots["category"]), text
        assert (d.color or "none", d.side or "none") == (slots["color"], slots["side"]), text
        assert all(slots[k] in v for k, v in SLOTS.items())


def test_a_bag_of_words_encoder_reads_base_wording_but_not_unseen_words():
    """Hashed words share nothing with unseen synonyms: categories are read on base wording
    and lost on paraphrases (where every category word is new); same seed, same figures."""
    enc = make_text_encoder(TextConfig(kind="hash", dim=64))
    r = run_text_probe(enc, n_train=300, n_test=100, seed=0)
    acc = r["accuracy"]
    assert set(acc) == set(SLOTS) and r["n_train"] == 600
    assert acc["category"]["base"] >= 90 and acc["category"]["paraphrase"] <= 50
    assert acc["relation"]["base"] >= 70
    assert run_text_probe(enc, n_train=300, n_test=100, seed=0) == r


def test_text_probe_cli_rejects_bad_input(capsys, tmp_path):
    assert main(["text-probe", "--n", "3"]) == 2
    assert main(["text-probe", "--text-kind", "hf", "--text-path", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "--n 3" in err and "not a directory" in err and "Traceback" not in err
    assert main(["text-probe", "--text-kind", "hash", "--n", "20", "--n-test", "5", "--json"]) == 0
    assert '"accuracy"' in capsys.readouterr().out
