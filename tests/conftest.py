"""Shared fixtures: a tiny synthetic warehouse dataset, generated once per test session."""

import os
from pathlib import Path

import pytest

# No wandb run in the tests (starting an offline one takes about a second): one test in
# tests/orchestration/test_loggers.py turns it on to check the offline run. Set before any test starts a
# `vipr` process, which inherits it.
os.environ["WANDB_MODE"] = "disabled"
# One intra-op thread for the tiny tensors of the tests (and the `vipr` processes they start):
# on a busy 2-core runner two-thread torch ops stall (test_apr_learns_a_small_batch: 57 s with
# two threads, 6.7 s with one, at load average 4). Set before torch is imported.
os.environ.setdefault("OMP_NUM_THREADS", "1")

import tempfile

# torch.hub's cache for every test and every `vipr` process they start, pre-seeded with generated
# weights under the file names torchvision's weight enums download (random values, the released
# layout): the real loading code runs and nothing is downloaded. tests/nets/test_pretrained.py covers
# downloads from a loopback server and the offline error.
os.environ["TORCH_HOME"] = tempfile.mkdtemp(prefix="vipr-torch-home-")


def seed_torch_home() -> None:
    import torch
    import torchvision

    from vipr.core.weights import hub_cache_file

    weights = torchvision.models.get_model_weights("googlenet")["IMAGENET1K_V1"]
    target = hub_cache_file(weights.url)
    target.parent.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    network = torchvision.models.googlenet(weights=None, aux_logits=True, init_weights=True)
    torch.save(network.state_dict(), target)


@pytest.fixture(scope="session", autouse=True)
def torch_hub_cache() -> None:
    """The generated weights in TORCH_HOME, once per process that runs tests, before its first
    test. A fixture rather than an import-time call: pytest-xdist's controller imports this file
    too but runs no test, and seeding there imported torch and built GoogLeNet for nothing."""
    seed_torch_home()


def xdist_group_of(item) -> str:
    """Every test on the tiny pipeline in one group, else one group per test module."""
    return "pipeline_run" if "pipeline_run" in item.fixturenames else item.module.__name__


def pytest_collection_modifyitems(items) -> None:
    """pytest-xdist groups (``--dist loadgroup``, pyproject's addopts): a test module runs on one
    worker, so that its module-scoped trained fixtures are made once, and every test on the tiny
    pipeline runs on one worker, which trains it once. The groups with a ``slow`` test go first
    (the tiny pipeline's before all), so that no worker starts a long one when the rest are done."""
    for item in items:
        item.add_marker(pytest.mark.xdist_group(xdist_group_of(item)))
    slow = {xdist_group_of(item) for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: (xdist_group_of(item) != "pipeline_run", xdist_group_of(item) not in slow))


@pytest.fixture(scope="module")
def one_torch_thread():
    """One intra-op thread for a module's tests (``pytestmark = pytest.mark.usefixtures(...)``):
    tiny models, batch-1 forwards and the renderer's many small operations slow down by an order
    of magnitude with two threads spin-waiting on a busy 2-core machine."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory) -> Path:
    """The quickstart preset at 64×48, 40 frames per sequence (2 train sequences, 1 test)."""
    from vipr.synth import synth

    out = tmp_path_factory.mktemp("synthetic") / "quickstart"
    return synth(preset="quickstart", out=str(out), width=64, height=48, frames=40, progress=False, workers=1)


@pytest.fixture(scope="session")
def pipeline_run(synthetic_root, tmp_path_factory):
    """The quickstart pipeline on the tiny data, every stage with the debug overlay."""
    from pipelines import write_pipeline
    from vipr.orchestration.cli import main

    folder = tmp_path_factory.mktemp("pipeline")
    out = folder / "runs"
    config = write_pipeline(folder, synthetic_root, out)
    assert main(["pipeline", "--config", str(config)]) == 0
    return config, out
