"""Loading and validating scenario files (docs/scenarios.md, a contract).

A scenario file is YAML (`.yaml`/`.yml`) or JSON (`.json`; any other suffix is
read as YAML) whose top level is a mapping with `scenarios:` (a list of
scripted scenarios) and/or `generate:` (a mapping, or a list of mappings, each a
procedural suite). A bad file is rejected as a whole, before anything runs,
with a one-line `ConfigError`:

    <file>: <field path>: <what is wrong>; allowed: ...

Every scripted scenario is laid out once at load time by its family's
`build_scene`, so off-road, overlapping, occupied and dangling targets are
caught here too. `load_episodes` is the one loader of a file's episodes:
its scripted scenarios, then its `generate:` blocks expanded
(envs.generate.expand_generate); `scenario_file_text` writes episodes back in
the same format.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from envs.config import ConfigError, at, from_dict, to_dict
from envs.families import get_family
from envs.generate import expand_generate
from envs.safeload import LimitedLoader, LimitError, check_yaml_events, check_yaml_nodes, safe_json
from envs.spec import CameraSpec, GenerateSpec, ScenarioSpec, TrafficSpec

TOP_LEVEL_KEYS = ("scenarios", "generate")
MAX_INSTRUCTION_CHARS = 500
SAMPLE_TYPES = ("no-target", "single-target", "multi-target")
_MAX_MESSAGE_CHARS = 1000


@dataclass(frozen=True)
class ScenarioFile:
    """A validated scenario file: scripted scenarios and procedural blocks."""

    path: str
    scenarios: tuple[ScenarioSpec, ...] = ()
    generate: tuple[GenerateSpec, ...] = ()


# ----------------------------------------------------------------- messages

def _one_line(text: str) -> str:
    text = re.sub(r"\s*[\r\n]+\s*", " ", str(text)).strip()
    if len(text) > _MAX_MESSAGE_CHARS:
        text = text[:_MAX_MESSAGE_CHARS - 3] + "..."
    return text


def _error(path: str, message: str, source: str) -> ConfigError:
    return ConfigError(_one_line(path), _one_line(message), source)


def _sourced(exc: ConfigError, source: str) -> ConfigError:
    """`exc` re-issued with the file name and a one-line text."""
    return ConfigError(_one_line(exc.path or ""), _one_line(exc.message), source)


# ------------------------------------------------------------------ parsing

class _Loader(LimitedLoader):
    """Safe YAML loader (alias, depth and size limits; YAML 1.2 floats);
    duplicate keys are found on the node tree first."""


def _yaml_duplicate(node: yaml.Node, path: str, seen_nodes: set | None = None) -> tuple[str, str] | None:
    """(field path, message) of the first duplicate mapping key under `node`
    (a node reached again through an alias is checked once)."""
    seen_nodes = set() if seen_nodes is None else seen_nodes
    if id(node) in seen_nodes:
        return None
    seen_nodes.add(id(node))
    if isinstance(node, yaml.MappingNode):
        seen: dict[tuple[str, str], int] = {}
        for key, value in node.value:
            if isinstance(key, yaml.ScalarNode) and key.tag != "tag:yaml.org,2002:merge":
                ident = (key.tag, key.value)
                line = key.start_mark.line + 1
                if ident in seen:
                    return (at(path, key.value),
                            f"duplicate key {key.value!r} (lines {seen[ident]} and {line}); "
                            "each key may appear once")
                seen[ident] = line
                found = _yaml_duplicate(value, at(path, key.value), seen_nodes)
            else:
                found = _yaml_duplicate(value, path, seen_nodes)
            if found:
                return found
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            found = _yaml_duplicate(item, f"{path}[{i}]", seen_nodes)
            if found:
                return found
    return None


def _parse_yaml(text: str, source: str) -> Any:
    try:
        check_yaml_events(text)
    except LimitError as exc:
        raise _error("", f"refused: {exc}", source) from None
    except yaml.YAMLError:
        pass                     # reported with its position below
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        try:
            check_yaml_nodes(node)
        except LimitError as exc:
            raise _error("", f"refused: {exc}", source) from None
        dup = _yaml_duplicate(node, "")
        if dup:
            raise _error(dup[0], dup[1], source)
        return loader.construct_document(node)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        what = exc.problem or exc.context or "bad YAML"
        if mark is not None:
            raise _error(f"line {mark.line + 1}", f"YAML syntax error: {what} (column {mark.column + 1})",
                         source) from None
        raise _error("", f"YAML syntax error: {what}", source) from None
    except yaml.YAMLError as exc:
        raise _error("", f"YAML syntax error: {exc}", source) from None
    finally:
        loader.dispose()


class _DuplicateKeys(dict):
    duplicate: str = ""


def _json_object(pairs: list[tuple[str, Any]]) -> dict:
    out: dict = {}
    dup = ""
    for key, value in pairs:
        if key in out and not dup:
            dup = key
        out[key] = value
    if dup:
        marked = _DuplicateKeys(out)
        marked.duplicate = dup
        return marked
    return out


def _json_duplicate(data: Any, path: str) -> str | None:
    if isinstance(data, dict):
        if isinstance(data, _DuplicateKeys):
            return at(path, data.duplicate)
        for key, value in data.items():
            found = _json_duplicate(value, at(path, str(key)))
            if found:
                return found
    elif isinstance(data, list):
        for i, item in enumerate(data):
            found = _json_duplicate(item, f"{path}[{i}]")
            if found:
                return found
    return None


def _parse_json(text: str, source: str) -> Any:
    try:
        data = safe_json(text, object_pairs_hook=_json_object)
    except LimitError as exc:
        raise _error("", f"refused: {exc}", source) from None
    except json.JSONDecodeError as exc:
        raise _error(f"line {exc.lineno}", f"JSON syntax error: {exc.msg} (column {exc.colno})", source) from None
    dup = _json_duplicate(data, "")
    if dup:
        raise _error(dup, "duplicate key; each key may appear once", source)
    return data


def _read(path: str | os.PathLike) -> tuple[Any, str]:
    source = str(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise _error("", "cannot read the file: no such file", source) from None
    except IsADirectoryError:
        raise _error("", "cannot read the file: it is a directory", source) from None
    except OSError as exc:
        raise _error("", f"cannot read the file: {exc.strerror or exc}", source) from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise _error("", f"cannot read the file: not UTF-8 text (byte {exc.start})", source) from None
    if Path(path).suffix.lower() == ".json":
        return _parse_json(text, source), source
    return _parse_yaml(text, source), source


# --------------------------------------------------------------- validation

def _scenario(index: int, item: Any) -> ScenarioSpec:
    path = f"scenarios[{index}]"
    spec = from_dict(ScenarioSpec, item, path)
    text = spec.instruction.strip()
    if not text:
        raise ConfigError(at(path, "instruction"),
                          f"{spec.instruction!r} is empty; a scripted scenario needs an instruction "
                          f"(1 to {MAX_INSTRUCTION_CHARS} characters)")
    if len(spec.instruction) > MAX_INSTRUCTION_CHARS:
        raise ConfigError(at(path, "instruction"),
                          f"is {len(spec.instruction)} characters long; allowed: 1 to {MAX_INSTRUCTION_CHARS}")
    if spec.type is not None:
        n = len(spec.targets)
        expected = SAMPLE_TYPES[min(n, 2)]
        if spec.type != expected:
            raise ConfigError(at(path, "type"),
                              f"{spec.type!r} does not match {n} target{'s' if n != 1 else ''}; allowed: {expected}")
    get_family(spec.family, path).build_scene(spec, path)  # LayoutError (a ConfigError) if it cannot be laid out
    return spec


def _generate_block(item: Mapping, path: str) -> GenerateSpec:
    block = from_dict(GenerateSpec, item, path)
    get_family(block.family, path)
    return block


def _generate_blocks(value: Any) -> tuple[GenerateSpec, ...]:
    if isinstance(value, Mapping):
        return (_generate_block(value, "generate"),)
    if isinstance(value, list):
        if not value:
            raise ConfigError("generate", "is an empty list; allowed: a mapping or a non-empty list of mappings")
        blocks = []
        for i, item in enumerate(value):
            if not isinstance(item, Mapping):
                raise ConfigError(f"generate[{i}]", f"expected a mapping, got {item!r}")
            blocks.append(_generate_block(item, f"generate[{i}]"))
        return tuple(blocks)
    raise ConfigError("generate", f"expected a mapping or a list of mappings, got {value!r}")


def _parse(data: Any) -> tuple[tuple[ScenarioSpec, ...], tuple[GenerateSpec, ...]]:
    if not isinstance(data, Mapping):
        what = "an empty file" if data is None else repr(data)
        raise ConfigError("", f"expected a mapping with scenarios and/or generate, got {what}; "
                              f"allowed: {', '.join(TOP_LEVEL_KEYS)}")
    for key in data:
        if key not in TOP_LEVEL_KEYS:
            raise ConfigError(str(key), f"unknown field; allowed: {', '.join(TOP_LEVEL_KEYS)}")
    if not any(k in data for k in TOP_LEVEL_KEYS):
        raise ConfigError("", f"the file defines nothing; allowed: {', '.join(TOP_LEVEL_KEYS)}")

    scenarios: list[ScenarioSpec] = []
    if "scenarios" in data:
        items = data["scenarios"]
        if not isinstance(items, list):
            raise ConfigError("scenarios", f"expected a list of scenarios, got {items!r}")
        first_seen: dict[str, int] = {}
        for i, item in enumerate(items):
            if isinstance(item, Mapping) and isinstance(item.get("id"), str) and item["id"] in first_seen:
                raise ConfigError(f"scenarios[{i}].id",
                                  f"duplicate id {item['id']!r} (also scenarios[{first_seen[item['id']]}]); "
                                  "ids must be unique within the file")
            spec = _scenario(i, item)
            first_seen[spec.id] = i
            scenarios.append(spec)

    generate = _generate_blocks(data["generate"]) if "generate" in data else ()
    if not scenarios and not generate:
        raise ConfigError("scenarios", "is empty and there is no generate block; the file defines nothing to run")
    return tuple(scenarios), generate


def parse_scenario_dict(data: Any, source: str = "<dict>") -> ScenarioFile:
    """Validate already-parsed file contents (same checks as `load_scenario_file`)."""
    try:
        scenarios, generate = _parse(data)
    except ConfigError as exc:
        raise _sourced(exc, source) from None
    return ScenarioFile(source, scenarios, generate)


def load_scenario_file(path: str | os.PathLike) -> ScenarioFile:
    """Read, parse and validate one scenario file; raise a one-line ConfigError if bad."""
    data, source = _read(path)
    return parse_scenario_dict(data, source)


def load_scenario_files(paths: Iterable[str | os.PathLike]) -> list[ScenarioFile]:
    """Load several files; the first bad one raises."""
    return [load_scenario_file(p) for p in paths]


def validate_files(paths: Iterable[str | os.PathLike]) -> list[str]:
    """One error line per bad file (empty if every file is good). For `sim-eval validate`."""
    errors = []
    for p in paths:
        try:
            load_scenario_file(p)
        except ConfigError as exc:
            errors.append(_one_line(str(exc)))
    return errors


def load_episodes(path: str | os.PathLike, episodes: int | None = None) -> list[ScenarioSpec]:
    """Every episode of a scenario file (scripted, then generated; only the
    first `episodes` when given); the file is rejected whole if invalid."""
    sf = load_scenario_file(path)
    specs = list(sf.scenarios)[:episodes]
    for i, block in enumerate(sf.generate):
        if episodes is not None and len(specs) >= episodes:
            break
        specs += expand_generate(block, i, None if episodes is None else episodes - len(specs))
    return specs


# ------------------------------------------------------------------ writing

def plain_scenario(spec: ScenarioSpec) -> dict:
    """`spec` as a scenario file entry: defaults left out (camera fields, no
    traffic, a clear day, no pair, unset landmark fields)."""
    d = to_dict(spec)
    if d.get("pair") is None:
        d.pop("pair", None)
    d["camera"] = {k: v for k, v in d["camera"].items() if v != getattr(CameraSpec(), k)}
    if not d["camera"]:
        del d["camera"]
    if d["traffic"] == to_dict(TrafficSpec()):
        del d["traffic"]
    for lm in d["landmarks"]:
        for k in [k for k, v in lm.items() if v is None]:
            del lm[k]
    if d.get("appearance") is None:      # clear day: no appearance block
        d.pop("appearance", None)
    if d.get("camera_jitter") is None:   # a fixed camera: no camera_jitter block
        d.pop("camera_jitter", None)
    return d


def scenario_file_text(specs: Iterable[ScenarioSpec], header: str = "") -> str:
    """A YAML scenario file holding `specs` as scripted scenarios, after `header` (comment lines)."""
    return header + yaml.safe_dump({"scenarios": [plain_scenario(s) for s in specs]}, sort_keys=False, width=120)
