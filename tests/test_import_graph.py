"""The package's import graph: no cycle (imports inside functions and the agent registry's modules counted), no
private name imported across modules, and agents told apart in one place."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from mamba_rl.runs.agents import AGENTS

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "mamba_rl"


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(path): path for path in PACKAGE.rglob("*.py")}


def imported_modules(path: Path) -> set[str]:
    """Every mamba_rl module `path` imports, at the top or inside a function."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name.startswith("mamba_rl")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("mamba_rl"):
            for alias in node.names:  # `from mamba_rl import sweep` imports a module, `from x import f` x
                submodule = f"{node.module}.{alias.name}"
                found.add(submodule if submodule in MODULES else node.module)
    return found & set(MODULES)


def import_graph() -> dict[str, set[str]]:
    graph = {name: imported_modules(path) for name, path in MODULES.items()}
    for agent in AGENTS.values():  # the registry imports its agents' modules by name
        for spec in (agent.learner, agent.seeds_learner, agent.checkpoint_loader, agent.timing, agent.hyperparameters):
            if spec is not None:
                graph["mamba_rl.runs.agents"].add(spec.split(":")[0])
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), and modules importing themselves."""
    index, low, stack, on_stack, found, counter = {}, {}, [], set(), [], [0]

    def visit(node: str) -> None:
        index[node] = low[node] = counter[0]
        counter[0] += 1
        stack.append(node)
        on_stack.add(node)
        for other in sorted(graph.get(node, ())):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1 or node in graph.get(node, ()):
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_package_has_no_import_cycle():
    graph = import_graph()
    assert "mamba_rl.runs.loop" in graph["mamba_rl.cli"]  # the walk sees imports inside functions
    assert "mamba_rl.runs.dreamer" in graph["mamba_rl.runs.agents"]  # and the registry's modules
    assert cycles(graph) == []


def test_no_private_name_is_imported_across_modules():
    private = []
    for name, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("mamba_rl"):
                private += [f"{name}: from {node.module} import {alias.name}" for alias in node.names
                            if alias.name.startswith("_")]
    assert private == []


def test_only_the_registry_tells_agents_apart_by_name():
    comparisons = re.compile(r"""agent\s*(==|!=|in)\s*\(?["']""")
    found = [f"{name}: {line.strip()}" for name, path in MODULES.items() if name != "mamba_rl.runs.agents"
             for line in path.read_text().splitlines() if comparisons.search(line)]
    assert found == []


def test_every_import_inside_a_function_says_why():
    """An import inside a function (an optional extra, start-up time) carries a comment on its line or above it."""
    silent = []
    for name, path in MODULES.items():
        lines = path.read_text().splitlines()
        for function in ast.walk(ast.parse(path.read_text())):
            if isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(function):
                    if isinstance(node, (ast.Import, ast.ImportFrom)):
                        own = lines[node.lineno - 1:node.end_lineno]
                        if not any("#" in line for line in own) and not lines[node.lineno - 2].strip().startswith("#"):
                            silent.append(f"{name}:{node.lineno}: {own[0].strip()}")
    assert sorted(set(silent)) == []
