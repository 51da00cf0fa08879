"""LeRobot's ACT measured live beside ours: find its environment and run the project's baseline tool.

LeRobot pins ``torch < 2.11`` and needs torchvision, so it cannot share the training venv; it
lives in its own (``make lerobot-venv`` builds ``.venv-lerobot`` with the recipe of
``../shared/tools/lerobot_act_baseline.py``). :func:`run_lerobot_act` runs that tool in a
subprocess — one optimiser step of LeRobot's ``ACTPolicy`` on the same shapes (state/action
16, two cameras, chunk 60, batch 8, fp32), the first step untimed — and returns its figure.
The train bench calls it before and after its own cases, so the machine's drift shows as
two LeRobot figures around ours ("side by side in one run").

Where it is looked for, first found wins:

- the interpreter: ``$VITAC_LEROBOT_PYTHON``, else ``<repo>/.venv-lerobot/bin/python``;
- the tool: ``$VITAC_LEROBOT_BASELINE``, else ``<repo>/../shared/tools/lerobot_act_baseline.py``.
"""
from __future__ import annotations

import json
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

from vitac.runtime.errors import VitacError

__all__ = ["LeRobotEnvironment", "LeRobotBaselineError", "find_lerobot", "run_lerobot_act"]

REPO = Path(__file__).resolve().parents[1]


class LeRobotBaselineError(VitacError):
    """LeRobot's environment was found but its baseline run failed."""


@dataclass(frozen=True)
class LeRobotEnvironment:
    """A Python with LeRobot installed and the baseline tool to run in it."""

    python: Path
    script: Path


def find_lerobot() -> tuple[LeRobotEnvironment | None, str]:
    """The LeRobot environment, or None and why not (for the report)."""
    python = Path(os.environ.get("VITAC_LEROBOT_PYTHON") or REPO / ".venv-lerobot" / "bin" / "python")
    script = Path(os.environ.get("VITAC_LEROBOT_BASELINE") or REPO.parent / "shared" / "tools"
                  / "lerobot_act_baseline.py")
    if not python.is_file():
        return None, f"no LeRobot interpreter at {python} (make lerobot-venv, or set VITAC_LEROBOT_PYTHON)"
    if not script.is_file():
        return None, f"no baseline tool at {script} (set VITAC_LEROBOT_BASELINE)"
    return LeRobotEnvironment(python, script), "found"


def run_lerobot_act(env: LeRobotEnvironment, image_size: int, batch: int, repeats: int,
                    threads: int | None = None, timeout_s: float = 1800.0) -> dict:
    """One run of LeRobot's ACT training step; the tool's result entry (``median`` [samples/s]...).

    Args:
        image_size: side of both square camera images [px].
        batch: samples per optimiser step.
        repeats: timed steps (after one untimed).
        threads: ``OMP_NUM_THREADS`` for the child (None = torch's default, one per core).

    Raises:
        LeRobotBaselineError: the tool failed, timed out or printed no result.
    """
    cmd = [str(env.python), str(env.script), "--image-size", str(image_size), "--mode", "train",
           "--batch", str(batch), "--repeats", str(repeats)]
    child_env = dict(os.environ)
    if threads:
        child_env["OMP_NUM_THREADS"] = str(threads)
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=child_env, check=False)
    except subprocess.TimeoutExpired:
        raise LeRobotBaselineError(f"LeRobot baseline timed out after {timeout_s:.0f} s: {' '.join(cmd)}") from None
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        raise LeRobotBaselineError(f"LeRobot baseline failed (exit {proc.returncode}): {' | '.join(tail)}")
    doc = json.loads(lines[-1])
    result = dict(doc["results"][0])
    result["torch"] = doc.get("machine", {}).get("torch")
    return result
