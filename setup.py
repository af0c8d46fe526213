"""Package discovery that pyproject.toml alone cannot express.

``callbacks/`` sits at the top level of the repository but installs as ``vipr.callbacks``
(mapped in pyproject.toml's ``package-dir``); automatic discovery under ``src/`` cannot see it.
"""

from setuptools import find_packages, setup

setup(packages=[*find_packages("src"), "vipr.callbacks"])
