"""vitac-tracing: visual-tactile tracing of deformable objects (train, export, runtime, server).

The parts install as sub-packages: ``vitac.runtime`` (torch-free, on-robot),
``vitac.train``, ``vitac.export`` and ``vitac.server``. The ``vitac`` command lives in
:mod:`vitac.cli`.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
