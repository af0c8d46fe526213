"""Fixtures of the reliability suite."""

import pytest


@pytest.fixture(autouse=True)
def one_thread_for_every_test(one_torch_thread):
    """Every reliability test on one intra-op thread (tests/conftest.py's ``one_torch_thread``)."""
