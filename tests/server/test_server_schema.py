"""Schemathesis over the live OpenAPI schema: no 5xx and no schema violations."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from server_harness import TOKEN, running_server, sim_config


def _schemathesis() -> list[str]:
    exe = Path(sys.executable).with_name("schemathesis")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("schemathesis")
    if not found:
        pytest.fail("schemathesis is a dev dependency (pip install -e '.[dev]')")
    return [found]


def test_openapi_fuzzing_finds_no_server_errors(tmp_path):
    """Every non-streaming operation, fuzzed with and without valid bodies: no 5xx, responses match."""
    config = sim_config(tmp_path / "episodes")
    with running_server(config) as (base, _controller):
        r = subprocess.run(
            _schemathesis() + ["run", f"{base}/openapi.json", "-H", f"Authorization: Bearer {TOKEN}",
                               "--checks", "not_a_server_error,status_code_conformance,content_type_conformance,"
                                           "response_schema_conformance",
                               "--exclude-path-regex", "(/stream/|/events)",
                               "--max-examples", "15", "--workers", "1", "--request-timeout", "20",
                               "--phases", "examples,coverage,fuzzing", "--seed", "1"],
            capture_output=True, text=True, timeout=420, cwd=str(tmp_path))
    assert r.returncode == 0, (r.stdout + r.stderr)[-6000:]
