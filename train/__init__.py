"""vitac.train: the ViTac-Tracing policy (ACT + completion head) and its training (torch).

Uses :mod:`vitac.runtime` for preprocessing, contact extraction, kinematics and episode
files, so training and the robot share one implementation.

Modules: :mod:`.configuration` (PolicyConfig/TrainConfig, presets; no torch),
:mod:`.model` (ViTacACT), :mod:`.resnet`, :mod:`.transformer`, :mod:`.positional`,
:mod:`.losses` (eqs. 2–11), :mod:`.normalisation`, :mod:`.augment`, :mod:`.dataset`,
:mod:`.checkpoint`, :mod:`.trainer`, :mod:`.ddp`, :mod:`.curves`, :mod:`.cli`
(``vitac train``), :mod:`.bench` (``vitac bench train``). See docs/training.md.
"""
