"""When to vibrate the leader's grippers: the manipulability alert (paper IV-B, eq. 1) and tactile cues.

Per arm, from the follower's *measured* joints: the Yoshikawa index ratio ``r = w / w_max``
(:class:`~vitac.runtime.kinematics.manipulability.ManipulabilityMonitor`). The alert turns
on below ``lambda_w`` and off above ``lambda_w + hysteresis``; each state is held at least
``min_on_s`` / ``min_off_s`` so the motor does not buzz at the threshold. Its intensity
grows as the arm nears the singularity::

    intensity = i0 + (1 - i0) * clip((lambda_w - r) / lambda_w, 0, 1)      (pattern "steady")

with ``i0 = intensity_at_threshold``. Beyond the paper, on the sliding (right) arm when it
has no manipulability alert: ``double`` at 0.6 when the tactile contact is farther than
``contact_edge_fraction`` of the pad's half-height from its centre (the object is about to
slip out: the centre loss's concern, IV-C), ``pulse`` at 0.8 once the contact is lost.
"""
from __future__ import annotations

import dataclasses

from vitac.runtime.spaces import ARMS
from vitac.runtime.teleop.leader import Feedback
from vitac.runtime.teleop.teleop_config import TeleopConfig

__all__ = ["HapticAlerts", "PATTERN_CODES", "SLIDING_ARM"]

#: pattern -> the number recorded in the episode (``/predictions/haptic_pattern``)
PATTERN_CODES = {"off": 0.0, "steady": 1.0, "pulse": 2.0, "double": 3.0}
#: the arm carrying the tactile sensor
SLIDING_ARM = "right"


@dataclasses.dataclass
class _ArmState:
    on: bool = False
    since: float = -1e9


class HapticAlerts:
    """The feedback to send at each step (module docstring).

    Args:
        config: teleoperation settings (thresholds, hysteresis, hold times).
        pad_half_height_px: half the tactile sensing region's height [px] (the edge cue's scale);
            None = no contact cues.
        pad_centre_px: the sensing region's centre ``(u, v)`` [px].
    """

    def __init__(self, config: TeleopConfig | None = None, pad_half_height_px: float | None = None,
                 pad_centre_px: tuple[float, float] = (0.0, 0.0)):
        self.config = config if config is not None else TeleopConfig()
        self.half_height, self.centre = pad_half_height_px, pad_centre_px
        self.reset()

    def reset(self) -> None:
        self._arms = {arm: _ArmState() for arm in ARMS}
        self.alerts_raised = {arm: 0 for arm in ARMS}

    def update(self, now: float, ratio: dict[str, float], contact_uv: tuple[float, float] | None,
               contact_expected: bool = True) -> Feedback:
        """Feedback at time ``now`` [s] for manipulability ratios ``ratio`` (arm -> w / w_max) and the
        tactile contact pixel (None = no contact; ``contact_expected`` False before a grasp)."""
        cfg = self.config
        intensity, pattern = {}, {}
        for arm in ARMS:
            st, r = self._arms[arm], float(ratio[arm])
            held = now - st.since
            if not st.on and r < cfg.manipulability_lambda_w and held >= cfg.min_off_s:
                st.on, st.since = True, now
                self.alerts_raised[arm] += 1
            elif st.on and r > cfg.manipulability_lambda_w + cfg.hysteresis and held >= cfg.min_on_s:
                st.on, st.since = False, now
            if st.on:
                depth = min(max((cfg.manipulability_lambda_w - r) / cfg.manipulability_lambda_w, 0.0), 1.0)
                intensity[arm] = cfg.intensity_at_threshold + (1.0 - cfg.intensity_at_threshold) * depth
                pattern[arm] = "steady"
            else:
                intensity[arm], pattern[arm] = 0.0, "off"
        if pattern[SLIDING_ARM] == "off" and self.half_height is not None and contact_expected:
            if contact_uv is None:
                intensity[SLIDING_ARM], pattern[SLIDING_ARM] = 0.8, "pulse"
            elif abs(contact_uv[1] - self.centre[1]) > cfg.contact_edge_fraction * self.half_height:
                intensity[SLIDING_ARM], pattern[SLIDING_ARM] = 0.6, "double"
        return Feedback(intensity, pattern)
