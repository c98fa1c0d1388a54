"""The package's structure, read from the source with ``ast`` (nothing is imported), and the test
data helpers.

* no import cycles between the modules of ``jaxmoc`` (imports inside functions count: a cycle
  there still couples two stages, and DESIGN.md §6 says data moves one way);
* no module reaches into another module's private (underscore) names;
* ``helpers.data_file``: the shared file, else the bundled copy, else skip; under CI, fail.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import helpers
from helpers import BUNDLED, PACKAGE_DATA, data_file

PACKAGE = "jaxmoc"
SOURCE = PACKAGE_DATA.parent  # the jaxmoc/ folder


# -- reading the package -------------------------------------------------------------------------

def module_files(source: Path = SOURCE, package: str = PACKAGE) -> dict[str, Path]:
    """``{dotted module name: file}`` for every ``.py`` under ``source`` (``__init__.py``: the package)."""
    out = {}
    for path in sorted(source.rglob("*.py")):
        parts = list(path.relative_to(source).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join([package, *parts])] = path
    return out


def is_package(name: str, files: dict[str, Path]) -> bool:
    return files[name].name == "__init__.py" or any(m.startswith(name + ".") for m in files)


def ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def private_owner(name: str) -> str | None:
    """For a module path with a private component (``a.b._c.d``), the package owning it (``a.b``)."""
    parts = name.split(".")
    for i, p in enumerate(parts):
        if p.startswith("_") and not (p.startswith("__") and p.endswith("__")):
            return ".".join(parts[:i])
    return None


def is_private(attr: str) -> bool:
    return attr.startswith("_") and not (attr.startswith("__") and attr.endswith("__"))


class Import:
    """One imported thing: ``target`` module, ``name`` taken from it (None for ``import x``), where."""

    def __init__(self, module, target, name, alias, line, text):
        self.module, self.target, self.name, self.alias, self.line, self.text = module, target, name, alias, line, text

    def where(self, files):
        return f"{files[self.module].relative_to(SOURCE.parent)}:{self.line}: {self.text}"


def imports_of(module: str, files: dict[str, Path]) -> list[Import]:
    """Every import of a ``jaxmoc`` module in ``module``'s source, at any depth, relative ones resolved.

    ``from X import n``: ``(X, n)``; ``import a.b``: ``(a.b, None)``. Imports under ``if TYPE_CHECKING:``
    count as well (none exist today).
    """
    path = files[module]
    tree = ast.parse(path.read_text(), str(path))
    own_package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        text = ast.unparse(node) if isinstance(node, (ast.Import, ast.ImportFrom)) else None
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == PACKAGE or a.name.startswith(PACKAGE + "."):
                    out.append(Import(module, a.name, None, a.asname or a.name.partition(".")[0], node.lineno, text))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = own_package.split(".")
                if node.level > 1:
                    base = base[: -(node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target == PACKAGE or target.startswith(PACKAGE + "."):
                for a in node.names:
                    out.append(Import(module, target, a.name, a.asname or a.name, node.lineno, text))
    return out


def import_graph(files: dict[str, Path]) -> dict[str, dict[str, Import]]:
    """``{module: {imported module: the first import making the edge}}``.

    ``from X import n`` makes an edge to ``X.n`` when that is a module, else to ``X`` (``n`` comes
    from ``X``'s namespace). Importing a module also runs its packages' ``__init__``: edges to those
    too, except to packages the importing module itself lies in (they are always initialised first,
    which is not a cycle).
    """
    graph: dict[str, dict[str, Import]] = {m: {} for m in files}
    for m in files:
        for imp in imports_of(m, files):
            if imp.name is not None and f"{imp.target}.{imp.name}" in files:
                explicit = f"{imp.target}.{imp.name}"
            else:
                explicit = imp.target
            targets = [a for a in ancestors(explicit) if a not in ancestors(m) and a != m] + [explicit]
            for t in targets:
                if t in files and t != m:
                    graph[m].setdefault(t, imp)
    return graph


def find_cycles(graph: dict[str, dict]) -> list[tuple[list[str], set[str]]]:
    """``(cycle [a, b, ..., a], its strongly connected component)`` for each component of more than
    one module: the shortest cycle through the component's first module (a component can hold more)."""
    index, low, on_stack, stack, components = {}, {}, set(), [], []
    counter = [0]

    def strongconnect(v):  # Tarjan, recursive: the package has tens of modules
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strongconnect(w)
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
            components.append(set(component))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    cycles = []
    for component in components:
        if len(component) < 2:
            continue
        start = min(component)
        # shortest path from start back to itself inside the component (breadth first)
        previous = {start: None}
        queue = [start]
        found = None
        while queue and found is None:
            v = queue.pop(0)
            for w in sorted(graph[v]):
                if w not in component:
                    continue
                if w == start:
                    found = v
                    break
                if w not in previous:
                    previous[w] = v
                    queue.append(w)
        path = [start]
        v = found
        while v is not None and v != start:
            path.append(v)
            v = previous[v]
        cycles.append(([start] + path[1:][::-1] + [start], component))
    return sorted(cycles, key=lambda c: c[0])


def describe_cycle(cycle, component, graph, files):
    steps = [f"  {a} -> {b}   ({graph[a][b].where(files)})" for a, b in zip(cycle, cycle[1:])]
    text = " -> ".join(cycle) + "\n" + "\n".join(steps)
    if len(component) > len(cycle) - 1:
        text += "\n  (one cycle of the tangle " + ", ".join(sorted(component)) + ")"
    return text


def private_reaches(files: dict[str, Path]) -> list[str]:
    """Places where a module uses another module's underscore names (dunders are fine).

    ``from .x import _y``; ``from .x._impl import y`` (or ``import``) from outside the package that
    owns ``_impl``; ``alias._y`` or ``alias.sub._y`` where ``alias`` is bound to an imported jaxmoc
    module (``from . import quaternions as quat`` then ``quat._something``). Attributes of other
    objects (``self._cache``, ``Class._x``) are not followed.
    """
    found = []
    for m, path in files.items():
        aliases = {}  # local name -> the jaxmoc module it is bound to
        for imp in imports_of(m, files):
            if imp.name is None:
                modules = [imp.target]
                # ``import jaxmoc.a.b`` binds ``jaxmoc``; ``import jaxmoc.a.b as x`` binds x to jaxmoc.a.b
                aliases[imp.alias] = imp.target if imp.alias != imp.target.partition(".")[0] else PACKAGE
            elif f"{imp.target}.{imp.name}" in files:
                modules = [f"{imp.target}.{imp.name}"]
                aliases[imp.alias] = modules[0]
            else:
                modules = [imp.target]
                if is_private(imp.name):
                    found.append((m, imp.line, f"{imp.where(files)}  (private name {imp.name} of {imp.target})"))
            for target in modules:
                owner = private_owner(target)
                if owner is not None and not (m == owner or m.startswith(owner + ".")):
                    found.append((m, imp.line, f"{imp.where(files)}  (private module {target}, owned by {owner})"))
        tree = ast.parse(path.read_text(), str(path))
        attributes = [n for n in ast.walk(tree) if isinstance(n, ast.Attribute)]
        inner = {id(n.value) for n in attributes if isinstance(n.value, ast.Attribute)}
        for node in attributes:
            if id(node) in inner:  # part of a longer chain: the outermost node reports it
                continue
            chain, base = [], node
            while isinstance(base, ast.Attribute):
                chain.append(base.attr)
                base = base.value
            if not isinstance(base, ast.Name) or base.id not in aliases:
                continue
            current = aliases[base.id]
            for attr in reversed(chain):
                if is_private(attr):
                    if current != m:
                        found.append((m, node.lineno, f"{path.relative_to(SOURCE.parent)}:{node.lineno}: "
                                      f"{ast.unparse(node)}  (private name {attr} of {current})"))
                    break
                if f"{current}.{attr}" not in files:
                    break
                current = f"{current}.{attr}"
    return [text for _, _, text in sorted(set(found))]


# -- the checks on jaxmoc ------------------------------------------------------------------------

def test_the_package_is_found():
    files = module_files()
    assert PACKAGE in files and f"{PACKAGE}.bitstream" in files and f"{PACKAGE}.metrics" in files
    assert len(files) > 15


def test_no_import_cycles():
    files = module_files()
    graph = import_graph(files)
    cycles = find_cycles(graph)
    report = "\n".join(describe_cycle(c, comp, graph, files) for c, comp in cycles)
    print(report)
    assert not cycles, f"import cycles among jaxmoc modules:\n{report}"


def test_no_module_reaches_into_private_names():
    reaches = private_reaches(module_files())
    print("\n".join(reaches))
    assert not reaches, "private names used across modules:\n" + "\n".join(reaches)


# -- the checkers themselves, on a made-up package -------------------------------------------------

def write_package(root: Path, sources: dict[str, str]) -> dict[str, Path]:
    for rel, text in sources.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return module_files(root, PACKAGE)


@pytest.fixture
def fake(tmp_path, monkeypatch):
    import test_structure

    monkeypatch.setattr(test_structure, "SOURCE", tmp_path / PACKAGE)
    return lambda sources: write_package(tmp_path / PACKAGE, sources)


def test_cycle_through_an_import_inside_a_function_is_found(fake):
    files = fake({
        "__init__.py": "from .a import f\n",
        "a.py": "from .b import g\ndef f():\n    return g()\n",
        "b.py": "def g():\n    from . import c\n    return c.h()\n",
        "c.py": "import jaxmoc.a\ndef h():\n    return 1\n",
        "d.py": "from .sub.x import y\n",
        "sub/__init__.py": "",
        "sub/x.py": "from ..errors import E\ny = 1\n",
        "errors.py": "class E(Exception):\n    pass\n",
    })
    graph = import_graph(files)
    assert set(graph["jaxmoc.d"]) == {"jaxmoc.sub", "jaxmoc.sub.x"}  # the package __init__ runs too
    assert set(graph["jaxmoc.sub.x"]) == {"jaxmoc.errors"}
    assert "jaxmoc" not in graph["jaxmoc.a"]  # the parent package is initialised first: no edge
    cycles = find_cycles(graph)
    assert cycles == [(["jaxmoc.a", "jaxmoc.b", "jaxmoc.c", "jaxmoc.a"], {"jaxmoc.a", "jaxmoc.b", "jaxmoc.c"})]
    text = describe_cycle(*cycles[0], graph, files)
    assert "jaxmoc/b.py:2: from . import c" in text and "jaxmoc/c.py:1: import jaxmoc.a" in text


def test_no_cycle_in_a_layered_package(fake):
    files = fake({
        "__init__.py": "from .b import g\nfrom . import a\n",
        "a.py": "X = 1\n",
        "b.py": "from .a import X\ndef g():\n    from . import a\n    return a.X\n",
    })
    assert find_cycles(import_graph(files)) == []


def test_private_reaches_are_found(fake):
    files = fake({
        "__init__.py": "__version__ = '1'\n",
        "q.py": "def _inner():\n    pass\ndef outer():\n    return _inner()\n",
        "sub/__init__.py": "from ._impl import run\n",
        "sub/_impl.py": "def run():\n    pass\n",
        "ok.py": "from . import q as quat\nfrom . import __version__\nfrom .sub import run\n"
                 "def f():\n    return quat.outer(), quat.__name__\n",
        "bad1.py": "from .q import _inner\n",
        "bad2.py": "from . import q as quat\ndef f():\n    return quat._inner()\n",
        "bad3.py": "import jaxmoc.q\nx = jaxmoc.q._inner\n",
        "bad4.py": "from .sub._impl import run\n",
    })
    reaches = private_reaches(files)
    assert len(reaches) == 4, reaches
    assert any(r.startswith("jaxmoc/bad1.py:1: from .q import _inner") for r in reaches)
    assert any(r.startswith("jaxmoc/bad2.py:3: quat._inner") for r in reaches)
    assert any(r.startswith("jaxmoc/bad3.py:2: jaxmoc.q._inner") for r in reaches)
    assert any(r.startswith("jaxmoc/bad4.py:1:") and "owned by jaxmoc.sub" in r for r in reaches)


# -- the data helpers ----------------------------------------------------------------------------

@pytest.fixture
def no_shared_data(tmp_path, monkeypatch):
    monkeypatch.setattr(helpers, "DATA", tmp_path / "absent")
    monkeypatch.delenv("CI", raising=False)
    return tmp_path / "absent"


@pytest.mark.parametrize("relative", sorted(BUNDLED))
def test_bundled_copies_stand_in_for_absent_shared_files(no_shared_data, relative):
    assert data_file(relative) == PACKAGE_DATA / BUNDLED[relative]
    assert data_file(relative).is_file()


def test_an_absent_file_without_a_bundled_copy_skips(no_shared_data):
    with pytest.raises(pytest.skip.Exception, match="shared data file missing: .*94_01_max.bvh"):
        data_file("bvh/94_01_max.bvh")


@pytest.mark.parametrize("ci", ["1", "true", "TRUE", "yes", "Yes"])
@pytest.mark.parametrize("relative", ["bvh/94_01_max.bvh", "bvh/131_02_max.bvh", "asfamc/09.asf"])
def test_under_ci_an_absent_shared_file_fails_even_with_a_bundled_copy(no_shared_data, monkeypatch, ci, relative):
    monkeypatch.setenv("CI", ci)
    with pytest.raises(pytest.fail.Exception, match="shared data file missing"):
        data_file(relative)


@pytest.mark.parametrize("ci", ["", "0", "false", "no"])
def test_ci_values_that_are_not_ci(no_shared_data, monkeypatch, ci):
    monkeypatch.setenv("CI", ci)
    assert data_file("bvh/131_02_max.bvh") == PACKAGE_DATA / "131_02_walk.bvh"
    with pytest.raises(pytest.skip.Exception):
        data_file("bvh/94_01_max.bvh")


@pytest.mark.parametrize("ci", ["", "true"])
def test_a_present_shared_file_wins_over_the_bundled_copy(tmp_path, monkeypatch, ci):
    monkeypatch.setattr(helpers, "DATA", tmp_path)
    monkeypatch.setenv("CI", ci)
    (tmp_path / "bvh").mkdir()
    (tmp_path / "bvh" / "131_02_max.bvh").write_text("HIERARCHY\n")
    assert data_file("bvh/131_02_max.bvh") == tmp_path / "bvh" / "131_02_max.bvh"


@pytest.mark.parametrize("relative", sorted(BUNDLED))
def test_bundled_copies_are_byte_identical_to_the_shared_files(relative):
    shared = helpers.DATA / relative
    if not shared.exists():
        if helpers.in_ci():
            pytest.fail(f"shared data file missing: {shared}")
        pytest.skip(f"no shared data to compare with: {shared}")
    assert (PACKAGE_DATA / BUNDLED[relative]).read_bytes() == shared.read_bytes()
