"""flocklab: multi-robot flocking experiments with vision in the loop.

This package is the composition root: configuration files, the real-time lab loop, safety
supervision and the command line. The parts live in the top-level packages ``control``,
``robots``, ``calibration``, ``vision`` and ``recordings``.
"""

__version__ = "0.1.0"
