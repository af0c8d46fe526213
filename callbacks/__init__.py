"""The project's Lightning callbacks, installed as ``vipr.callbacks``."""

from vipr.callbacks.nonfinite import NonFiniteGuard
from vipr.callbacks.resume import ResumeCheckpoint

__all__ = ["NonFiniteGuard", "ResumeCheckpoint"]
