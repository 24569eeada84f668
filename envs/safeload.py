"""Parsing untrusted YAML and JSON with limits, so that a hostile file fails
fast with one line instead of spinning or overflowing the stack.

- YAML: at most `MAX_ALIASES` alias uses, nesting at most `MAX_DEPTH` deep and
  at most `MAX_NODES` nodes once aliases are expanded (an alias bomb is a few
  hundred bytes that expand to billions of nodes). Checked on the parser's
  event stream and the node graph (shared nodes counted once per use, in
  linear time) before anything is constructed. Numbers follow YAML 1.2 as
  well (`1e308`, `3.5e1` are floats, not strings).
- JSON: nesting at most `MAX_DEPTH` deep (a RecursionError is never seen).

Exceeding a limit raises `LimitError` (a ValueError) with a one-line message.
"""
from __future__ import annotations

import json
import re
from typing import Any

import yaml

from envs.errors import InputError

MAX_DEPTH = 64            # nested mappings/lists in a scenario file, run.json or a row
MAX_ALIASES = 1000        # `*name` uses in one YAML document
MAX_NODES = 200_000       # YAML nodes after expanding aliases (the largest shipped suite: ~20k)


class LimitError(InputError):
    """Input over a parsing limit (one line)."""


class LimitedLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """Safe loader that also reads YAML 1.2 floats such as 1e308 and 3.5e1."""


LimitedLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def check_yaml_events(text: str, max_depth: int = MAX_DEPTH, max_aliases: int = MAX_ALIASES) -> None:
    """Depth and alias count from the event stream (no nodes built)."""
    depth = aliases = 0
    for ev in yaml.parse(text, Loader=LimitedLoader):
        if isinstance(ev, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
            depth += 1
            if depth > max_depth:
                raise LimitError(f"line {ev.start_mark.line + 1}: nested more than {max_depth} levels deep; "
                                 f"allowed: {max_depth}")
        elif isinstance(ev, (yaml.SequenceEndEvent, yaml.MappingEndEvent)):
            depth -= 1
        elif isinstance(ev, yaml.AliasEvent):
            aliases += 1
            if aliases > max_aliases:
                raise LimitError(f"line {ev.start_mark.line + 1}: more than {max_aliases} aliases (*name); "
                                 f"allowed: {max_aliases}")


def expanded_size(node: yaml.Node, max_nodes: int = MAX_NODES) -> int:
    """Nodes in `node` with every alias expanded (memoised: linear in the graph)."""
    sizes: dict[int, int] = {}

    def size(n: yaml.Node) -> int:
        key = id(n)
        if key in sizes:
            return sizes[key]
        sizes[key] = max_nodes + 1          # a cycle (recursive alias) counts as too big
        if isinstance(n, yaml.SequenceNode):
            total = 1 + sum(size(c) for c in n.value)
        elif isinstance(n, yaml.MappingNode):
            total = 1 + sum(size(k) + size(v) for k, v in n.value)
        else:
            total = 1
        sizes[key] = total = min(total, max_nodes + 1)
        return total
    return size(node)


def check_yaml_nodes(node: yaml.Node, max_nodes: int = MAX_NODES) -> None:
    if expanded_size(node, max_nodes) > max_nodes:
        raise LimitError(f"expands to more than {max_nodes} values once aliases are expanded; allowed: {max_nodes}")


def safe_yaml(text: str) -> Any:
    """`yaml.safe_load` with the limits above (LimitError, or yaml.YAMLError)."""
    check_yaml_events(text)
    loader = LimitedLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        check_yaml_nodes(node)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def _depth(obj: Any, limit: int) -> int:
    stack = [(obj, 1)]
    deepest = 0
    while stack:
        o, d = stack.pop()
        if isinstance(o, dict):
            deepest = max(deepest, d)
            if d > limit:
                return d
            stack.extend((v, d + 1) for v in o.values())
        elif isinstance(o, list):
            deepest = max(deepest, d)
            if d > limit:
                return d
            stack.extend((v, d + 1) for v in o)
    return deepest


def safe_json(text: str, max_depth: int = MAX_DEPTH, **kw) -> Any:
    """`json.loads` that rejects nesting deeper than `max_depth` (LimitError)
    instead of recursing; json.JSONDecodeError for bad syntax."""
    try:
        data = json.loads(text, **kw)
    except RecursionError:
        raise LimitError(f"nested too deeply; allowed: {max_depth} levels") from None
    if _depth(data, max_depth) > max_depth:
        raise LimitError(f"nested more than {max_depth} levels deep; allowed: {max_depth}")
    return data
