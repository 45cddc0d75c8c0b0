"""NSB flocking control: tasks, null-space composition, supervisor, controllers, vehicles, metrics.

Imports nothing else of the project. Units are SI (metres, seconds, radians), world frame.
"""
