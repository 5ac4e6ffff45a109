"""Modules keep to each other's public names; result codes are decoded through their named enums.

Two source checks over ``forcectl/`` (AST, no import):

- no module reads or assigns another object's private attribute (``x._name``
  where ``x`` is not ``self`` / ``cls`` and no class of the same module defines
  ``_name``), and no module imports a ``_private`` name from another module of
  forcectl (private *modules* such as ``forcectl._checks`` are the package's
  shared internals; their public names are what they offer);
- no result code is unpacked with arithmetic (``code // 4 % 8``,
  ``(code >> 13) & 3``): flags and states are named enums owned by their module
  (e.g. :class:`forcectl.safety.tick.CheckFlag`).

Each exception is listed below with its reason; the list is meant to stay short.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "forcectl"

# The public API of named tuples carries an underscore so it cannot clash with a field name.
_NAMEDTUPLE_API = {"_replace", "_asdict", "_fields", "_make", "_field_defaults"}

# (module path, private attribute): why the module may touch it.
INTENDED_PRIVATE_ACCESS = {
    ("forcectl/_jit.py", "_cache"): (
        "numba's Dispatcher has no public setter for the cache of one kernel; njit fills the slot "
        "cache=True would fill, so each kernel's cache folder is decided per kernel, not through "
        "numba's process-wide config (issue 11, item 4)"
    ),
}

# (module path, expression as ast.unparse writes it): why a literal shift-and-mask is not a result code.
INTENDED_BIT_ARITHMETIC = {
    ("forcectl/twin/loaders/png.py", "uniq >> 16 & 255"): "unpacks 24-bit RGB colours of a PNG, not a result code",
    ("forcectl/twin/loaders/png.py", "uniq >> 8 & 255"): "unpacks 24-bit RGB colours of a PNG, not a result code",
}


def _own_attributes(tree: ast.Module) -> set[str]:
    """Names the module's own classes define: methods, class attributes, ``self.x = ...``, ``__slots__`` strings."""
    names: set[str] = set()
    for cls in (n for n in ast.walk(tree) if isinstance(n, ast.ClassDef)):
        for node in ast.walk(cls):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                names.add(node.name)
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
                names.add(node.attr)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                names.add(node.id)
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.startswith("_"):
                names.add(node.value)  # __slots__ entries, object.__setattr__(self, "_x", ...)
    return names


def _is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def private_access(source: str, module: str) -> list[str]:
    """Private attribute reads and writes on other objects, and private names imported from forcectl modules."""
    tree = ast.parse(source)
    own = _own_attributes(tree)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _is_private(node.attr):
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            if node.attr in _NAMEDTUPLE_API or (module, node.attr) in INTENDED_PRIVATE_ACCESS:
                continue
            if node.attr in own and isinstance(node.ctx, ast.Load):
                continue
            found.append(f"{module}:{node.lineno}: {ast.unparse(node)}")
        elif isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("forcectl")):
            for alias in node.names:
                if _is_private(alias.name):
                    found.append(
                        f"{module}:{node.lineno}: from {'.' * node.level}{node.module or ''} import {alias.name}"
                    )
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in ("getattr", "setattr", "hasattr")
            and len(node.args) > 1
            and not (isinstance(node.args[0], ast.Name) and node.args[0].id in ("self", "cls"))
            and isinstance(node.args[1], ast.Constant)
            and isinstance(node.args[1].value, str)
            and _is_private(node.args[1].value)
        ):
            found.append(f"{module}:{node.lineno}: {ast.unparse(node)}")
    return found


def _int_literal(node: ast.expr) -> bool:
    return isinstance(node, ast.Constant) and type(node.value) is int


def bit_arithmetic(source: str, module: str) -> list[str]:
    """``a // 4 % 8`` and ``(a >> 13) & 3`` with literal numbers: a code's layout decoded by hand.

    A module that owns a code decodes it through named constants and functions
    (e.g. :func:`forcectl.safety.sensors.nonfinite_element`); magic numbers
    mean the layout leaked into another module.
    """
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.BinOp) or not _int_literal(node.right):
            continue
        left = node.left
        if not isinstance(left, ast.BinOp) or not _int_literal(left.right):
            continue
        div_mod = isinstance(node.op, ast.Mod) and isinstance(left.op, ast.FloorDiv)
        shift_mask = isinstance(node.op, ast.BitAnd) and isinstance(left.op, ast.RShift)
        if div_mod or shift_mask:
            if (module, ast.unparse(node)) not in INTENDED_BIT_ARITHMETIC:
                found.append(f"{module}:{node.lineno}: {ast.unparse(node)}")
    return found


def _modules() -> list[tuple[str, str]]:
    return [(str(p.relative_to(ROOT)), p.read_text(encoding="utf-8")) for p in sorted(PACKAGE.rglob("*.py"))]


def test_no_module_reads_another_modules_private_names():
    found = [hit for module, source in _modules() for hit in private_access(source, module)]
    assert not found, "private names used across modules:\n" + "\n".join(found)


def test_result_codes_are_not_decoded_arithmetically():
    found = [hit for module, source in _modules() for hit in bit_arithmetic(source, module)]
    assert not found, "codes unpacked by hand (use the owner's named enum):\n" + "\n".join(found)


def test_the_exceptions_still_exist():
    """An exception whose code is gone leaves the list (the lists only shrink)."""
    sources = dict(_modules())
    for module, attr in INTENDED_PRIVATE_ACCESS:
        assert f".{attr}" in sources[module], f"{module} no longer touches {attr}: drop the exception"
    for module, expr in INTENDED_BIT_ARITHMETIC:
        exprs = {ast.unparse(n) for n in ast.walk(ast.parse(sources[module])) if isinstance(n, ast.BinOp)}
        assert expr in exprs, f"{module} no longer computes {expr}: drop the exception"


def test_the_checks_find_what_they_look_for():
    """The scanners catch each shape they are meant to catch, and let the allowed ones through."""
    bad = """
from .twin import _twin_step
from forcectl.safety.latch import _bump
import numpy as np

class Mine:
    def __init__(self):
        self._own = 1

    def same_class(self, other):
        return other._own

def reach(bu, fl, latch):
    latch._ctr = fl._buf
    return bu._ist, getattr(bu, "_geo"), bu.row._replace(a=1)._asdict()
"""
    found = private_access(bad, "forcectl/example.py")
    assert sorted(f.split(": ", 1)[1] for f in found) == sorted(
        [
            "from .twin import _twin_step",
            "from forcectl.safety.latch import _bump",
            "latch._ctr",
            "fl._buf",
            "bu._ist",
            "getattr(bu, '_geo')",
        ]
    )
    codes = (
        "stage = code // 4 % 8 - 1\nkind = (code >> 13) & 3\n"
        "ok = (code >> SHIFT) & BITS, (seen >> r) & 1, n // k % 2, code & 3\n"
    )
    found = bit_arithmetic(codes, "forcectl/example.py")
    assert sorted(f.split(": ", 1)[1] for f in found) == ["code // 4 % 8", "code >> 13 & 3"]
