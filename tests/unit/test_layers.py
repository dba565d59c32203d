"""The import order of docs/architecture.md, checked: no module imports a higher layer, no two
modules import each other, every module is in the table.

The checker reads the layer table of the "Import order" section (first column the layer, second the
modules relative to ``skinsim``, ``(pkg)`` meaning a package and all its submodules) and walks every
``.py`` file under ``skinsim/``, ``forms/`` (``skinsim.forms``) and ``cases/`` (``skinsim.cases``) with
:mod:`ast`: every ``import`` and ``from ... import`` anywhere in a file counts (inside functions too),
relative imports are resolved, and ``from . import x`` means the submodule ``x`` when there is one.
There is no exception list: a violation is fixed in the code (or the table changed in the docs).
"""

from __future__ import annotations

import ast
import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: source folder → the package it is installed as (pyproject.toml's package-dir)
SOURCES = {"skinsim": "skinsim", "forms": "skinsim.forms", "cases": "skinsim.cases"}


@dataclass(frozen=True)
class Entry:
    """One module of the layer table: its layer, and whether it stands for a whole package."""

    layer: int
    package: bool


@dataclass(frozen=True)
class Import:
    """One import statement's target inside the project: who imports what, where."""

    importer: str
    target: str
    path: str
    line: int


def layer_table(markdown: str) -> dict[str, Entry]:
    """``{module relative to skinsim: Entry}`` from the "Import order" section's table."""
    section = re.search(r"^## Import order.*?$(.*?)(?=^## |\Z)", markdown, re.S | re.M)
    if section is None:
        raise ValueError("docs/architecture.md: no '## Import order' section")
    table = {}
    for line in section.group(1).splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 2 or not cells[0].isdigit():
            continue
        for name, package in re.findall(r"`([^`]+)`(\s*\(pkg\))?", cells[1]):
            if name in table:
                raise ValueError(f"docs/architecture.md: {name!r} is in layers {table[name].layer} "
                                 f"and {cells[0]}")
            table[name] = Entry(int(cells[0]), bool(package))
    if not table:
        raise ValueError("docs/architecture.md: the 'Import order' section has no layer table")
    return table


def module_files(root: Path) -> dict[str, Path]:
    """``{dotted module name: file}`` for every ``.py`` under the source folders of ``root``."""
    modules = {}
    for folder, package in SOURCES.items():
        for path in sorted((root / folder).rglob("*.py")):
            parts = list(path.relative_to(root / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join([package, *parts])] = path
    return modules


def _package_of(module: str, path: Path) -> str:
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _known(name: str, modules) -> str | None:
    """The longest prefix of ``name`` that is a module of the tree (``a.b.attr`` → ``a.b``)."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in modules:
            return candidate
    return None


def imports(root: Path) -> list[Import]:
    """Every import inside the project, from every file of ``root``'s source folders."""
    modules = module_files(root)
    out = []
    for module, path in modules.items():
        shown = path.relative_to(root).as_posix()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = _package_of(module, path).split(".")
                    anchor = anchor[:len(anchor) - (node.level - 1)]
                    base = ".".join(anchor + ([base] if base else []))
                # ``from a import b``: the submodule a.b when there is one, else module a
                names = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                         for alias in node.names]
            else:
                continue
            for name in dict.fromkeys(names):
                target = _known(name, modules)
                if target is not None and target != module:
                    out.append(Import(module, target, shown, node.lineno))
    return out


def layer_of(module: str, table: dict[str, Entry]) -> int | None:
    """The layer of a dotted module name: its own row, or the row of a ``(pkg)`` it lies in."""
    relative = "__init__" if module == "skinsim" else module.removeprefix("skinsim.")
    if relative in table:
        return table[relative].layer
    parts = relative.split(".")
    for n in range(len(parts) - 1, 0, -1):
        entry = table.get(".".join(parts[:n]))
        if entry is not None and entry.package:
            return entry.layer
    return None


def _strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of ``graph`` with more than one node."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _shortest_cycle(start: str, graph: dict[str, set[str]], within: set[str]) -> list[str]:
    """The shortest path ``start → … → start`` inside ``within`` (breadth first)."""
    previous, frontier = {}, [start]
    while frontier:
        following = []
        for v in frontier:
            for w in sorted(graph.get(v, ())):
                if w not in within or w in previous:
                    continue
                previous[w] = v
                if w == start:
                    path = [start]
                    while path[-1] != start or len(path) == 1:
                        path.append(previous[path[-1]])
                    return path[::-1]
                following.append(w)
        frontier = following
    raise AssertionError(f"{start} is on no cycle")


def violations(root: Path) -> dict[str, list[str]]:
    """``{'missing': [...], 'upward': [...], 'cycles': [...]}``: one line per violation in ``root``."""
    table = layer_table((root / "docs" / "architecture.md").read_text(encoding="utf-8"))
    modules = module_files(root)
    found = imports(root)
    missing = [f"{path.relative_to(root).as_posix()}: {module} is not in the layer table of "
               f"docs/architecture.md" for module, path in modules.items()
               if layer_of(module, table) is None]
    upward = []
    for imp in found:
        mine, theirs = layer_of(imp.importer, table), layer_of(imp.target, table)
        if mine is not None and theirs is not None and theirs > mine:
            upward.append(f"{imp.path}:{imp.line} imports {imp.target} (layer {theirs}) "
                          f"from layer {mine}")
    graph: dict[str, set[str]] = {}
    where: dict[tuple[str, str], Import] = {}
    for imp in found:
        graph.setdefault(imp.importer, set()).add(imp.target)
        where.setdefault((imp.importer, imp.target), imp)
    cycles = []
    for component in _strongly_connected(graph):
        members = set(component)
        pairs = [(a, b) for a in component for b in component
                 if a < b and b in graph.get(a, ()) and a in graph.get(b, ())]
        loops = [[a, b, a] for a, b in pairs] or [_shortest_cycle(component[0], graph, members)]
        for loop in loops:
            steps = [where[(a, b)] for a, b in zip(loop[:-1], loop[1:], strict=True)]
            cycles.append(f"{steps[0].path}:{steps[0].line} imports {steps[0].target}, which imports "
                          + ", which imports ".join(f"{s.target} ({s.path}:{s.line})" for s in steps[1:])
                          + " (a cycle)")
    return {"missing": missing, "upward": upward, "cycles": cycles}


# ------------------------------------------------------------------------------ the project


@pytest.fixture(scope="module")
def project():
    return violations(ROOT)


def test_every_module_is_in_the_layer_table(project):
    assert not project["missing"], "\n" + "\n".join(project["missing"])


def test_no_module_imports_a_higher_layer(project):
    assert not project["upward"], "\n" + "\n".join(project["upward"])


def test_no_two_modules_import_each_other(project):
    assert not project["cycles"], "\n" + "\n".join(project["cycles"])


def test_the_table_has_every_layer_of_the_docs():
    table = layer_table((ROOT / "docs" / "architecture.md").read_text(encoding="utf-8"))
    assert sorted({e.layer for e in table.values()}) == list(range(9))
    assert table["cases"] == Entry(7, True) and table["validation"] == Entry(5, False)


# ------------------------------------------------------------------------------ the checker


TABLE = """\
# architecture

## Import order (checked)
| layer | modules | what it is |
|---|---|---|
| 0 | `__init__`, `low` | the bottom |
| 1 | `mid`, `tools` (pkg), `peer_a`, `peer_b` | the middle |
| 2 | `cases` (pkg), `top` | the top |

## Modules
| `skinsim/unlisted.py` | a table row of another section is not a layer |
"""


def tree(tmp_path: Path, files: dict[str, str]) -> Path:
    """A project at ``tmp_path``: the table above and ``files`` (path → source)."""
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "architecture.md").write_text(TABLE, encoding="utf-8")
    for name in ("skinsim", "forms", "cases"):
        (tmp_path / name).mkdir()
    for name, source in files.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(source), encoding="utf-8")
    return tmp_path


CLEAN = {
    "skinsim/__init__.py": "",
    "skinsim/low.py": "import numpy\n",
    "skinsim/mid.py": "from .low import x\nfrom skinsim import low\n",
    "skinsim/tools/__init__.py": "from . import shape\n",
    "skinsim/tools/shape.py": "from ..low import y\n",
    "skinsim/top.py": "from skinsim.cases import thing\nimport skinsim.tools.shape\n",
    "cases/__init__.py": "from skinsim.mid import z\n",
    "cases/thing.py": "from . import helper\nfrom skinsim.tools.shape import s\n",
    "cases/helper.py": "",
}


def test_a_tree_that_keeps_the_order_has_no_violation(tmp_path):
    assert violations(tree(tmp_path, CLEAN)) == {"missing": [], "upward": [], "cycles": []}


def test_the_table_is_read_from_its_section_only():
    table = layer_table(TABLE)
    assert table == {"__init__": Entry(0, False), "low": Entry(0, False), "mid": Entry(1, False),
                     "tools": Entry(1, True), "peer_a": Entry(1, False), "peer_b": Entry(1, False),
                     "cases": Entry(2, True), "top": Entry(2, False)}
    with pytest.raises(ValueError, match="no '## Import order'"):
        layer_table("# nothing here\n")


def test_a_lazy_import_of_a_higher_layer_is_a_violation(tmp_path):
    files = {**CLEAN, "skinsim/peer_a.py": ""}
    files["skinsim/low.py"] = """\
        import numpy


        def later():
            if True:
                from .peer_a import z
            return z
        """
    found = violations(tree(tmp_path, files))
    assert found["upward"] == ["skinsim/low.py:6 imports skinsim.peer_a (layer 1) from layer 0"]
    assert found["missing"] == [] and found["cycles"] == []


@pytest.mark.parametrize("source, target, layer", [
    ("from ..cases import thing\n", "skinsim.cases.thing", 2),       # relative, two levels
    ("from .. import top\n", "skinsim.top", 2),                        # from .. import a module
    ("import skinsim.cases.thing as t\n", "skinsim.cases.thing", 2),
    ("from skinsim.top import name\n", "skinsim.top", 2),
])
def test_relative_and_absolute_imports_resolve_to_the_module(tmp_path, source, target, layer):
    files = dict(CLEAN)
    files["skinsim/tools/shape.py"] = source
    found = violations(tree(tmp_path, files))
    assert found["upward"] == [f"skinsim/tools/shape.py:1 imports {target} (layer {layer}) from layer 1"]


def test_a_package_folder_counts_as_its_package(tmp_path):
    # forms/ is skinsim.forms, cases/ is skinsim.cases: cases importing down is fine, forms is unlisted
    files = {**CLEAN, "forms/__init__.py": "from skinsim.top import t\n"}
    found = violations(tree(tmp_path, files))
    assert found["missing"] == ["forms/__init__.py: skinsim.forms is not in the layer table of "
                                "docs/architecture.md"]
    assert found["upward"] == []  # an unlisted module has no layer to compare


def test_a_module_missing_from_the_table_is_a_violation(tmp_path):
    files = {**CLEAN, "skinsim/newcomer.py": "", "skinsim/mid/__init__.py": ""}
    files.pop("skinsim/mid.py")
    files["skinsim/mid/sub.py"] = ""  # mid is a module in the table, not a (pkg): sub is not covered
    found = violations(tree(tmp_path, files))
    assert found["missing"] == [
        "skinsim/mid/sub.py: skinsim.mid.sub is not in the layer table of docs/architecture.md",
        "skinsim/newcomer.py: skinsim.newcomer is not in the layer table of docs/architecture.md"]


def test_two_modules_of_one_layer_importing_each_other_are_a_cycle(tmp_path):
    files = {**CLEAN, "skinsim/peer_a.py": "from .peer_b import b\n",
             "skinsim/peer_b.py": "\n\ndef f():\n    from skinsim import peer_a\n"}
    found = violations(tree(tmp_path, files))
    assert found["upward"] == []
    assert found["cycles"] == ["skinsim/peer_a.py:1 imports skinsim.peer_b, which imports "
                               "skinsim.peer_a (skinsim/peer_b.py:4) (a cycle)"]


def test_a_longer_cycle_is_named_with_every_step(tmp_path):
    files = {**CLEAN, "skinsim/mid.py": "from .peer_a import a\n",
             "skinsim/peer_a.py": "from .peer_b import b\n",
             "skinsim/peer_b.py": "from . import mid\n"}
    found = violations(tree(tmp_path, files))
    assert found["cycles"] == ["skinsim/mid.py:1 imports skinsim.peer_a, which imports skinsim.peer_b "
                               "(skinsim/peer_a.py:1), which imports skinsim.mid (skinsim/peer_b.py:1) "
                               "(a cycle)"]


def test_from_package_import_name_is_the_submodule_only_when_there_is_one(tmp_path):
    # ``from skinsim.tools import shape`` is the submodule; ``from skinsim.tools import helper``
    # (no such file) is the package itself: both layer 1, and neither imports up from mid
    files = {**CLEAN, "skinsim/mid.py": "from skinsim.tools import shape, helper\n",
             "skinsim/tools/shape.py": "from skinsim import mid\n"}
    found = violations(tree(tmp_path, files))
    assert found["cycles"] == ["skinsim/mid.py:1 imports skinsim.tools.shape, which imports "
                               "skinsim.mid (skinsim/tools/shape.py:1) (a cycle)"]
