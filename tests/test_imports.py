"""The import graph of `rtrf/` and `pipeline/`, read statically (ast, no module executed): every
`import` and `from ... import`, relative ones resolved and those inside functions included. It must
have no cycle between modules, and no `rtrf` module may import `pipeline`."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("rtrf", "pipeline")


def module_files() -> dict[str, Path]:
    """Module name -> file, for every .py file of PACKAGES (a package is its __init__.py)."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _resolve(name: str, known: set[str]) -> str | None:
    """The longest prefix of a dotted name that is one of our modules (None for other packages)."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        cand = ".".join(parts[:k])
        if cand in known:
            return cand
    return None


def imports_of(module: str, path: Path, known: set[str]) -> set[str]:
    """Our modules that `module` imports anywhere in its file. `from X import y` counts X.y when
    that is a module (a submodule import), else X."""
    is_package = path.name == "__init__.py"
    package = module if is_package else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for t in targets:
            r = _resolve(t, known)
            if r is not None and r != module:
                found.add(r)
    return found


def import_graph() -> dict[str, set[str]]:
    files = module_files()
    known = set(files)
    return {m: imports_of(m, p, known) for m, p in files.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as [a, b, ..., a], or None (iterative depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for start in sorted(graph):
        if state.get(start):
            continue
        path, stack = [start], [iter(sorted(graph[start]))]
        state[start] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def test_the_graph_sees_relative_and_function_level_imports():
    """The reader itself: a relative import, one inside a function and a submodule import all count."""
    graph = import_graph()
    assert "pipeline.errors" in graph["pipeline.runs"]  # from .errors import PipelineError
    assert "pipeline.dag" in graph["pipeline.runs"]  # inside run_pipeline
    assert "pipeline.stages.spec" in graph["pipeline.stages"]  # from .spec import ...
    assert "rtrf.cameras" in graph["pipeline.handoffs"]  # absolute
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle_between_modules():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_rtrf_never_imports_pipeline():
    bad = {
        m: sorted(d for d in deps if d.split(".")[0] == "pipeline")
        for m, deps in import_graph().items()
        if m.split(".")[0] == "rtrf"
    }
    bad = {m: d for m, d in bad.items() if d}
    assert bad == {}, f"rtrf modules importing pipeline: {bad}"
