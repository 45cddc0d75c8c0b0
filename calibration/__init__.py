"""Camera calibration: camera model, image <-> world mappings, calibration files and procedures.

Imports nothing else of the project.
"""
