"""ViPR: visual-odometry-aided pose regression."""

__version__ = "0.1.0"
