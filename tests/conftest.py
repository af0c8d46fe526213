"""Shared fixtures: a tiny synthetic warehouse dataset, generated once per test session."""

import os
from pathlib import Path

import pytest

# No wandb run in the tests (starting an offline one takes about a second): one test in
# tests/test_loggers.py turns it on to check the offline run. Set before any test starts a
# `vipr` process, which inherits it.
os.environ["WANDB_MODE"] = "disabled"

from vipr.synth import synth


@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory) -> Path:
    """The quickstart preset at 64×48, 40 frames per sequence (2 train sequences, 1 test)."""
    out = tmp_path_factory.mktemp("synthetic") / "quickstart"
    return synth(preset="quickstart", out=str(out), width=64, height=48, frames=40, progress=False, workers=1)
