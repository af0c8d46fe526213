"""The method registry (:mod:`vipr.methods.registry`) with the methods vipr ships registered."""

from vipr.methods import builtin  # noqa: F401  (registers the shipped methods)
from vipr.methods.registry import (Method, Row, comparisons, get, label, load, lookahead, lookahead_text, ordered,
                                   register, registered, row, unregister)

__all__ = ["Method", "Row", "comparisons", "get", "label", "load", "lookahead", "lookahead_text", "ordered",
           "register", "registered", "row", "unregister"]
