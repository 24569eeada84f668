"""GENNAV (the paper's model) for the simulator: config, model, text encoder,
backbones, LDPM, training, checkpoints and the `GennavPolicy`.

Importing this package imports no torch; `lazy_factory(preset)` gives a
registry factory that loads the policy (and its shipped checkpoint) on call.
"""
from __future__ import annotations


def lazy_factory(preset: str):
    def make(checkpoint: str | None = None, **kw):
        from policies.gennav.policy import make_gennav
        return make_gennav(checkpoint, preset, **kw)
    return make
