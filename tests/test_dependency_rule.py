"""The dependency rule (DESIGN.md): runtime imports no torch and nothing from other parts."""
from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

FORBIDDEN = ("torch", "torchvision", "vitac.train", "vitac.export", "vitac.server")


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
