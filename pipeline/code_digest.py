"""Which source files compute a stage, and their digests (part of the stage's cache key).

A stage's code is its module and every module of this repository (`rtrf`, `pipeline`) that it
imports, transitively, found statically (`ast`, every `import` and `from ... import` anywhere in a
module, those inside functions too) so that a code change can never reuse a result computed by the
old code. The engine modules of ENGINE_MODULES run every stage but compute none of a stage's
outputs; they are left out, with what they import, so that changing how stages are scheduled,
cached or configured does not re-run every stage (a changed value still changes the parameters).
"""

from __future__ import annotations

import ast
import hashlib
from functools import cache
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("rtrf", "pipeline")
"""The top-level packages of this repository whose modules are hashed."""
ENGINE_MODULES = frozenset(
    {
        "pipeline",
        "pipeline.stages",
        "pipeline.stages.spec",
        "pipeline.dag",
        "pipeline.cache",
        "pipeline.code_digest",
        "pipeline.config",
        "pipeline.errors",
        "pipeline.safe_write",
        "pipeline.runs",
        "pipeline.cli",
    }
)
"""Scheduling, caching, configuration and messages: not part of any stage's code."""


def module_file(name: str, root: Path) -> Path | None:
    """The source file of module `name` under `root` (a module or a package's __init__), or None."""
    base = root.joinpath(*name.split("."))
    for cand in (base.with_suffix(".py"), base / "__init__.py"):
        if cand.is_file():
            return cand
    return None


def _resolve(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    """The absolute module name a `from` import names (relative imports resolved against `module`)."""
    if not node.level:
        return node.module or ""
    parts = module.split(".")
    base = parts if is_package else parts[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _with_parents(name: str) -> list[str]:
    """`a.b.c` -> [a, a.b, a.b.c]: importing a module runs its packages' __init__ too."""
    parts = name.split(".")
    return [".".join(parts[:k]) for k in range(1, len(parts) + 1)]


def imported_modules(name: str, root: Path) -> set[str]:
    """The repository modules that module `name` imports directly (those that exist under `root`)."""
    path = module_file(name, root)
    if path is None:
        return set()
    return {
        m
        for cand in _named_imports(name, path.name == "__init__.py", path.read_text())
        for m in _with_parents(cand)
        if module_file(m, root) is not None
    }


@cache
def _named_imports(name: str, is_package: bool, source: str) -> tuple[str, ...]:
    """Every module name of this repository's packages that `source` (module `name`) imports, or
    might: `from pkg import x` names `pkg` and `pkg.x` (a submodule where one exists)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(node, name, is_package)
            found += [target] + [f"{target}.{a.name}" for a in node.names]
    return tuple(m for m in found if m.split(".")[0] in PACKAGES)


def stage_modules(name: str, root: Path = REPO_ROOT) -> tuple[str, ...]:
    """Module `name` and the repository modules it imports transitively, engine modules left out
    (and not followed), sorted."""
    seen, todo = set(), [name]
    while todo:
        mod = todo.pop()
        if mod in seen:
            continue
        seen.add(mod)
        todo.extend(m for m in imported_modules(mod, root) if m not in ENGINE_MODULES and m not in seen)
    return tuple(sorted(seen))


def code_digests(name: str, root: Path = REPO_ROOT) -> dict[str, str]:
    """module -> sha256 (first 16 hex digits) of its source file, for the code of module `name`
    (`stage_modules`). Read anew on every call: a file edited since is seen."""
    return {m: hashlib.sha256(module_file(m, root).read_bytes()).hexdigest()[:16] for m in stage_modules(name, root)}
