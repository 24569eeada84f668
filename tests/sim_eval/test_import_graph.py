"""The harness's module graph: no import cycles (imports inside functions count
too), and dependencies point one way: sim_eval -> policies -> envs."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("envs", "policies", "sim_eval")

# Known exceptions to the direction rule, as (importer, imported) module pairs.
# Each one is documented; the list is meant to shrink, never to grow silently.
DIRECTION_EXCEPTIONS: set[tuple[str, str]] = set()


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            mods[".".join(parts)] = path
    return mods


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """Every harness module `name` imports (at module level or inside functions)."""
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()

    def add(target: str) -> None:
        # the module itself, or its nearest known parent (`import envs.x.y` of an attribute)
        while target and target not in known:
            target = target.rpartition(".")[0]
        if target and target != name:
            out.add(target)

    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] not in PACKAGES:
                continue
            for alias in node.names:     # `from pkg import submodule` imports the submodule
                sub = f"{mod}.{alias.name}"
                if sub in known:
                    add(sub)
                else:
                    add(mod)
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {name: _imports(name, path, known) for name, path in mods.items()}


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    WHITE, GREY, BLACK = 0, 1, 2
    color = dict.fromkeys(graph, WHITE)
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        color[n] = GREY
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if color.get(m, BLACK) == GREY:
                return stack[stack.index(m):] + [m]
            if color.get(m) == WHITE:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        color[n] = BLACK
        return None

    for n in sorted(graph):
        if color[n] == WHITE:
            found = visit(n)
            if found:
                return found
    return None


def test_graph_sees_every_package_and_function_level_imports():
    graph = _graph()
    assert {"envs", "policies", "sim_eval", "sim_eval.cli"} <= set(graph)
    assert "sim_eval.cli.common" in graph
    assert graph["sim_eval.cli"], "the CLI package imports its command modules"


def test_cycle_finder_finds_a_cycle():
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycles():
    cycle = _find_cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_dependency_direction_sim_eval_policies_envs():
    rank = {"envs": 0, "policies": 1, "sim_eval": 2}
    bad = sorted((a, b) for a, deps in _graph().items() for b in deps
                 if rank[b.split(".")[0]] > rank[a.split(".")[0]] and (a, b) not in DIRECTION_EXCEPTIONS)
    assert not bad, "imports against sim_eval -> policies -> envs: " + ", ".join(f"{a} -> {b}" for a, b in bad)
