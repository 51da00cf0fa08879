"""Settings of teleoperation: engaging the follower, the ramp-in, the 6-DoF device's limits, haptics.

Defaults and why:

- ``engage_threshold_rad = 0.5``: the follower follows only once every leader joint is
  within this of the follower's measured joint. GELLO refuses beyond 0.8 rad; we are
  stricter so the ramp-in never asks for much more than the 0.4 m/s cap delivers in about
  a second (0.5 rad on a 0.3 m lever is 0.15 m).
- ``ramp_s = 1.0``: after engaging (and after every deadman re-press) the target moves from
  the follower's measured pose to the leader's over one second (position linear, rotation
  by slerp), so the follower never jumps to the leader.
- ``engage_timeout_s = 30``: an operator who cannot align the leader in 30 s gets a fault
  naming the worst joint, not a run that waits forever.
- ``twist_max_mps = 0.1``, ``twist_max_radps = 0.5``: a 6-DoF device's command is
  integrated at the policy rate and limited per step to these speeds (a quarter of the
  tracing cap: a SpaceMouse is twitchy).
- Haptics (paper IV-B, eq. 1): alert below ``manipulability_lambda_w = 0.2`` of ``w_max``
  (the paper's grid-searched value), off again above it plus ``hysteresis = 0.02``, each
  state held at least ``min_on_s = 0.25`` / ``min_off_s = 0.25`` s (no buzzing at the
  threshold); the intensity grows linearly from ``0.4`` at the threshold to 1 at the
  manipulability floor. Beyond the paper: the sliding arm's motor pulses ``double`` when the
  tactile contact is farther than ``contact_edge_fraction = 0.7`` of the pad's half-height
  from its centre (the centre loss's concern, paper IV-C) and ``pulse`` when contact is lost.
"""
from __future__ import annotations

from pydantic import Field

from vitac.runtime.config import ConfigModel

__all__ = ["TeleopConfig"]


class TeleopConfig(ConfigModel):
    """Teleoperation settings (module docstring for the defaults)."""

    engage_threshold_rad: float = Field(0.5, gt=0.0, le=1.5)
    ramp_s: float = Field(1.0, ge=0.0, le=10.0)
    engage_timeout_s: float = Field(30.0, gt=0.0, le=600.0)
    twist_max_mps: float = Field(0.1, gt=0.0, le=0.4)
    twist_max_radps: float = Field(0.5, gt=0.0, le=3.0)
    manipulability_lambda_w: float = Field(0.2, gt=0.0, lt=1.0)
    hysteresis: float = Field(0.02, ge=0.0, le=0.2)
    min_on_s: float = Field(0.25, ge=0.0, le=5.0)
    min_off_s: float = Field(0.25, ge=0.0, le=5.0)
    intensity_at_threshold: float = Field(0.4, ge=0.0, le=1.0)
    contact_edge_fraction: float = Field(0.7, gt=0.0, le=1.0)
