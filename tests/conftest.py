"""Shared pytest fixtures: repository paths and a torch-free subprocess runner."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

# MuJoCo picks its GL backend when first imported: offscreen EGL, whichever test imports it first.
os.environ.setdefault("MUJOCO_GL", "egl")

REPO = Path(__file__).resolve().parents[1]

#: Prepended to code run by :func:`run_without_torch`: importing torch or another part fails.
BLOCK_IMPORTS = textwrap.dedent(
    """
    import importlib.abc, sys
    class _Block(importlib.abc.MetaPathFinder):
        BLOCKED = ("torch", "torchvision", "vitac.train", "vitac.export", "vitac.server")
        def find_spec(self, name, path=None, target=None):
            if any(name == b or name.startswith(b + ".") for b in self.BLOCKED):
                raise ImportError(f"blocked import of {name} (runtime must not need it)")
            return None
    sys.meta_path.insert(0, _Block())
    """
)


def run_without_torch(code: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter where torch and the non-runtime parts cannot import."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    return subprocess.run([sys.executable, "-c", BLOCK_IMPORTS + textwrap.dedent(code)],
                          capture_output=True, text=True, timeout=timeout, env=env, cwd=str(REPO))


@pytest.fixture
def torch_free():
    """The :func:`run_without_torch` runner."""
    return run_without_torch
