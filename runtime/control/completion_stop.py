"""The completion stop rule: stop once the predicted completion stays high (paper section IV-C).

The policy predicts a completion index ``Î_{t:t+k}`` with every chunk; the value for the
step being executed is ``Î_t``. The trace is complete when ``Î_t >= threshold`` for
``steps`` consecutive policy steps (defaults 0.985 for 3 steps, see
:mod:`vitac.runtime.control.config` for how they were chosen). A non-finite value never
counts and resets the run of high steps.
"""
from __future__ import annotations

import math

from vitac.runtime.errors import ConfigError

__all__ = ["CompletionStop"]


class CompletionStop:
    """Counts consecutive steps with ``completion >= threshold``.

    Args:
        threshold: completion that counts as done, in (0, 1].
        steps: consecutive policy steps needed (>= 1).
    """

    def __init__(self, threshold: float = 0.985, steps: int = 3):
        if not (0.0 < threshold <= 1.0):
            raise ConfigError("completion_threshold", threshold, "expected a value in (0, 1]")
        if int(steps) < 1:
            raise ConfigError("completion_steps", steps, "expected an integer >= 1")
        self.threshold, self.steps = float(threshold), int(steps)
        self.consecutive = 0

    def reset(self) -> None:
        self.consecutive = 0

    def update(self, completion: float) -> bool:
        """Feed ``Î_t`` of the step just taken; True once the rule says stop."""
        if math.isfinite(completion) and completion >= self.threshold:
            self.consecutive += 1
        else:
            self.consecutive = 0
        return self.consecutive >= self.steps
