import numpy as np

from envs.layout import random_layout
from envs.sample_layout import fast_random_layout


def test_fast_random_layout_equals_the_reference_layout():
    for family in ("curbside", "parking"):
        for seed in range(40):
            a = random_layout(family, np.random.default_rng([seed, 1]))
            b = fast_random_layout(family, np.random.default_rng([seed, 1]))
            assert a == b
