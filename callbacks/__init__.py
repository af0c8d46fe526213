"""The project's Lightning callbacks, installed as ``vipr.callbacks``."""

from vipr.callbacks.nonfinite import NonFiniteGuard

__all__ = ["NonFiniteGuard"]
