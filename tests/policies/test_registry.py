"""The module-level policy registry: registrations stick, entry points and
pkg:factory names are found, declared options are checked."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import sim_eval
from policies.base import Policy, Prediction
from policies.registry import (REGISTRY, PolicyError, PolicyRegistry, default_registry, make_policy,
                               register_policy, worker_location)
from sim_eval.backends import PolicySpec


class Fixed(Policy):
    name = "fixed"

    def __init__(self, p: float = 0.25):
        self.p = p

    def _predict(self, obs):
        return Prediction(self.p, [], np.array([1 - self.p, self.p, 0.0]))


def make_fixed(checkpoint=None, p: float = 0.25):
    return Fixed(p)


@pytest.fixture
def registered():
    names = []

    def add(name, factory, **kw):
        register_policy(name, factory, **kw)
        names.append(name)
    yield add
    for n in names:
        REGISTRY.unregister(n)


def test_one_registry_object():
    assert default_registry() is default_registry() is REGISTRY


def test_registered_policy_is_seen_by_make_policy_and_the_front_door(registered):
    registered("fixed-test", Fixed)
    assert "fixed-test" in [e.name for e in sim_eval.list_policies()]
    p = make_policy("fixed-test", p=0.75)
    assert isinstance(p, Fixed) and p.p == 0.75
    assert sim_eval.make_policy("fixed-test").p == 0.25
    with pytest.raises(PolicyError, match="already registered"):
        register_policy("fixed-test", Fixed)


def test_registered_policy_reaches_workers_by_its_module_path(registered):
    registered("fixed-test2", make_fixed)
    spec = PolicySpec.of("fixed-test2", options={"p": 0.5})
    assert spec.factory == f"{make_fixed.__module__}:make_fixed"
    assert spec.build().p == 0.5


def test_a_factory_in_main_or_a_closure_is_refused_for_workers(registered):
    registered("local-test", lambda checkpoint=None: Fixed())
    with pytest.raises(PolicyError, match="worker processes cannot import it"):
        worker_location("local-test")


def test_import_path_names():
    p = make_policy("policies.baselines:LaneAheadPolicy", ahead_m=20.0)
    assert p.name == "lane-ahead" and p.ahead_m == 20.0
    with pytest.raises(PolicyError, match="module 'no_such_pkg.mod' does not import"):
        make_policy("no_such_pkg.mod:factory")
    with pytest.raises(PolicyError, match="has no attribute"):
        make_policy("policies.baselines:NoSuchThing")
    with pytest.raises(PolicyError, match="not callable"):
        make_policy("policies.baselines:LANE_HALF_W")
    with pytest.raises(PolicyError, match="not a sim_eval Policy"):
        make_policy("builtins:dict")
    with pytest.raises(PolicyError, match="do not fit"):
        make_policy("policies.baselines:LaneAheadPolicy", colour="red")


def test_declared_options_are_checked_with_the_allowed_list():
    with pytest.raises(PolicyError, match=r"ahead_m=nan is not allowed; allowed: ahead_m \(float 4.0..200.0\)"):
        make_policy("lane-ahead", ahead_m=float("nan"))
    with pytest.raises(PolicyError, match="unknown option 'model'; allowed: threads"):
        make_policy("gennav", model="x")
    with pytest.raises(PolicyError, match="threads=-3 is not allowed"):
        make_policy("gennav", threads=-3)
    with pytest.raises(PolicyError, match="takes no checkpoint"):
        make_policy("oracle", checkpoint="x.pt")
    with pytest.raises(PolicyError, match="unknown policy 'gpt-7'"):
        make_policy("gpt-7")


def _ep(name, value, dist):
    return SimpleNamespace(name=name, value=value, dist=SimpleNamespace(name=dist))


def test_entry_points_are_found_and_clashes_named():
    reg = PolicyRegistry(entry_points=lambda: [_ep("plug", f"{__name__}:make_fixed", "pkg-a")])
    assert reg.entry("plug").source == "entry point (pkg-a)"
    assert reg.make("plug", p=0.5).p == 0.5
    two = PolicyRegistry(entry_points=lambda: [_ep("plug", "a:f", "pkg-a"), _ep("plug", "b:f", "pkg-b")])
    with pytest.raises(PolicyError, match="declared by two packages' entry points: pkg-a and pkg-b"):
        two.names()
    builtin = PolicyRegistry(entry_points=lambda: [_ep("oracle", "a:f", "pkg-a")])
    with pytest.raises(PolicyError, match="clashes with the built-in"):
        builtin.names()


def test_the_example_plugin_is_installed_and_found():
    entry = REGISTRY.entry("my-policy")
    assert entry.source.startswith("entry point (sim-eval-my-policy")
    assert make_policy("my-policy", ahead_m=20.0).ahead_m == 20.0
