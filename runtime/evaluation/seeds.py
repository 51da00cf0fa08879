"""The scene seeds of evaluation trials, kept apart from the training collection's.

Trial ``i`` of object ``o`` under base seed ``s`` runs scene seed
:func:`trial_seed` ``= SeedSequence([s, object_id(o), i, EVAL_SEED_SALT])``, ``object_id``
the object's position in ``SEEN_OBJECTS + UNSEEN_OBJECTS`` (CRC32 of the name for other
presets). The seed does not depend on which other objects or how many trials are run, so
``--seed 0 --trials 20`` contains the first 10 trials of ``--seed 0 --trials 10``. The salt
word keeps evaluation layouts apart from the training collection, whose episodes use
``SeedSequence([s, object_id, i])`` (:func:`vitac.runtime.sim.seeds.episode_seed`):
``--seed 0`` here is never a layout the policy was trained on (the 32-bit seeds of the two
schemes come from different entropy pools; :func:`trial_seeds` checks a plan against the
collection seeds of the same base seed and index range).
"""
from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np

from vitac.runtime.errors import InputError

__all__ = ["EVAL_SEED_SALT", "trial_seed", "trial_seeds"]

#: Extra entropy word of the evaluation seeds ("EVAL" in hex-speak); see the module docstring.
EVAL_SEED_SALT = 0xE7A1


def _object_id(name: str) -> int:
    from vitac.runtime.sim.objects import SEEN_OBJECTS, UNSEEN_OBJECTS

    order = tuple(SEEN_OBJECTS) + tuple(UNSEEN_OBJECTS)
    return order.index(name) if name in order else 1000 + zlib.crc32(name.encode())


def trial_seed(seed: int, object_name: str, index: int) -> int:
    """Scene seed of trial ``index`` of ``object_name`` under base ``seed`` (module docstring).

    Raises:
        InputError: a negative seed or index.
    """
    if int(seed) < 0 or int(index) < 0:
        raise InputError("seed/index", "non-negative integers", f"seed={seed}, index={index}")
    words = [int(seed), _object_id(object_name), int(index), EVAL_SEED_SALT]
    return int(np.random.SeedSequence(words).generate_state(1)[0])


def trial_seeds(seed: int, objects: Sequence[str], trials: int) -> list[tuple[str, int, int]]:
    """The plan ``[(object, index, scene seed), ...]`` in (object, index) order.

    Raises:
        InputError: ``trials < 1``, no objects, or (never expected) a seed that coincides with
            a training-collection seed of the same base seed and index range.
    """
    from vitac.runtime.sim.seeds import episode_seed
    from vitac.runtime.sim.objects import get_preset

    if int(trials) < 1:
        raise InputError("trials", ">= 1", repr(trials))
    if not objects:
        raise InputError("objects", "at least one object preset", repr(list(objects)))
    plan = []
    for name in objects:
        get_preset(name)  # SimError naming the known presets
        collection = {episode_seed(seed, name, i) for i in range(trials)}
        for i in range(trials):
            s = trial_seed(seed, name, i)
            if s in collection:
                raise InputError("seed", "an evaluation seed disjoint from the collection seeds",
                                 f"trial {i} of {name!r} (scene seed {s}) equals a `vitac sim collect` seed")
            plan.append((name, i, s))
    return plan
