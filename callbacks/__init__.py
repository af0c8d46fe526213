"""The project's Lightning callbacks, installed as ``vipr.callbacks``."""
