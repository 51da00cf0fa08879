"""Teleoperation (paper section IV-A, Fig. 3): leaders, operator feedback, demonstration recording.

A *leader* is what the operator moves (a kinematic replica of the YuMi, a 6-DoF input
device, or the simulator's operator); the follower is the robot, driven through the same
action-source loop as autonomous tracing (:class:`~vitac.runtime.teleop.leader_source.LeaderSource`).
"""
