"""The library stays readable: modules a reader can hold in their head, functions that fit on a screen.

The limits are the brief's (modules under ~600 lines, functions under ~80):
:data:`MAX_MODULE_LINES` physical lines per module of ``forcectl/`` and
:data:`MAX_BODY_LINES` lines per function or method body, counted from the
first statement after the docstring to the last line of the body (comments
and blank lines inside it count; the signature, decorators and docstring do
not). A failure lists every offender, largest first.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "forcectl"
MAX_MODULE_LINES = 600
MAX_BODY_LINES = 80


def _modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def body_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines of a function's body without its docstring (0 for a body that is only a docstring)."""
    body = node.body
    first = body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        body = body[1:]
    if not body:
        return 0
    end = body[-1].end_lineno
    assert end is not None
    return end - body[0].lineno + 1


def long_modules(limit: int = MAX_MODULE_LINES) -> list[tuple[int, str]]:
    """``(lines, path)`` of every library module longer than ``limit`` lines, longest first."""
    out = []
    for path in _modules():
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n > limit:
            out.append((n, str(path.relative_to(PACKAGE.parent))))
    return sorted(out, reverse=True)


def long_functions(limit: int = MAX_BODY_LINES) -> list[tuple[int, str]]:
    """``(body lines, "path:line name")`` of every library function whose body exceeds ``limit``, longest first."""
    out = []
    for path in _modules():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = body_lines(node)
                if n > limit:
                    out.append((n, f"{path.relative_to(PACKAGE.parent)}:{node.lineno} {node.name}"))
    return sorted(out, reverse=True)


def _listing(rows: list[tuple[int, str]]) -> str:
    return "\n".join(f"  {n:5d}  {where}" for n, where in rows)


def test_the_counters_measure_what_they_say(tmp_path):
    src = tmp_path / "m.py"
    src.write_text(
        'def f(x):\n    """Doc\n    string."""\n    y = x\n\n    # a comment\n    return y\n\n'
        'def g():\n    """Only a docstring."""\n\nclass C:\n    def h(self):\n        return 1\n',
        encoding="utf-8",
    )
    tree = ast.parse(src.read_text(encoding="utf-8"))
    lengths = {n.name: body_lines(n) for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert lengths == {"f": 4, "g": 0, "h": 1}


def test_library_modules_are_short():
    offenders = long_modules()
    assert not offenders, f"{len(offenders)} library modules exceed {MAX_MODULE_LINES} lines:\n{_listing(offenders)}"


def test_library_functions_are_short():
    offenders = long_functions()
    assert not offenders, (
        f"{len(offenders)} library functions have a body over {MAX_BODY_LINES} lines "
        f"(docstring excluded):\n{_listing(offenders)}"
    )
