"""vitac.train: the ViTac-Tracing policy (ACT + completion head) and its training (torch).

Uses :mod:`vitac.runtime` for preprocessing, contact extraction, kinematics and episode
files, so training and the robot share one implementation.
"""
