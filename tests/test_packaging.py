"""The wheel holds every module of every part under the vitac namespace."""
from __future__ import annotations

import subprocess
import sys
import zipfile

from conftest import REPO


def test_wheel_contains_every_module(tmp_path):
    """`python -m build --wheel` puts every .py of runtime/train/export/server/vitac in the wheel."""
    proc = subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(tmp_path), str(REPO)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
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
