"""The documentation tells the truth and builds: the site (mkdocs --strict), the README's shape, no outside links."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_docs_site_builds_strict(tmp_path):
    """Broken links, unknown cross-references, docstring warnings or an unlisted page fail the build."""
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=280,
        env={**__import__("os").environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-4000:]}"
    site = tmp_path / "site"
    for page in ["index.html", "benchmarks/index.html", "guide/cli/index.html", "api/index.html"]:
        assert (site / page).is_file(), page
    cli = (site / "guide/cli/index.html").read_text(encoding="utf-8")
    assert "forcectl study" in cli and "--seeds" in cli, "the generated CLI reference is missing"
    api = (site / "api/study/execution/index.html").read_text(encoding="utf-8")
    assert "run_study" in api, "the API reference did not render the docstrings"
    _every_export_is_documented(site)


PACKAGES = [
    "forcectl",
    "forcectl.admittance",
    "forcectl.hal",
    "forcectl.io",
    "forcectl.lab",
    "forcectl.metrics",
    "forcectl.safety",
    "forcectl.sim",
    "forcectl.study",
    "forcectl.twin",
    "forcectl.view",
]


def _every_export_is_documented(site: Path) -> None:
    """Each name a package exports (``__all__``) has an entry in the generated API reference."""
    import importlib

    ids: set[str] = set()
    for page in (site / "api").rglob("*.html"):
        ids |= {i.rsplit(".", 1)[-1] for i in re.findall(r'id="(forcectl[\w.]*)"', page.read_text(encoding="utf-8"))}
    missing = {}
    for name in PACKAGES:
        exported = {a for a in importlib.import_module(name).__all__ if not a.startswith("__")}
        gone = exported - ids
        if gone:
            missing[name] = sorted(gone)
    assert not missing, f"exported names without an API reference entry: {missing}"


def test_every_docs_page_is_in_the_nav():
    """Each folder's .nav.yml ends with a glob, so a page added later is listed without editing the nav."""
    for nav in [ROOT / "docs/.nav.yml", *sorted((ROOT / "docs").glob("*/.nav.yml"))]:
        text = nav.read_text(encoding="utf-8")
        assert 'glob: "*"' in text, f"{nav} has no catch-all glob"
        for name in re.findall(r"^\s*-\s+(?:[^:\n]+:\s+)?([\w./-]+\.md)\s*$", text, flags=re.M):
            assert (nav.parent / name).is_file(), f"{nav} lists {name}, which does not exist"


def test_readme_is_a_front_door():
    lines = README.splitlines()
    assert len(lines) <= 300, f"README.md has {len(lines)} lines (at most 300)"
    assert README.count("```") % 2 == 0, "README.md has an unclosed code block"
    quick = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = quick.split("```bash", 1)[1].split("```", 1)[0]
    commands = [c for c in block.strip().splitlines() if c.strip() and not c.lstrip().startswith("#")]
    assert len(commands) == 2, f"the quick start must have exactly two commands, has {commands}"
    assert commands[0].startswith("python -m pip install .") and "forcectl demo" in commands[0]
    assert "pytest" in commands[1]


def test_no_links_outside_the_repository():
    """The README, DEVELOPERS.md and the docs cite only files of the repository."""
    texts = {"README.md": README, "DEVELOPERS.md": (ROOT / "DEVELOPERS.md").read_text(encoding="utf-8")}
    texts.update({str(p.relative_to(ROOT)): p.read_text(encoding="utf-8") for p in (ROOT / "docs").rglob("*.md")})
    for name, text in texts.items():
        for bad in ("SIMULATION.md", "ARCHITECTURE.md", "STYLE.md", "SAFETY.md", "../shared", "/work/"):
            assert bad not in text, f"{name} cites {bad!r}, which is not in the repository"
    for name in ("README.md", "DEVELOPERS.md"):
        for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", texts[name]):
            if re.match(r"[a-z]+://", target):
                continue
            assert (ROOT / target).exists(), f"{name} links {target}, which does not exist"


def test_docstrings_carry_no_timings_or_history():
    """Measured figures live in docs/benchmarks.md, history in the commit log, not in docstrings."""
    import ast

    pattern = re.compile(
        r"\d\s?us\b|\bus median\b|\b[Mm]easured (here|on this|in this round|at load)\b|\bbefore (this|the) (round|kernels)\b|\bcommit [0-9a-f]{7}"
    )
    offenders = []
    for path in sorted((ROOT / "forcectl").rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                doc = ast.get_docstring(node, clean=False) or ""
                for m in pattern.finditer(doc):
                    offenders.append(f"{path.relative_to(ROOT)}:{getattr(node, 'name', '<module>')}: {m.group(0)!r}")
    assert not offenders, "timing figures or history in docstrings:\n" + "\n".join(offenders)


def test_the_tick_page_names_modules_and_names_that_exist():
    """docs/design/the-tick.md (the stages of a tick and their owners) names only modules and API that exist."""
    import importlib

    page = (ROOT / "docs" / "design" / "the-tick.md").read_text(encoding="utf-8")
    paths = set(re.findall(r"`([a-z_/]+\.py)`", page))
    assert len(paths) >= 20, f"the page names only {sorted(paths)}"
    missing = sorted(p for p in paths if not (ROOT / "forcectl" / p).is_file() and not (ROOT / p).is_file())
    assert not missing, f"the-tick.md names modules that do not exist: {missing}"
    for dotted in set(re.findall(r"`(forcectl(?:\.[A-Za-z_]+)+)", page)):
        parts = dotted.split(".")
        for cut in range(len(parts), 0, -1):  # the longest importable prefix, then attributes
            try:
                obj = importlib.import_module(".".join(parts[:cut]))
            except ImportError:
                continue
            for attr in parts[cut:]:
                assert hasattr(obj, attr), f"the-tick.md names {dotted}, but {attr!r} is missing"
                obj = getattr(obj, attr)
            break
    for name in ("GainSchedule", "StructureClassifier", "ForceEstimator", "SafetySupervisor", "AdmittanceSolver"):
        assert name in page, f"the-tick.md does not name {name}"
    assert "design/the-tick.md" in (ROOT / "docs" / "index.md").read_text(encoding="utf-8")
