"""The code's own habits, checked: no module over 500 lines and no function over 80 lines in
`rtrf/` and `pipeline/`, unless a `# long: <why>` comment stands on the line above the `def` (or in
the module's first five lines, for a module)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80
WAIVER = "# long:"


def _sources() -> list[Path]:
    return sorted(p for pkg in ("rtrf", "pipeline") for p in (ROOT / pkg).rglob("*.py"))


def _waived(lines: list[str], def_line: int) -> bool:
    """A `# long: why` comment on the line above the def (decorators skipped)."""
    i = def_line - 2
    while i >= 0 and lines[i].lstrip().startswith("@"):
        i -= 1
    return i >= 0 and lines[i].strip().startswith(WAIVER) and len(lines[i].strip()) > len(WAIVER) + 3


def long_code(path: Path, root: Path = ROOT) -> list[str]:
    """'path: what' for each module or function of `path` over its limit without a waiver."""
    text = path.read_text()
    lines = text.splitlines()
    rel = path.relative_to(root)
    found = []
    if len(lines) > MAX_MODULE_LINES and not any(line.startswith(WAIVER) for line in lines[:5]):
        found.append(f"{rel}: {len(lines)} lines (limit {MAX_MODULE_LINES})")
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            if n > MAX_FUNCTION_LINES and not _waived(lines, node.lineno):
                found.append(f"{rel}:{node.lineno} {node.name}: {n} lines (limit {MAX_FUNCTION_LINES})")
    return found


def test_modules_and_functions_within_their_limits():
    found = [item for path in _sources() for item in long_code(path)]
    assert not found, "split these, or say why they must be long in a `# long: why` comment:\n" + "\n".join(found)


def test_the_check_finds_a_long_function_and_honours_a_waiver(tmp_path):
    """The checker itself: an 81-line function is reported, the same with a waiver is not."""
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    plain = tmp_path / "plain.py"
    plain.write_text(f"def f():\n{body}\n")
    waived = tmp_path / "waived.py"
    waived.write_text(f"# long: one table of constants, read top to bottom\ndef f():\n{body}\n")
    assert len(long_code(plain, tmp_path)) == 1 and "f: 81 lines" in long_code(plain, tmp_path)[0]
    assert long_code(waived, tmp_path) == []
