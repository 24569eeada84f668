"""Policy registry: an explicit object mapping names to factories (no
import-time side effects). `make_policy(name, checkpoint=..., **options)`."""
from __future__ import annotations

from typing import Callable

from policies.base import Policy

Factory = Callable[..., Policy]


class PolicyRegistry:
    def __init__(self):
        self._factories: dict[str, tuple[Factory, str]] = {}

    def register(self, name: str, factory: Factory, help: str = "") -> None:
        if name in self._factories:
            raise ValueError(f"policy {name!r} is already registered")
        self._factories[name] = (factory, help)

    def names(self) -> list[str]:
        return list(self._factories)

    def describe(self) -> dict[str, str]:
        return {k: h for k, (_, h) in self._factories.items()}

    def make(self, name: str, checkpoint: str | None = None, **options) -> Policy:
        if name not in self._factories:
            raise ValueError(f"unknown policy {name!r}; known: {', '.join(self._factories)}")
        factory, _ = self._factories[name]
        if checkpoint is not None:
            options["checkpoint"] = checkpoint
        try:
            return factory(**options)
        except TypeError as exc:
            raise ValueError(f"policy {name!r}: bad options {sorted(options)}: {exc}") from None


def _baseline(cls_name: str) -> Factory:
    def make(checkpoint: str | None = None, **kw):
        from policies import baselines
        if checkpoint is not None:
            raise ValueError(f"this baseline takes no checkpoint (got {checkpoint})")
        return getattr(baselines, cls_name)(**kw)
    return make


def _mllm(checkpoint: str | None = None, **kw) -> Policy:
    from policies.mllm import make_mllm
    return make_mllm(checkpoint, **kw)


def default_registry() -> PolicyRegistry:
    reg = PolicyRegistry()
    reg.register("oracle", _baseline("OraclePolicy"), "ground-truth polygons (reads GT): the upper bound")
    reg.register("no-target", _baseline("NoTargetPolicy"), "always absent")
    reg.register("lane-ahead", _baseline("LaneAheadPolicy"), "always present: a fixed region in the ego lane ~15 m ahead")
    reg.register("random", _baseline("RandomPolicy"), "seeded random existence and region")
    reg.register("gt-existence+lane", _baseline("GTExistenceLanePolicy"),
                 "oracle existence (reads GT) with the fixed lane region")
    from policies.gennav import lazy_factory
    reg.register("gennav", lazy_factory("gennav"), "GENNAV, fast default (shipped checkpoint)")
    reg.register("gennav-paper", lazy_factory("gennav-paper"), "GENNAV, paper-faithful configuration")
    reg.register("mllm", _mllm, "a VLM over an OpenAI-compatible API (the paper's MLLM prompts)")
    return reg


def make_policy(name: str, checkpoint: str | None = None, registry: PolicyRegistry | None = None,
                **options) -> Policy:
    return (registry or default_registry()).make(name, checkpoint, **options)
