"""The policy contract between a model and the tracing controller (openpi-style: tiny).

A policy maps one observation to a chunk of ``k`` future actions and their predicted
completion indices (paper section IV-C, the completion branch ``Î_{t:t+k}``). The onnxruntime
policy, the scripted expert and the chunk broker all implement it.
"""
from __future__ import annotations

import abc
import dataclasses
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class PolicyOutput:
    """One inference result.

    Attributes:
        actions: (k, 16) future actions in the policy's state space, raw units.
        completion: (k,) predicted completion index per step, in [0, 1].
    """

    actions: np.ndarray
    completion: np.ndarray


class Policy(abc.ABC):
    """Observation -> action chunk."""

    #: state space of the 16-vectors ("cartesian" or "joint").
    state_space: str = "cartesian"
    #: number of actions per chunk (k).
    chunk_size: int = 60
    #: control rate the policy was trained at [Hz].
    fps: float = 30.0
    #: the stop-rule settings the model carries (a :class:`~vitac.runtime.model_metadata.StopRule`),
    #: which the controller uses unless its configuration sets them; None: the controller's own.
    stop_rule: Any = None

    @abc.abstractmethod
    def predict(self, state: np.ndarray, top: np.ndarray, tactile: np.ndarray) -> PolicyOutput:
        """Predict a chunk.

        Args:
            state: (16,) float, raw units, in ``state_space``.
            top: RGB uint8 (H, W, 3), already preprocessed for the model.
            tactile: RGB uint8 (H, W, 3), already preprocessed for the model.
        """

    def reset(self) -> None:
        """Forget any episode state (start of a new trace)."""
