"""The docs are true to the tree: the package table of docs/architecture.md, the design citations.

- Every package of the repository has a row in the table of "Layers and packages" in
  ``docs/architecture.md``, every row is a package (or ``deploy/``), every module named in a
  row exists (``mod``, ``sub/``, ``sub/mod``, ``mod.Name`` with ``Name`` defined at the top of
  ``mod``) and every module and sub-package at the top of a package is named in its row.
- Every citation of the design points into the repository (``docs/design.md section N``, not
  the team's notes outside it), and every section cited is a heading of ``docs/design.md``.

Pure: files are read as text and Python modules parsed with ``ast``; nothing is imported.
"""

from __future__ import annotations

import ast
import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ARCHITECTURE = ROOT / "docs" / "architecture.md"
DESIGN = ROOT / "docs" / "design.md"

ROW = re.compile(r"^\| `([A-Za-z_][\w-]*)/` \| (.*) \|\s*$")
# a module reference inside a row: `mod`, `mod.Name`, `sub/`, `sub/mod`, `sub/mod.Name`
REF = re.compile(r"^[a-z_][a-z0-9_]*(?:/[a-z_][a-z0-9_]*)*(?:\.[A-Za-z_]\w*)?/?$")
FILE_REF = re.compile(r"^[\w.-]+/?$")  # a file or folder of deploy/

# a citation of the team's notes instead of the repository's docs/design.md
STALE_CITATION = re.compile(r"DESIGN(?:\.md)?,? ?(?:section|§|\d)")
CITATION = re.compile(r"docs/design\.md,? (?:section |§ ?)(\d+(?:\.\d+)*)")
HEADING = re.compile(r"^#{2,4} (\d+(?:\.\d+)*)\.? ", re.M)
TEXT_SUFFIXES = {".py", ".md", ".json5", ".toml", ".sh", ".txt", ".yaml", ".yml", ".cfg", ".ini"}
SKIP_DIRS = {"__pycache__", "node_modules", "runs"}


def _table() -> dict[str, str]:
    """The package table's rows: package name -> its "what is in it" cell."""
    text = ARCHITECTURE.read_text(encoding="utf-8")
    start = text.index("## Layers and packages")
    end = text.index("\n## ", start + 1)
    rows = {}
    for line in text[start:end].splitlines():
        m = ROW.match(line)
        if m:
            assert m.group(1) not in rows, f"{m.group(1)}/ has two rows"
            rows[m.group(1)] = m.group(2)
    return rows


def _tree_packages() -> set[str]:
    """The repository's top-level Python packages, the tests left out."""
    return {p.name for p in ROOT.iterdir()
            if p.is_dir() and (p / "__init__.py").is_file() and p.name != "tests"}


def _top_names(module: Path) -> set[str]:
    """Names defined at the top of a module (classes, functions, assignments, imports)."""
    tree = ast.parse(module.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets if isinstance(t, ast.Name))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, ast.ImportFrom | ast.Import):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
    return names


def _ref_problem(pkg: Path, ref: str) -> str | None:
    """Why the reference ``ref`` of package ``pkg``'s row does not exist (None: it does)."""
    if (ROOT / ref).exists():  # a path of the repository, e.g. scripts/bootstrap.sh
        return None
    is_dir = ref.endswith("/")
    path, _, attr = ref.rstrip("/").partition(".")
    base = pkg / path
    if is_dir:
        return None if (base / "__init__.py").is_file() else f"no package {pkg.name}/{path}/"
    module = base.with_suffix(".py")
    if not module.is_file():
        module = base / "__init__.py"
        if not module.is_file():
            return f"no module {pkg.name}/{path}.py"
    if attr and attr not in _top_names(module):
        return f"{pkg.name}/{path}.py defines no {attr}"
    return None


def _refs(cell: str) -> list[str]:
    return [t for t in re.findall(r"`([^`]+)`", cell) if REF.match(t)]


def test_every_package_has_a_row_and_every_row_a_package() -> None:
    rows = set(_table())
    packages = _tree_packages()
    assert packages - rows == set(), "packages without a row in docs/architecture.md"
    assert rows - packages - {"deploy"} == set(), "rows naming no package of the tree"
    assert "deploy" in rows


def test_every_module_named_exists() -> None:
    problems = []
    for name, cell in _table().items():
        pkg = ROOT / name
        if name == "deploy":
            for token in re.findall(r"`([^`]+)`", cell):
                if FILE_REF.match(token) and not (pkg / token).exists():
                    problems.append(f"no file deploy/{token}")
            continue
        for ref in _refs(cell):
            problem = _ref_problem(pkg, ref)
            if problem:
                problems.append(f"{name}/ row, `{ref}`: {problem}")
    assert problems == []


def test_every_module_of_a_package_is_named_in_its_row() -> None:
    missing = []
    for name, cell in _table().items():
        pkg = ROOT / name
        if name == "deploy":
            named = {t.rstrip("/") for t in re.findall(r"`([^`]+)`", cell) if FILE_REF.match(t)}
            entries = {p.name for p in pkg.iterdir() if not p.name.startswith(".")}
        else:
            named = {re.split(r"[./]", ref)[0] for ref in _refs(cell)}
            entries = {p.stem for p in pkg.glob("*.py")
                       if p.name not in ("__init__.py", "__main__.py")}
            entries |= {p.name for p in pkg.iterdir()
                        if p.is_dir() and (p / "__init__.py").is_file()}
        missing += [f"{name}/{e}" for e in sorted(entries - named)]
    assert missing == [], "not named in docs/architecture.md's package table"


def test_the_controller_has_no_quintic_of_its_own() -> None:
    """The quintic of Eq. (12)-(13) is shared (services/quintic.py), as the table says."""
    table = _table()
    assert (ROOT / "services" / "quintic.py").is_file()
    assert "`quintic`" in table["services"]
    assert "`quintic`" not in table["controller_service"]


def _text_files() -> list[Path]:
    out = []
    for dirpath, dirnames, filenames in os.walk(ROOT):
        dirnames[:] = [d for d in dirnames if not d.startswith(".") and d not in SKIP_DIRS]
        out += [Path(dirpath) / f for f in filenames if Path(f).suffix in TEXT_SUFFIXES]
    return sorted(out)


def test_every_design_citation_points_into_the_repository() -> None:
    stale = []
    for f in _text_files():
        if f == Path(__file__).resolve():
            continue
        for i, line in enumerate(f.read_text(encoding="utf-8", errors="replace").splitlines()):
            if STALE_CITATION.search(line):
                stale.append(f"{f.relative_to(ROOT)}:{i + 1}: {line.strip()}")
    assert stale == [], "cite docs/design.md section N instead"


def test_every_cited_section_is_in_the_design() -> None:
    sections = set(HEADING.findall(DESIGN.read_text(encoding="utf-8")))
    cited: dict[str, str] = {}
    for f in _text_files():
        for n in CITATION.findall(f.read_text(encoding="utf-8", errors="replace")):
            cited.setdefault(n, str(f.relative_to(ROOT)))
    assert cited, "no citation of docs/design.md found"
    missing = {n: where for n, where in cited.items() if n not in sections}
    assert missing == {}, f"sections cited but not in docs/design.md ({sorted(sections)})"
    assert {"1", "2", "3", "3.3", "4", "5", "6", "7"} <= sections
