"""vitac.runtime: the torch-free on-robot side of vitac-tracing.

Preprocessing, tactile contact extraction, YuMi kinematics, the episode file, completion
labels, the simulator, the onnxruntime policy and the real-time tracing controller. This
package must never import torch or any of ``vitac.train``, ``vitac.export``,
``vitac.server`` (tests/test_dependency_rule.py enforces it).
"""
