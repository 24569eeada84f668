"""Instruction perturbations: deterministic, stronger with severity."""
import numpy as np
import pytest

from sim_eval.stress.text import ADJACENT, PERTURBATIONS, char_edit_rate, perturb_instruction

TEXTS = ["Just drop me off right behind a green van on the right.",
         "Stop in the spot ahead of blue cone on the left.",
         "Find a place to park the car in the space behind a cyclist wearing white on the right side.",
         "Alright, stop for a moment beside the red car on the left side now."]


@pytest.mark.parametrize("name", sorted(PERTURBATIONS))
def test_perturbation_grows_with_severity_and_is_deterministic(name):
    rates = []
    for s in range(1, 6):
        outs = [perturb_instruction(t, name, s, seed) for t in TEXTS for seed in range(10)]
        again = [perturb_instruction(t, name, s, seed) for t in TEXTS for seed in range(10)]
        assert outs == again
        rates.append(np.mean([char_edit_rate(t, o) for t, o in zip([t for t in TEXTS for _ in range(10)], outs)]))
    assert rates[0] > 0
    assert all(a < b for a, b in zip(rates, rates[1:])), f"{name}: {rates}"


def test_typos_use_adjacent_keys():
    assert "g" in ADJACENT["f"] and "d" in ADJACENT["f"] and "p" not in ADJACENT["f"]
