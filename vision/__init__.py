"""Two-camera colour-blob tracking: frame sources, detection, markers, fusion, tracking, renderer.

May import :mod:`calibration`, nothing else of the project.
"""
