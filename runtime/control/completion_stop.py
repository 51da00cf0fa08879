"""The completion stop rule: stop once the predicted completion stays high (paper section IV-C),
or once the tactile image shows the object's free end in the pad near the end (an addition).

The policy predicts a completion index ``Î_{t:t+k}`` with every chunk; the value for the
step being executed is ``Î_t``. The trace is complete when ``Î_t >= threshold`` for
``steps`` consecutive policy steps (defaults 0.985 for 3 steps, see
:mod:`vitac.runtime.control.config` for how they were chosen). A non-finite value never
counts and resets the run of high steps.

**Tactile end** (``tactile_end_gate`` set; not in the paper): the trace is also complete
when, for ``steps`` consecutive steps, ``Î_t >= tactile_end_gate`` and the tactile image
shows the free end (:mod:`vitac.runtime.contact.free_end`) at most ``tactile_end_margin``
of the image width ahead of the pad centre. The head prices the end by the seen object an
unseen one resembles (docs/simulator-mujoco.md); touch sees the end itself. The gate keeps
the cue's false sightings (a hem lifting off the gel, early in the trace) from stopping a
run: the head need only know that the end is near, not where.

**Whose settings** (:func:`stop_rule_for_run`): the threshold, the gate and the margin are
each taken from, in order, the run's :class:`~vitac.runtime.control.config.TraceParams`
(the threshold only), the controller configuration *when it sets that field*, the stop rule
the model carries (:class:`~vitac.runtime.model_metadata.StopRule`, written by ``vitac model
stop-rule``), and the configuration's default. Both the calibrated values and where each came
from are recorded in the episode (``extra["stop_rule"]``).
"""
from __future__ import annotations

import math
from typing import Any

from vitac.runtime.contact.free_end import FreeEnd
from vitac.runtime.errors import ConfigError
from vitac.runtime.model_metadata import StopRule

__all__ = ["CompletionStop", "stop_rule_for_run"]

#: The stop-rule settings a model may carry and a configuration may set.
STOP_RULE_SETTINGS = StopRule.SETTINGS


def stop_rule_for_run(config: Any, model_rule: Any = None,
                      run_threshold: float | None = None) -> tuple[dict[str, Any], dict[str, str]]:
    """The stop-rule settings of one run and where each came from (module docstring, "Whose settings").

    Args:
        config: the :class:`~vitac.runtime.control.config.ControllerConfig` (its
            ``model_fields_set`` tells a field it sets from one it defaults).
        model_rule: the model's :class:`~vitac.runtime.model_metadata.StopRule`, or None.
        run_threshold: the run's ``TraceParams.completion_threshold`` (None: not given).

    Returns:
        ``(values, origin)``: setting -> value, and setting -> ``"run"``, ``"config"``,
        ``"model"`` or ``"default"``.
    """
    given = getattr(config, "model_fields_set", set())
    values: dict[str, Any] = {}
    origin: dict[str, str] = {}
    for name in STOP_RULE_SETTINGS:
        carried = getattr(model_rule, name, None) if model_rule is not None else None
        if name == "completion_threshold" and run_threshold is not None:
            values[name], origin[name] = float(run_threshold), "run"
        elif name in given:
            values[name], origin[name] = getattr(config, name), "config"
        elif carried is not None:
            values[name], origin[name] = carried, "model"
        else:
            values[name], origin[name] = getattr(config, name), "default"
    return values, origin


class CompletionStop:
    """Counts consecutive steps with ``completion >= threshold`` (and, optionally, with the end in the pad).

    Args:
        threshold: completion that counts as done, in (0, 1].
        steps: consecutive policy steps needed (>= 1).
        tactile_end_gate: completion from which a free end seen in the pad counts, in [0, 1];
            None = completion only (the paper's rule).
        tactile_end_margin: how far ahead of the pad centre the end may be, as a fraction of the
            tactile image width (0.33 = 8 mm on a 24 mm pad).

    Attributes:
        reason: ``"completion"`` or ``"tactile_end"``, the rule that said stop ("" before).
    """

    def __init__(self, threshold: float = 0.985, steps: int = 3, tactile_end_gate: float | None = None,
                 tactile_end_margin: float = 0.33):
        if not (0.0 < threshold <= 1.0):
            raise ConfigError("completion_threshold", threshold, "expected a value in (0, 1]")
        if int(steps) < 1:
            raise ConfigError("completion_steps", steps, "expected an integer >= 1")
        if tactile_end_gate is not None and not (0.0 <= tactile_end_gate <= 1.0):
            raise ConfigError("tactile_end_gate", tactile_end_gate, "expected None or a value in [0, 1]")
        if not (-0.5 <= tactile_end_margin <= 0.5):
            raise ConfigError("tactile_end_margin", tactile_end_margin,
                              "expected a fraction of the image width in [-0.5, 0.5]")
        self.threshold, self.steps = float(threshold), int(steps)
        self.tactile_end_gate, self.tactile_end_margin = tactile_end_gate, float(tactile_end_margin)
        self.consecutive = 0
        self.consecutive_end = 0
        self.reason = ""

    def reset(self) -> None:
        self.consecutive = self.consecutive_end = 0
        self.reason = ""

    def end_in_reach(self, completion: float, free_end: FreeEnd | None) -> bool:
        """Whether this step counts for the tactile-end rule."""
        return (self.tactile_end_gate is not None and free_end is not None and math.isfinite(completion)
                and completion >= self.tactile_end_gate and free_end.ahead_fraction <= self.tactile_end_margin)

    def describe(self, completion: float, free_end: FreeEnd | None = None) -> str:
        """One line for the ``completion`` event: which rule stopped, on what values."""
        if self.reason == "tactile_end" and free_end is not None:
            return (f"free end {free_end.ahead_fraction:.2f} of the pad ahead, completion {completion:.3f} >= "
                    f"{self.tactile_end_gate:g}, for {self.steps} steps")
        return f"predicted completion {completion:.3f} >= {self.threshold:g} for {self.steps} steps"

    def update(self, completion: float, free_end: FreeEnd | None = None) -> bool:
        """Feed ``Î_t`` of the step just taken (and the free end seen, if any); True once a rule says stop."""
        if math.isfinite(completion) and completion >= self.threshold:
            self.consecutive += 1
        else:
            self.consecutive = 0
        self.consecutive_end = self.consecutive_end + 1 if self.end_in_reach(completion, free_end) else 0
        if self.consecutive >= self.steps:
            self.reason = "completion"
        elif self.consecutive_end >= self.steps:
            self.reason = "tactile_end"
        return bool(self.reason)
