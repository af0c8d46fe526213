"""Pretrained weights the way torchvision loads them: by name from torch.hub's cache, downloaded once."""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import pytest
import torch
import torchvision
from helpers import files_of, loopback_server

from vipr.core.errors import ConfigError
from vipr.core.weights import FROM_CHECKPOINT, fetch_to_hub_cache, hub_cache_file
from vipr.nets.apr import Encoder
from vipr.stages.apr import APRModule


def test_imagenet_by_name_loads_torchvisions_file_from_the_hub_cache():
    """conftest.py seeded TORCH_HOME with a generated googlenet-1378be20.pth, as torchvision names it."""
    weights = torchvision.models.GoogLeNet_Weights.IMAGENET1K_V1
    path = hub_cache_file(weights.url)
    assert path.name == "googlenet-1378be20.pth" and path.is_file()
    encoder = Encoder("googlenet", "imagenet")
    stored = torch.load(path, weights_only=True)
    assert torch.equal(encoder.network.conv1.conv.weight, stored["conv1.conv.weight"])
    assert encoder.network.transform_input  # ImageNet weights expect torchvision's input transform


def test_a_stage_rebuilt_from_its_checkpoint_keeps_the_imagenet_input_and_reads_no_file(monkeypatch):
    monkeypatch.setenv("TORCH_HOME", "/nonexistent-torch-home")
    encoder = Encoder("googlenet", FROM_CHECKPOINT)
    assert encoder.network.transform_input
    assert not Encoder("googlenet", None).network.transform_input


def test_a_from_scratch_encoder_slower_than_the_heads_is_refused():
    with pytest.raises(ConfigError, match="backbone_learning_rate .* from scratch"):
        APRModule(backbone="resnet18", head_width=8, learning_rate=1e-4, backbone_learning_rate=1e-5)
    APRModule(backbone="resnet18", head_width=8, learning_rate=1e-4, backbone_learning_rate=1e-4)


@pytest.fixture
def server(tmp_path):
    """A loopback HTTP server over tmp_path/served."""
    root = tmp_path / "served"
    root.mkdir()
    with loopback_server(files_of(root)) as url:
        yield root, url


def published(root: Path, stem: str, content: bytes, digest: str | None = None) -> str:
    name = f"{stem}-{(digest or hashlib.sha256(content).hexdigest())[:8]}.pth"
    (root / name).write_bytes(content)
    return name


def test_a_missing_file_is_downloaded_into_the_cache_hash_checked(server, tmp_path, monkeypatch):
    root, base = server
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "home"))
    buffer = tmp_path / "weights.pth"
    torch.save({"w": torch.arange(4.0)}, buffer)
    name = published(root, "tiny", buffer.read_bytes())
    path = fetch_to_hub_cache(f"{base}/{name}", key="test", expected="a test file", progress=False)
    assert path == tmp_path / "home" / "hub" / "checkpoints" / name
    assert torch.equal(torch.load(path, weights_only=True)["w"], torch.arange(4.0))
    # A second call reads the cache, even with the server gone.
    (root / name).unlink()
    assert fetch_to_hub_cache(f"{base}/{name}", key="test", expected="a test file", progress=False) == path

    bad = published(root, "corrupt", b"not the published bytes", digest="0" * 64)
    with pytest.raises(ConfigError, match=f"{bad} is not in the torch hub cache"):
        fetch_to_hub_cache(f"{base}/{bad}", key="test", expected="a test file", progress=False)
    assert sorted(p.name for p in path.parent.iterdir()) == [name]  # nothing half-written stays


def test_offline_is_one_clear_error_naming_the_file_and_where_to_put_it(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty"))
    # No network, also where the tests run online: every HTTPS request goes to a closed port.
    for name in ("no_proxy", "NO_PROXY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("https_proxy", "http://127.0.0.1:9")
    monkeypatch.setenv("HTTPS_PROXY", "http://127.0.0.1:9")
    started = time.monotonic()
    with pytest.raises(ConfigError) as error:
        Encoder("resnet18", "imagenet")
    message = str(error.value)
    assert time.monotonic() - started < 30
    assert "resnet18-f37072fd.pth is not in the torch hub cache" in message
    # Where torchvision publishes the file (its weight enum's URL; never requested: the proxy is closed).
    assert torchvision.models.ResNet18_Weights.IMAGENET1K_V1.url in message
    assert str(tmp_path / "empty" / "hub" / "checkpoints" / "resnet18-f37072fd.pth") in message
    assert "\n" not in message
