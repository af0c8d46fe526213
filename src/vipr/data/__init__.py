"""Datasets on disk → :class:`Sequence` records (one per camera stream) → :class:`Window` s.

``read_sequences(root, format, split)`` reads any format of docs/design.md §3 (see
:mod:`vipr.data.readers`); :func:`make_windows` cuts the streams into windows of 4 frames.
"""

from vipr.core.camera import Intrinsics
from vipr.data.readers import FORMATS, read_sequences
from vipr.data.records import WINDOW_SIZE, Sequence, Window, make_windows
from vipr.data.sevenscenes import read_depth

__all__ = [
    "FORMATS",
    "read_sequences",
    "read_depth",
    "Intrinsics",
    "Sequence",
    "Window",
    "make_windows",
    "WINDOW_SIZE",
]
