"""Errors of the control package."""


class ControlError(Exception):
    """Base of every error raised by :mod:`control`."""


class ConfigError(ControlError, ValueError):
    """A controller, vehicle or scenario parameter is out of range; the message names the field."""
