"""Packaging: pyproject lists every package folder; the wheel holds every module and data file under vitac."""
from __future__ import annotations

import subprocess
import sys
import tomllib
import zipfile

from conftest import REPO

#: Root folder -> the package it installs as (pyproject.toml package-dir).
FOLDERS = {"vitac": "vitac", "runtime": "vitac.runtime", "train": "vitac.train", "export": "vitac.export",
           "server": "vitac.server"}


def _package_folders() -> set[str]:
    """Every folder of a part (but caches) as its dotted package name."""
    out = set()
    for folder, package in FOLDERS.items():
        for path in [REPO / folder, *(REPO / folder).rglob("*")]:
            if path.is_dir() and "__pycache__" not in path.parts and not path.name.endswith(".egg-info"):
                out.add(".".join([package, *path.relative_to(REPO / folder).parts]))
    return out


def test_pyproject_lists_every_package_folder_and_no_other():
    """tool.setuptools.packages is exactly the parts' folders (a folder not listed is silently left out of the wheel)."""
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert config["package-dir"] == {package: folder for folder, package in FOLDERS.items()}
    listed, on_disk = set(config["packages"]), _package_folders()
    assert not on_disk - listed, f"folders missing from pyproject.toml packages: {sorted(on_disk - listed)}"
    assert not listed - on_disk, f"pyproject.toml lists packages that do not exist: {sorted(listed - on_disk)}"


def test_wheel_contains_every_module(tmp_path):
    """`python -m build --wheel` puts every .py of runtime/train/export/server/vitac in the wheel."""
    proc = subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(tmp_path), str(REPO)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "absent from the `packages` configuration" not in proc.stdout + proc.stderr, proc.stderr[-3000:]
    wheel = next(tmp_path.glob("vitac_tracing-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    folders = {"vitac": "vitac", "runtime": "vitac/runtime", "train": "vitac/train",
               "export": "vitac/export", "server": "vitac/server"}
    missing = []
    for folder, prefix in folders.items():
        for path in (REPO / folder).rglob("*.py"):
            rel = path.relative_to(REPO / folder).as_posix()
            if "__pycache__" in rel:
                continue
            if f"{prefix}/{rel}" not in names:
                missing.append(f"{prefix}/{rel}")
    assert not missing, f"modules missing from the wheel: {missing}"
    assert "vitac/runtime/assets/yumi.urdf" in names or not (REPO / "runtime/assets/yumi.urdf").exists()
    data = [f"vitac/server/static/{p.name}" for p in (REPO / "server/static").iterdir() if p.is_file()]
    data += [f"vitac/runtime/assets/{p.name}" for p in (REPO / "runtime/assets").iterdir()
             if p.suffix in (".urdf", ".onnx", ".json", ".md", ".png")]
    assert data and not [d for d in data if d not in names], f"data files missing from the wheel: {set(data) - names}"
