"""Errors meant for the user: the CLI prints their message and exits non-zero, no traceback."""


class ViprError(Exception):
    """Base class: a short message that names the file, key or value and what was expected."""


class DataError(ViprError):
    """A dataset on disk is missing, malformed or inconsistent."""


class ConfigError(ViprError):
    """A configuration value, command-line argument or checkpoint reference is wrong."""
