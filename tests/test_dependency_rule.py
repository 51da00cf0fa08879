"""The dependency rule (DESIGN.md): runtime imports no torch and nothing from other parts, starts no
process of another part, and no part has an import circle."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from conftest import REPO

FORBIDDEN = ("torch", "torchvision", "vitac.train", "vitac.export", "vitac.server")

#: Root folder -> the package it installs as (pyproject.toml package-dir).
PARTS = {"runtime": "vitac.runtime", "train": "vitac.train", "export": "vitac.export", "server": "vitac.server",
         "vitac": "vitac"}

#: Part -> the parts whose code it may neither import nor start as a process.
OTHER_PARTS = {"runtime": ("train", "export", "server"), "server": ("train", "export"), "train": ("server",)}

#: ``vitac`` sub-commands that run a part's code, by part (``python -m vitac train ...``).
COMMANDS = {"train": ("train",), "export": ("export",), "server": ("serve",)}


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return names


def test_runtime_sources_import_no_torch_nor_other_parts():
    """No module under runtime/ names torch or vitac.train/export/server in an import."""
    bad = []
    for path in sorted((REPO / "runtime").rglob("*.py")):
        for name in _imports(path):
            if any(name == f or name.startswith(f + ".") for f in FORBIDDEN):
                bad.append(f"{path.relative_to(REPO)}: {name}")
    assert not bad, "runtime imports forbidden modules:\n" + "\n".join(bad)


def test_every_runtime_module_imports_where_torch_cannot(torch_free):
    """Every vitac.runtime module imports in a process where torch is unimportable."""
    proc = torch_free(
        """
        import importlib, pkgutil, vitac.runtime
        mods = [m.name for m in pkgutil.walk_packages(vitac.runtime.__path__, "vitac.runtime.")]
        for m in mods:
            importlib.import_module(m)
        print("imported", len(mods))
        """
    )
    assert proc.returncode == 0, proc.stderr
    assert "imported" in proc.stdout


def test_train_does_not_import_server_and_server_not_train():
    """train/ never imports server; server/ never imports train or export."""
    rules = {"train": ("vitac.server",), "server": ("vitac.train", "vitac.export", "torch")}
    bad = []
    for part, forbidden in rules.items():
        for path in sorted((REPO / part).rglob("*.py")):
            for name in _imports(path):
                if any(name == f or name.startswith(f + ".") for f in forbidden):
                    bad.append(f"{path.relative_to(REPO)}: {name}")
    assert not bad, "\n".join(bad)


# ------------------------------------------------------------------ processes of other parts
def _docstrings(tree: ast.Module) -> set[int]:
    """ids of the docstring constants of a module and of its classes and functions."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
                    and isinstance(first.value.value, str):
                out.add(id(first.value))
    return out


def _starts(path: Path, parts: tuple[str, ...], root: Path = REPO) -> list[str]:
    """Code strings of ``path`` that name a module of ``parts`` or a ``vitac`` command running one.

    Caught: a string that is such a module name (``"vitac.export.bench_model"``, as passed to
    ``sys.executable, "-m"``, ``runpy`` or ``importlib``), a command line containing
    ``-m vitac.<part>`` or ``-m vitac <command>``, and an argv list ``[..., "-m", "vitac",
    "<command>", ...]``. Docstrings are prose and are not checked.
    """
    tree = ast.parse(path.read_text(), filename=str(path))
    docs = _docstrings(tree)
    packages = "|".join(re.escape(PARTS[p].split(".", 1)[1]) for p in parts)
    commands = "|".join(c for p in parts for c in COMMANDS.get(p, ()))
    module = re.compile(rf"^vitac\.({packages})(\.\w+)*$")
    command_line = re.compile(rf"-m\s+vitac(\.({packages})\b|\s+({commands})\b)")
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            if module.match(node.value) or command_line.search(node.value):
                found.append(f"{path.relative_to(root)}:{node.lineno}: {node.value!r}")
        elif isinstance(node, (ast.List, ast.Tuple)):
            argv = [e.value if isinstance(e, ast.Constant) else None for e in node.elts]
            for i in range(len(argv) - 2):
                if argv[i] == "-m" and argv[i + 1] == "vitac" and isinstance(argv[i + 2], str) \
                        and re.fullmatch(commands, argv[i + 2]):
                    found.append(f"{path.relative_to(root)}:{node.lineno}: {' '.join(map(str, argv[i:i + 3]))}")
    return sorted(found, key=lambda f: int(f.split(":")[1]))


@pytest.mark.parametrize("part", sorted(OTHER_PARTS))
def test_no_part_starts_a_process_of_a_part_it_may_not_import(part):
    """runtime/ (and server/, train/) start no ``python -m`` process of a part they may not import."""
    bad = []
    for path in sorted((REPO / part).rglob("*.py")):
        bad += _starts(path, OTHER_PARTS[part])
    assert not bad, (f"{part}/ starts code of {', '.join(OTHER_PARTS[part])} (the dispatcher in vitac/ may; "
                     "see vitac/bench_models.py):\n" + "\n".join(bad))


def test_the_process_check_catches_what_it_should(tmp_path):
    """_starts flags -m module strings, command lines and argv lists, and leaves docstrings alone."""
    src = tmp_path / "runtime" / "spawner.py"
    src.parent.mkdir()
    src.write_text('"""Mentions vitac.export.bench_model in prose only."""\n'
                   'import subprocess, sys\n'
                   'subprocess.run([sys.executable, "-m", "vitac.export.bench_model"])\n'
                   'subprocess.run([sys.executable, "-m", "vitac", "train", "--data", "d"])\n'
                   'subprocess.run("python -m vitac.server.cli --sim", shell=True)\n'
                   'ok = [sys.executable, "-m", "vitac.runtime.control.servo_process"]\n')
    found = _starts(src, OTHER_PARTS["runtime"], root=tmp_path)
    assert [f.split(":")[1] for f in found] == ["3", "4", "5"], found


# ------------------------------------------------------------------ import circles
def _modules(part: str, repo: Path) -> dict[str, Path]:
    """Dotted module name -> file for every module of ``part`` (a package is its ``__init__``)."""
    root, prefix = repo / part, PARTS[part]
    out = {}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).with_suffix("").parts
        if "__pycache__" in rel:
            continue
        if rel[-1] == "__init__":
            rel = rel[:-1]
        out[".".join((prefix, *rel))] = path
    return out


def _parents(name: str) -> set[str]:
    parts = name.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts))}


def import_graph(part: str, repo: Path = REPO) -> dict[str, dict[str, int]]:
    """Module -> {module it imports: line} inside ``part``, from the source (nothing is imported).

    Every import counts: module-level, inside functions, and under ``if TYPE_CHECKING`` (a
    circle that only type checkers see is still a circle). ``import a.b.c`` and ``from a.b.c
    import x`` depend on ``a.b.c`` and on each package above it that the importer is not
    itself inside (Python runs those ``__init__`` files first); ``from pkg import name``
    depends on the submodule ``pkg.name`` when there is one, else on ``pkg`` itself, even
    from inside ``pkg`` (the name is read from the package's ``__init__``: a submodule that
    takes a sibling's name through its own package's re-exports depends on that package).
    """
    modules = _modules(part, repo)
    graph: dict[str, dict[str, int]] = {m: {} for m in modules}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        inside = _parents(name) | {name}
        base = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        for node in ast.walk(tree):
            targets: list[tuple[str, bool]] = []           # (module, a name is read from its namespace)
            if isinstance(node, ast.Import):
                targets = [(a.name, False) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    up = base[:len(base) - node.level + 1]
                    source = ".".join(up + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                targets = [(source, False)]
                for alias in node.names:
                    sub = f"{source}.{alias.name}"
                    targets.append((sub, False) if sub in modules else (source, True))
            for target, reads_name in targets:
                for dep in {target} | _parents(target):
                    if dep not in modules or dep == name:
                        continue
                    if dep in inside and not (reads_name and dep == target):
                        continue
                    graph[name].setdefault(dep, node.lineno)
    return graph


def _circles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(graph[root]))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(graph[w])))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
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
    return out


def _shortest_circle(graph: dict[str, dict[str, int]], component: list[str]) -> list[str]:
    """A shortest import circle through the first module of ``component`` (breadth first)."""
    members, start = set(component), component[0]
    previous: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in graph[v]:
                if w not in members:
                    continue
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(previous[path[-1]])
                    return [start, *reversed(path[:-1]), start]
                if w not in previous:
                    previous[w] = v
                    nxt.append(w)
        frontier = nxt
    return component  # pragma: no cover - a component always holds a circle


@pytest.mark.parametrize("part", sorted(PARTS))
def test_no_import_circle_inside_a_part(part):
    """The modules of each part import each other without a circle (type-only and lazy imports count)."""
    graph = import_graph(part)
    problems = []
    for component in _circles(graph):
        circle = _shortest_circle(graph, component)
        steps = [f"{a} (line {graph[a][b]}) -> {b}" for a, b in zip(circle, circle[1:])]
        problems.append(f"circle among {len(component)} modules {component}:\n    " + "\n    ".join(steps))
    assert not problems, f"import circles in {part}/:\n" + "\n".join(problems)


def test_the_circle_check_sees_lazy_type_only_and_package_circles(tmp_path):
    """A TYPE_CHECKING import, a function-level import and a read of the own package's re-export
    close circles; siblings imported by submodule under a re-exporting package do not."""
    files = {
        "__init__.py": "",
        "pkg/__init__.py": "from vitac.runtime.pkg.a import A\n",
        "pkg/a.py": "from vitac.runtime.pkg import B\nA = 1\n",            # via its package's re-export
        "pkg/b.py": "B = 2\n",
        "x.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from vitac.runtime.y import Y\n",
        "y.py": "def f():\n    from vitac.runtime.x import X\n",                 # lazy
        "ok/__init__.py": "from vitac.runtime.ok.m import M\n",
        "ok/m.py": "from vitac.runtime.ok.n import N\nM = 1\n",
        "ok/n.py": "N = 1\n",
        "ok/rel.py": "from .n import N\n",                                      # relative, by submodule
        "user.py": "from vitac.runtime.ok.n import N\nfrom vitac.runtime.pkg.b import B\n",
    }
    for rel, text in files.items():
        (tmp_path / "runtime" / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "runtime" / rel).write_text(text)
    graph = import_graph("runtime", tmp_path)
    assert graph["vitac.runtime.user"] == {"vitac.runtime.ok.n": 1, "vitac.runtime.ok": 1,
                                           "vitac.runtime.pkg.b": 2, "vitac.runtime.pkg": 2}
    assert graph["vitac.runtime.ok.rel"] == {"vitac.runtime.ok.n": 1}
    assert _circles(graph) == [["vitac.runtime.pkg", "vitac.runtime.pkg.a"], ["vitac.runtime.x", "vitac.runtime.y"]]
    assert _shortest_circle(graph, ["vitac.runtime.x", "vitac.runtime.y"]) == [
        "vitac.runtime.x", "vitac.runtime.y", "vitac.runtime.x"]
