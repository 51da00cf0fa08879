"""The embedded tracing simulator: YuMi, deformable objects, top camera and GelSight renders.

A mechanism-level simulator for testing the whole stack and comparing policies, not a
physics engine.
"""
