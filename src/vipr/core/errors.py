"""Errors meant for the user: the CLI prints their message and exits non-zero, no traceback."""


class ViprError(Exception):
    """Base class: a short message that names the file, key or value and what was expected."""


class DataError(ViprError):
    """A dataset on disk is missing, malformed or inconsistent."""


class ConfigError(ViprError):
    """A configuration value, command-line argument or checkpoint reference is wrong."""


class DiskFull(ViprError):
    """A write ran out of space (:func:`vipr.core.files.no_space`): the message names the path;
    the write left nothing half-written, so the same command goes on once space is freed."""


class NonFiniteError(ViprError):
    """A loss, gradient or weight is NaN or infinite (the CLI prints it and exits 2)."""


class TrainingInterrupted(ViprError):
    """A run stopped by a signal (after writing ``last.ckpt`` where training had begun); the CLI
    exits 128 + ``signal_number``, as a shell reports a process ended by that signal."""

    def __init__(self, message: str, signal_number: int):
        super().__init__(message)
        self.signal_number = int(signal_number)
