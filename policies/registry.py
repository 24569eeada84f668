"""The policy registry: one module-level registry of policy factories.

`register_policy` adds to it, and what it adds is seen by `make_policy`, the
CLI in the same process and every worker (a worker is told where a policy
added at run time lives, `module:qualname`, and imports it). Three more ways
to name a policy without touching sim-eval:

- built-ins, registered on first use (nothing happens at import time);
- the entry-point group ``sim_eval.policies`` of installed packages
  (``name = "pkg.module:factory"``), loaded on first use;
- ``pkg.module:factory`` given as the name: any importable factory or
  `Policy` subclass.

A factory is called as ``factory(**options)`` plus ``checkpoint=`` when one is
given. Policies may declare their options (`Option`: type and range); then
only those are accepted and a wrong one is told the allowed list.
"""
from __future__ import annotations

import importlib
import inspect
import math
import threading
from dataclasses import dataclass
from typing import Any, Callable, Iterable

from policies.base import Policy
from policies.errors import PolicyError

Factory = Callable[..., Policy]
ENTRY_POINT_GROUP = "sim_eval.policies"
BUILTIN, ENTRY_POINT, RUNTIME, IMPORT_PATH = "built-in", "entry point", "registered", "import path"


@dataclass(frozen=True)
class Option:
    """One declared option of a policy: its type, default and allowed range."""

    name: str
    type: type = float
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    choices: tuple = ()
    help: str = ""

    def describe(self) -> str:
        kind = self.type.__name__
        if self.choices:
            return f"{self.name} ({'|'.join(map(str, self.choices))})"
        if self.lo is not None or self.hi is not None:
            return f"{self.name} ({kind} {self.lo if self.lo is not None else '-inf'}.."\
                   f"{self.hi if self.hi is not None else 'inf'})"
        return f"{self.name} ({kind})"

    def check(self, policy: str, value):
        """The value converted to the option's type; PolicyError naming the range otherwise."""
        bad = PolicyError(f"policy {policy!r}: option {self.name}={value!r} is not allowed; "
                          f"allowed: {self.describe()}")
        if self.type is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "false"):
                return value.lower() == "true"
            raise bad
        if self.type in (int, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise bad
            if self.type is int and (not float(value).is_integer()):
                raise bad
            v = self.type(value)
            if not math.isfinite(v) or (self.lo is not None and v < self.lo) or (self.hi is not None and v > self.hi):
                raise bad
            if self.choices and v not in self.choices:
                raise bad
            return v
        v = str(value)
        if self.choices and v not in self.choices:
            raise bad
        return v


@dataclass(frozen=True)
class PolicyEntry:
    """A registered policy: how to build it and what it is."""

    name: str
    factory: Factory | str               # a callable, or "module:attr" imported on first build
    help: str = ""
    source: str = RUNTIME                # built-in | entry point (dist name) | registered | import path
    reads_ground_truth: bool | None = None   # None: known only once built
    options: tuple[Option, ...] | None = None  # None: undeclared (the factory checks its own)
    takes_checkpoint: bool = True

    def resolve(self) -> Factory:
        if callable(self.factory):
            return self.factory
        return import_factory(self.factory)

    def check_options(self, options: dict) -> dict:
        if self.options is None:
            return dict(options)
        known = {o.name: o for o in self.options}
        out = {}
        for k, v in options.items():
            if k not in known:
                allowed = ", ".join(o.describe() for o in self.options) or "none"
                raise PolicyError(f"policy {self.name!r}: unknown option {k!r}; allowed: {allowed}")
            out[k] = known[k].check(self.name, v)
        return out

    @property
    def location(self) -> str | None:
        """`module:qualname` a worker can import to find this factory, or None."""
        f = self.factory
        if isinstance(f, str):
            return f
        mod, qual = getattr(f, "__module__", None), getattr(f, "__qualname__", "")
        if not mod or mod == "__main__" or "<" in qual:
            return None
        return f"{mod}:{qual}"


def import_factory(path: str) -> Factory:
    """`pkg.module:attr` (attr may be dotted) as a callable; PolicyError naming it otherwise."""
    mod_name, sep, attr = path.partition(":")
    if not sep or not mod_name or not attr:
        raise PolicyError(f"policy {path!r}: expected 'package.module:factory'")
    try:
        obj: Any = importlib.import_module(mod_name)
    except Exception as exc:  # noqa: BLE001 - any import failure is the user's module
        raise PolicyError(f"policy {path!r}: module {mod_name!r} does not import ({type(exc).__name__}: "
                          f"{str(exc).splitlines()[0] if str(exc) else ''})") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise PolicyError(f"policy {path!r}: module {mod_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise PolicyError(f"policy {path!r}: {attr!r} is not callable (a factory or a Policy subclass is needed)")
    return obj


def _call_factory(entry: PolicyEntry, factory: Factory, checkpoint: str | None, options: dict) -> Policy:
    kwargs = dict(options)
    if checkpoint is not None:
        if not entry.takes_checkpoint:
            raise PolicyError(f"policy {entry.name!r} takes no checkpoint (got {checkpoint})")
        kwargs["checkpoint"] = checkpoint
    try:
        inspect.signature(factory).bind(**kwargs)
    except TypeError:
        allowed = _parameters(factory)
        raise PolicyError(f"policy {entry.name!r}: options {sorted(kwargs)} do not fit; "
                          f"allowed: {', '.join(allowed) or 'none'}") from None
    except ValueError:   # no signature (a builtin): let the call decide
        pass
    policy = factory(**kwargs)
    if not isinstance(policy, Policy):
        raise PolicyError(f"policy {entry.name!r}: {entry.location or 'its factory'} returned "
                          f"{type(policy).__name__}, not a sim_eval Policy")
    return policy


def _parameters(factory) -> list[str]:
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):
        return []
    return [p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]


class PolicyRegistry:
    """Names to `PolicyEntry`s. Built-ins and entry points are added on first use."""

    def __init__(self, builtins: bool = True, entry_points: Callable[[], Iterable] | None = None):
        self._entries: dict[str, PolicyEntry] = {}
        self._builtins = builtins
        self._entry_points = entry_points or _installed_entry_points
        self._loaded = False
        self._lock = threading.RLock()

    # -- filling --------------------------------------------------------------------------------
    def _load(self) -> None:
        with self._lock:
            if self._loaded:
                return
            self._loaded = True
            if self._builtins:
                for e in _builtin_entries():
                    self._entries.setdefault(e.name, e)
            self._load_entry_points()

    def _load_entry_points(self) -> None:
        seen: dict[str, str] = {}
        for ep in self._entry_points():
            dist = getattr(getattr(ep, "dist", None), "name", None) or "an unnamed package"
            if ep.name in seen and seen[ep.name] != dist:
                raise PolicyError(f"policy {ep.name!r} is declared by two packages' entry points: "
                                  f"{seen[ep.name]} and {dist}; uninstall one")
            seen[ep.name] = dist
            if ep.name in self._entries and self._entries[ep.name].source == BUILTIN:
                raise PolicyError(f"policy {ep.name!r} from package {dist} clashes with the built-in policy "
                                  f"of that name; rename the entry point")
            self._entries[ep.name] = PolicyEntry(ep.name, ep.value, help=f"from package {dist}",
                                                 source=f"{ENTRY_POINT} ({dist})")

    def register(self, name: str, factory: Factory | str, help: str = "", *,
                 options: Iterable[Option] | None = None, reads_ground_truth: bool | None = None,
                 replace: bool = False) -> PolicyEntry:
        if not isinstance(name, str) or not name or ":" in name or any(c.isspace() for c in name):
            raise PolicyError(f"policy name {name!r}: a non-empty name without ':' or spaces is needed")
        if not (callable(factory) or isinstance(factory, str)):
            raise PolicyError(f"policy {name!r}: the factory must be callable or 'module:attr', "
                              f"got {type(factory).__name__}")
        self._load()
        with self._lock:
            if name in self._entries and not replace:
                raise PolicyError(f"policy {name!r} is already registered ({self._entries[name].source}); "
                                  f"pass replace=True to replace it")
            if reads_ground_truth is None and isinstance(factory, type) and issubclass(factory, Policy):
                reads_ground_truth = bool(factory.requirements.ground_truth)
            entry = PolicyEntry(name, factory, help or (factory.__doc__ or "").strip().split("\n")[0]
                                if callable(factory) else help, RUNTIME, reads_ground_truth,
                                None if options is None else tuple(options))
            self._entries[name] = entry
            return entry

    def unregister(self, name: str) -> None:
        self._load()
        with self._lock:
            self._entries.pop(name, None)

    # -- reading --------------------------------------------------------------------------------
    def names(self) -> list[str]:
        self._load()
        return list(self._entries)

    def entries(self) -> list[PolicyEntry]:
        self._load()
        return list(self._entries.values())

    def describe(self) -> dict[str, str]:
        return {e.name: e.help for e in self.entries()}

    def entry(self, name: str) -> PolicyEntry:
        """The entry of a name, or of a `pkg.module:factory` path (resolved now)."""
        if not isinstance(name, str) or not name:
            raise PolicyError(f"policy {name!r}: a name is needed; known: {', '.join(self.names())}")
        if ":" in name:
            factory = import_factory(name)
            reads = (bool(factory.requirements.ground_truth)
                     if isinstance(factory, type) and issubclass(factory, Policy) else None)
            return PolicyEntry(name, name, source=IMPORT_PATH, reads_ground_truth=reads)
        self._load()
        if name not in self._entries:
            raise PolicyError(f"unknown policy {name!r}; known: {', '.join(self._entries)} "
                              f"(or give 'package.module:factory')")
        return self._entries[name]

    def make(self, name: str, checkpoint: str | None = None, **options) -> Policy:
        entry = self.entry(name)
        return _call_factory(entry, entry.resolve(), checkpoint, entry.check_options(options))


def _installed_entry_points() -> list:
    from importlib.metadata import entry_points
    return list(entry_points(group=ENTRY_POINT_GROUP))


# ---------------------------------------------------------------------------
# built-ins (factories import their modules when called)
# ---------------------------------------------------------------------------

def _baseline(cls_name: str) -> Factory:
    def make(**kw):
        from policies import baselines
        return getattr(baselines, cls_name)(**kw)
    make.__qualname__ = f"baseline_{cls_name}"
    return make


def _mllm(checkpoint: str | None = None, **kw) -> Policy:
    from policies.mllm import make_mllm
    return make_mllm(checkpoint, **kw)


def _gennav(preset: str) -> Factory:
    def make(checkpoint: str | None = None, **kw):
        from policies.gennav import lazy_factory
        return lazy_factory(preset)(checkpoint, **kw)
    return make


def _remote(checkpoint: str | None = None, **kw) -> Policy:
    from policies.remote.client import RemotePolicy
    if checkpoint is not None:
        raise PolicyError(f"the remote policy takes no checkpoint (got {checkpoint}); the server has its own")
    return RemotePolicy(**kw)


GENNAV_OPTIONS = (
    Option("threads", int, None, 1, 64, help="torch threads"),
    Option("clip_to_road", bool, None, help="clip polygons to the road mask"),
    Option("exist_threshold", float, None, 0.01, 0.99,
           help="p(target) that counts as 'a target' (default: the checkpoint's, tuned on validation)"),
    Option("backbone_path", str, None, help="image backbone weights on disk"),
    Option("text_path", str, None, help="text encoder directory on disk"),
)
REMOTE_OPTIONS = (
    Option("url", str, None, help="ws://HOST:PORT of a `sim-eval serve` (or compatible) server"),
    Option("timeout_s", float, 30.0, 0.01, 3600.0, help="seconds per call"),
    Option("connect_timeout_s", float, 10.0, 0.01, 600.0, help="seconds to connect and handshake"),
    Option("retries", int, 3, 0, 20, help="reconnects after a dropped connection"),
    Option("backoff_s", float, 0.2, 0.0, 60.0, help="first reconnect wait (doubles)"),
    Option("max_frame_mb", float, 64.0, 0.001, 1024.0, help="largest message accepted"),
    Option("batch", bool, True, help="send predict_batch as one infer_batch call"),
    Option("shm", bool, True, help="same-host shared memory for the arrays when the server offers it"),
)

NOISY_ORACLE_OPTIONS = (
    Option("jitter_px", float, 0.0, 0.0, 500.0, help="Gaussian vertex jitter, pixels (std)"),
    Option("dilate_px", int, 0, -200, 200, help="dilate the GT region by this many pixels (negative: erode)"),
    Option("drop_p", float, 0.0, 0.0, 1.0, help="probability a frame is dropped (absent answer)"),
    Option("flip_p", float, 0.0, 0.0, 1.0, help="probability the existence answer is flipped"),
    Option("fp_region", float, 0.0, 0.0, 200.0,
           help="metres ahead of a constant lane region answered on frames without the target (0: none)"),
    Option("seed", int, 0, 0, 2**63 - 1),
)


def _builtin_entries() -> list[PolicyEntry]:
    b = BUILTIN
    no_ckpt = dict(source=b, takes_checkpoint=False)
    return [
        PolicyEntry("oracle", _baseline("OraclePolicy"), "ground-truth polygons (reads GT): the upper bound",
                    reads_ground_truth=True, options=(), **no_ckpt),
        PolicyEntry("no-target", _baseline("NoTargetPolicy"), "always absent", reads_ground_truth=False,
                    options=(), **no_ckpt),
        PolicyEntry("lane-ahead", _baseline("LaneAheadPolicy"),
                    "always present: a fixed region in the ego lane ~15 m ahead", reads_ground_truth=False,
                    options=(Option("ahead_m", float, 15.0, 4.0, 200.0, help="metres ahead"),), **no_ckpt),
        PolicyEntry("random", _baseline("RandomPolicy"), "seeded random existence and region",
                    reads_ground_truth=False, options=(Option("seed", int, 0, 0, 2**63 - 1),), **no_ckpt),
        PolicyEntry("gt-existence+lane", _baseline("GTExistenceLanePolicy"),
                    "oracle existence (reads GT) with the fixed lane region", reads_ground_truth=True,
                    options=(), **no_ckpt),
        PolicyEntry("oracle-amodal", _baseline("OracleAmodalPolicy"),
                    "amodal ground-truth polygons, hidden parts too (reads GT)", reads_ground_truth=True,
                    options=(), **no_ckpt),
        PolicyEntry("noisy-oracle", "policies.noisy_oracle:NoisyOraclePolicy",
                    "the oracle (reads GT) with seeded jitter, dilation, dropped and flipped frames, false positives",
                    reads_ground_truth=True, options=NOISY_ORACLE_OPTIONS, **no_ckpt),
        PolicyEntry("gennav", _gennav("gennav"), "GENNAV, fast default (shipped checkpoint)", source=b,
                    reads_ground_truth=False, options=GENNAV_OPTIONS),
        PolicyEntry("gennav-paper", _gennav("gennav-paper"), "GENNAV, paper-faithful configuration", source=b,
                    reads_ground_truth=False, options=GENNAV_OPTIONS),
        PolicyEntry("gennav-aug", _gennav("gennav-aug"),
                    "GENNAV fine-tuned with stress augmentation (docs/results.md)", source=b,
                    reads_ground_truth=False, options=GENNAV_OPTIONS),
        PolicyEntry("gennav-cl", _gennav("gennav-cl"),
                    "GENNAV fine-tuned on closed-loop approach frames (policies/gennav/README.md)", source=b,
                    reads_ground_truth=False, options=GENNAV_OPTIONS),
        PolicyEntry("mllm", _mllm, "a VLM over an OpenAI-compatible API (the paper's MLLM prompts)", source=b,
                    reads_ground_truth=False, options=None),  # MLLMConfig checks its own fields
        PolicyEntry("remote", _remote, "a policy served over WebSocket (`sim-eval serve`, protocol 1)",
                    source=b, reads_ground_truth=False, options=REMOTE_OPTIONS),
    ]


# ---------------------------------------------------------------------------
# the registry everything uses
# ---------------------------------------------------------------------------

REGISTRY = PolicyRegistry()


def default_registry() -> PolicyRegistry:
    """The module-level registry (the same object on every call)."""
    return REGISTRY


def register_policy(name: str, factory: Factory | str, help: str = "", *, options: Iterable[Option] | None = None,
                    reads_ground_truth: bool | None = None, replace: bool = False) -> PolicyEntry:
    """Add a policy to the registry under `name` (seen by make_policy, the CLI and workers)."""
    return REGISTRY.register(name, factory, help, options=options, reads_ground_truth=reads_ground_truth,
                             replace=replace)


def make_policy(name: str, checkpoint: str | None = None, registry: PolicyRegistry | None = None,
                **options) -> Policy:
    """Build a policy by registry name or `pkg.module:factory` path."""
    return (registry or REGISTRY).make(name, checkpoint, **options)


def list_policies(registry: PolicyRegistry | None = None) -> list[PolicyEntry]:
    """Every policy the registry knows, built-ins first."""
    return (registry or REGISTRY).entries()


def worker_location(name: str, registry: PolicyRegistry | None = None) -> str | None:
    """For a policy registered at run time: `module:qualname` a worker imports
    (PolicyError if it lives in `__main__` or is a local function); None for
    built-ins, entry points and import paths (workers find those themselves)."""
    entry = (registry or REGISTRY).entry(name)
    if entry.source != RUNTIME:
        return None
    loc = entry.location
    if loc is None:
        raise PolicyError(f"policy {name!r} was registered with a factory defined in __main__ or inside a "
                          f"function; worker processes cannot import it: move it into a module (or a plug-in "
                          f"package) or use --workers 1")
    return loc
