"""Seeds of the expert's demonstrations: each episode's from (base seed, object, index), the expert's from it.

An episode's seed does not depend on which other objects are collected with it, and adding
presets never changes existing seeds; the evaluation's trial seeds
(:mod:`vitac.runtime.evaluation.seeds`) are checked against these so that no trial replays
a training demonstration.
"""
from __future__ import annotations

import zlib

import numpy as np

from vitac.runtime.errors import InputError
from vitac.runtime.sim.objects import SEEN_OBJECTS, UNSEEN_OBJECTS

__all__ = ["episode_seed", "expert_seed"]

#: Stable object order for seed derivation (adding presets never changes existing seeds).
_OBJECT_ORDER: tuple[str, ...] = SEEN_OBJECTS + UNSEEN_OBJECTS


def episode_seed(seed: int, object_name: str, index: int) -> int:
    """The episode seed derived stably from the base ``seed``, the object and the episode index.

    ``SeedSequence([seed, object_id, index])``, ``object_id`` the object's position in
    ``SEEN_OBJECTS + UNSEEN_OBJECTS`` (a CRC32 of the name for other presets), so an
    episode's seed does not depend on which other objects are collected with it.
    """
    if index < 0 or seed < 0:
        raise InputError("seed/index", "non-negative integers", f"seed={seed}, index={index}")
    oid = _OBJECT_ORDER.index(object_name) if object_name in _OBJECT_ORDER else 1000 + zlib.crc32(object_name.encode())
    return int(np.random.SeedSequence([int(seed), oid, int(index)]).generate_state(1)[0])


def expert_seed(seed: int) -> int:
    """The expert's seed for an episode seed (decorrelated from the simulator's own draws)."""
    return int(np.random.SeedSequence([int(seed), 0xE]).generate_state(1)[0])
