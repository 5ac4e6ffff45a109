"""MkDocs hook: one API reference page per public module of ``forcectl``, generated at build time.

``api/index.md`` is the top-level package, ``api/<sub>/index.md`` a
subpackage (its docstring, the functions and classes its ``__init__`` itself
defines, and links to its modules; the names it re-exports are documented on
their modules' pages), ``api/<sub>/<module>.md`` a module with every public member, rendered by mkdocstrings from the
docstrings. Modules and packages whose name starts with an underscore, and
the subcommand modules of ``forcectl.cli`` (their reference is the generated
command-line page), are left out. A module added to the package appears
without editing anything here.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

PACKAGE = "forcectl"
SKIP_CHILDREN = {"forcectl.cli"}  # documented by the generated CLI page
_PACKAGES: set[str] = set()  # dotted names of the packages found by the last on_files


def _modules(root: Path) -> list[tuple[str, bool]]:
    """(dotted name, is a package) of every public module under ``root``, packages first."""
    out: list[tuple[str, bool]] = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root.parent).with_suffix("")
        parts = list(rel.parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        if any(p.startswith("_") for p in parts) or parts[-1] == "__main__":
            continue
        dotted = ".".join(parts)
        if any(dotted.startswith(s + ".") for s in SKIP_CHILDREN):
            continue
        out.append((dotted, is_pkg))
    return out


def own_members(init: Path) -> list[str]:
    """Public functions, classes and documented constants defined in a package's ``__init__.py`` itself.

    A constant counts when a string literal follows its assignment (its
    docstring); names the package only re-exports are left to their modules.
    """
    body = ast.parse(init.read_text(encoding="utf-8")).body
    out = []
    for node, after in zip(body, [*body[1:], None], strict=True):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.append(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)) and _is_docstring(after):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            out += [t.id for t in targets if isinstance(t, ast.Name)]
    return [n for n in out if not n.startswith("_")]


def _is_docstring(node: ast.stmt | None) -> bool:
    return isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)


def _page(dotted: str, is_pkg: bool, children: list[str], own: list[str] | None = None) -> str:
    if not is_pkg:
        return f"# `{dotted}`\n\n::: {dotted}\n"
    members = "[" + ", ".join(own) + "]" if own else "false"
    lines = [
        f"# `{dotted}`",
        "",
        f"::: {dotted}",
        "    options:",
        f"      members: {members}",
        "      show_root_heading: false",
        "",
    ]
    if children:
        lines += ["## Modules", ""]
        lines += [f"- [`{c}`]({c.rsplit('.', 1)[1]}{'/index' if c in _PACKAGES else ''}.md)" for c in children]
    return "\n".join(lines) + "\n"


def _uri(dotted: str, is_pkg: bool) -> str:
    parts = dotted.split(".")[1:]
    return "/".join(["api", *parts, "index.md"]) if is_pkg else "/".join(["api", *parts]) + ".md"


def on_files(files: Files, config: Any) -> Files:
    """MkDocs event: add the generated API pages (and a title for each API folder)."""
    root = Path(config["config_file_path"]).parent / PACKAGE
    mods = _modules(root)
    _PACKAGES.clear()
    _PACKAGES.update(d for d, p in mods if p)
    for dotted, is_pkg in mods:
        children = [d for d, _ in mods if d.rsplit(".", 1)[0] == dotted and d != dotted] if is_pkg else []
        own = own_members(root.parent.joinpath(*dotted.split("."), "__init__.py")) if is_pkg else None
        files.append(File.generated(config, _uri(dotted, is_pkg), content=_page(dotted, is_pkg, children, own)))
        if is_pkg:
            folder = _uri(dotted, True).rsplit("/", 1)[0]
            title = "API reference" if dotted == PACKAGE else dotted
            nav = f'title: "{title}"\nnav:\n  - index.md\n  - glob: "*"\n    ignore_no_matches: true\n'
            files.append(File.generated(config, f"{folder}/.nav.yml", content=nav))
    return files
