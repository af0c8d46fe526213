"""Flow backends, the FlowNet2-S checkpoint layout and zone features (paper §3.2, docs/design.md §4).

Convention pinned here: flow goes from image1 to image2, channel 0 = Δu (right), channel 1 = Δv
(down); the content at pixel (u, v) of image1 is at (u + Δu, v + Δv) in image2.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from vipr.core.errors import ConfigError
from vipr.flow import (
    BACKEND_NAMES,
    DisBackend,
    FlowNet2S,
    FlowNet2SBackend,
    RaftBackend,
    build_flow_backend,
    default_backend_name,
    window_zone_features,
    zone_features,
    zone_means,
)
from vipr.flow.flownet2s import next_multiple

needs_cuda = pytest.mark.needs_cuda


# -- synthetic frames ----------------------------------------------------------------------
def texture(height: int, width: int, seed: int = 0) -> np.ndarray:
    """A smooth random colour texture, (H, W, 3) uint8 RGB, full 0-255 range."""
    noise = np.random.default_rng(seed).uniform(0, 255, (height, width, 3)).astype(np.float32)
    noise = cv2.GaussianBlur(noise, (0, 0), 1.5)
    return ((noise - noise.min()) / (noise.max() - noise.min()) * 255).astype(np.uint8)


def to_batch(*images: np.ndarray) -> torch.Tensor:
    return torch.stack([torch.from_numpy(image).permute(2, 0, 1) for image in images])


def shifted_pair(height: int, width: int, dx: int, dy: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Two crops of one texture; the content moves by (+dx, +dy) pixels from the first to the second."""
    big = texture(height + 40, width + 40, seed)
    first = big[20:20 + height, 20:20 + width]
    second = big[20 - dy:20 - dy + height, 20 - dx:20 - dx + width]
    return to_batch(first), to_batch(second)


def homography_pair(height: int, width: int, seed: int = 1):
    """A textured plane seen before and after a small rotation, zoom, shift and tilt (a homography M).

    Returns both frames (1, 3, H, W) uint8, the exact flow (2, H, W) = M·x - x and the mask of
    pixels that stay inside the second frame.
    """
    first = texture(height, width, seed)
    centre = np.array([width / 2, height / 2])
    angle, scale = np.deg2rad(2.0), 1.03
    rotation = scale * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    matrix = np.eye(3)
    matrix[:2, :2] = rotation
    matrix[:2, 2] = centre - rotation @ centre + np.array([1.5, -1.0])
    matrix[2, :2] = [1e-4, -5e-5]
    # warpPerspective(src, M) puts the content at src pixel x at M·x in the output.
    second = cv2.warpPerspective(first, matrix, (width, height), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_REFLECT)
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    mapped = np.stack([u, v, np.ones_like(u)], axis=-1) @ matrix.T
    mu, mv = mapped[..., 0] / mapped[..., 2], mapped[..., 1] / mapped[..., 2]
    flow = torch.from_numpy(np.stack([mu - u, mv - v])).float()
    inside = torch.from_numpy((mu >= 0) & (mu <= width - 1) & (mv >= 0) & (mv <= height - 1))
    return to_batch(first), to_batch(second), flow, inside


def end_point_error(flow: torch.Tensor, truth: torch.Tensor, mask: torch.Tensor) -> float:
    return torch.linalg.vector_norm(flow - truth, dim=0)[mask].mean().item()


@pytest.fixture(scope="module")
def flownet() -> FlowNet2SBackend:
    torch.manual_seed(0)
    return FlowNet2SBackend(random_weights=True)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> tuple:
    """A FlowNet2-S file in the released layout: the weights under "state_dict" beside bookkeeping."""
    torch.manual_seed(1)
    reference = FlowNet2S().eval()
    path = tmp_path_factory.mktemp("weights") / "FlowNet2-S_checkpoint.pth.tar"
    torch.save({"arch": "FlowNet2S", "epoch": 1, "best_EPE": 2.5, "state_dict": reference.state_dict()}, path)
    return path, reference


@pytest.fixture(scope="module")
def raft() -> RaftBackend:
    torch.manual_seed(0)
    return RaftBackend("small", random_weights=True, num_flow_updates=2)


# -- DIS -----------------------------------------------------------------------------------
@pytest.mark.parametrize("preset", ["ultrafast", "fast", "medium"])
def test_dis_sign_convention_on_a_shifted_texture(preset):
    image1, image2 = shifted_pair(96, 128, dx=3, dy=-2)
    flow = DisBackend(preset)(image1, image2)
    assert flow.shape == (1, 2, 96, 128) and flow.dtype == torch.float32
    interior = flow[0, :, 12:-12, 12:-12].mean(dim=(1, 2))
    torch.testing.assert_close(interior, torch.tensor([3.0, -2.0]), atol=0.25, rtol=0)


def test_dis_end_point_error_far_below_zero_flow_on_a_homography():
    image1, image2, truth, inside = homography_pair(96, 128)
    flow = DisBackend("medium")(image1, image2)[0]
    zero = end_point_error(torch.zeros_like(truth), truth, inside)
    assert zero > 1.5  # the motion is not trivial
    assert end_point_error(flow, truth, inside) < 0.2 * zero


def test_dis_takes_float_input_in_0_255_and_batches():
    image1, image2 = shifted_pair(64, 64, dx=2, dy=1)
    backend = DisBackend("fast")
    reference = backend(image1, image2)
    torch.testing.assert_close(backend(image1.float(), image2.float()), reference)
    batch = backend(torch.cat([image1, image2]), torch.cat([image2, image1]))
    assert batch.shape == (2, 2, 64, 64)
    torch.testing.assert_close(batch[:1], reference)


def test_dis_settings_resolve_the_preset_and_overrides():
    settings = DisBackend("fast", patch_size=12).settings()
    assert settings["preset"] == "fast" and settings["patch_size"] == 12
    assert settings != DisBackend("fast").settings()
    assert DisBackend("ultrafast").identity()["weights_sha256"] is None
    with pytest.raises(ConfigError, match="preset"):
        DisBackend("slow")


def test_dis_backend_pickles_for_dataloader_workers():
    import pickle

    backend = DisBackend("fast")
    image1, image2 = shifted_pair(64, 64, dx=1, dy=1)
    backend(image1, image2)  # builds the OpenCV object, which does not pickle
    clone = pickle.loads(pickle.dumps(backend))
    torch.testing.assert_close(clone(image1, image2), backend(image1, image2))


def test_dis_on_generated_warehouse_pair_against_depth_flow(tmp_path):
    """EPE against flow from depth on a rendered pair (vipr.synth and vipr.core.camera)."""
    synth = pytest.importorskip("vipr.synth").synth
    camera = pytest.importorskip("vipr.core.camera")
    from vipr.core.images import load_rgb
    from vipr.core.camera import Intrinsics
    from vipr.data.sevenscenes import read_depth, read_pose_file

    root = synth(preset="quickstart", out=str(tmp_path / "q"), width=96, height=72, frames=4, progress=False)
    scene = next(path for path in root.iterdir() if (path / "intrinsics.json").is_file())
    intrinsics = Intrinsics.from_json(scene / "intrinsics.json")
    K = torch.tensor([[intrinsics.fx, 0, intrinsics.cx], [0, intrinsics.fy, intrinsics.cy], [0, 0, 1]],
                     dtype=torch.float64)
    sequence = sorted(path for path in scene.iterdir() if path.name.startswith("seq-"))[0]
    backend = DisBackend("medium")
    errors, zeros = [], []
    for index in range(3):
        frame_a, frame_b = (sequence / f"frame-{i:06d}" for i in (index, index + 1))
        pose_a = torch.as_tensor(read_pose_file(frame_a.with_name(frame_a.name + ".pose.txt")), dtype=torch.float64)
        pose_b = torch.as_tensor(read_pose_file(frame_b.with_name(frame_b.name + ".pose.txt")), dtype=torch.float64)
        depth = torch.as_tensor(read_depth(frame_a.with_name(frame_a.name + ".depth.png")), dtype=torch.float64)
        truth, valid = camera.flow_from_depth(depth, K, pose_a, pose_b)
        image_a = load_rgb(frame_a.with_name(frame_a.name + ".color.png"))[None]
        image_b = load_rgb(frame_b.with_name(frame_b.name + ".color.png"))[None]
        flow = backend(image_a, image_b)[0].double()
        errors.append(end_point_error(flow, truth, valid))
        zeros.append(end_point_error(torch.zeros_like(truth), truth, valid))
    assert np.mean(errors) < 0.5 * np.mean(zeros), (errors, zeros)


# -- FlowNet2-S ----------------------------------------------------------------------------
def test_flownet2s_state_dict_has_the_official_layout():
    state = FlowNet2S().state_dict()
    expected_shapes = {
        "conv1.0.weight": (64, 6, 7, 7),
        "conv1.0.bias": (64,),
        "conv3_1.0.weight": (256, 256, 3, 3),
        "conv6_1.0.weight": (1024, 1024, 3, 3),
        "deconv5.0.weight": (1024, 512, 4, 4),
        "deconv2.0.bias": (64,),
        "predict_flow6.weight": (2, 1024, 3, 3),
        "predict_flow2.weight": (2, 194, 3, 3),
        "predict_flow2.bias": (2,),
        "upsampled_flow6_to_5.weight": (2, 2, 4, 4),
        "upsampled_flow3_to_2.weight": (2, 2, 4, 4),
    }
    for key, shape in expected_shapes.items():
        assert tuple(state[key].shape) == shape, key
    assert "upsampled_flow6_to_5.bias" not in state  # bias=False in flownet2-pytorch
    assert len(state) == 10 * 2 + 4 * 2 + 5 * 2 + 4  # convs, deconvs, predictions, flow upsamplers
    assert sum(tensor.numel() for tensor in state.values()) == 38_676_506


def test_flownet2s_checkpoint_loads_strictly(checkpoint, flownet):
    path, reference = checkpoint
    backend = build_flow_backend("flownet2s", weights=str(path))
    for key, tensor in reference.state_dict().items():
        torch.testing.assert_close(backend.network.state_dict()[key], tensor, rtol=0, atol=0)
    assert backend.identity()["weights_sha256"] != flownet.identity()["weights_sha256"]
    image1, image2 = shifted_pair(64, 128, dx=2, dy=1)
    with torch.no_grad():
        expected = reference(image1.float(), image2.float())
    torch.testing.assert_close(backend(image1, image2), expected)


def test_flownet2s_output_shape_dtype_and_no_grad(flownet):
    image1, image2 = shifted_pair(64, 128, dx=2, dy=1)
    flow = flownet(image1, image2)
    assert flow.shape == (1, 2, 64, 128) and flow.dtype == torch.float32
    assert not flow.requires_grad and torch.isfinite(flow).all()
    assert not flow.is_inference()  # usable as the input of a network that trains
    torch.testing.assert_close(flownet(image1.float(), image2.float()), flow)


def test_flownet2s_normalisation_follows_the_original():
    # Per sample and channel: mean over both frames and all pixels, then / 255 (rgb_max).
    image1 = torch.rand(2, 3, 64, 64) * 255
    image2 = torch.rand(2, 3, 64, 64) * 255
    x = FlowNet2S.normalise(image1, image2)
    assert x.shape == (2, 6, 64, 64)
    mean = torch.stack([image1, image2], dim=2).mean(dim=(2, 3, 4))  # (B, 3)
    torch.testing.assert_close(x[:, :3], (image1 - mean[..., None, None]) / 255)
    torch.testing.assert_close(x[:, 3:], (image2 - mean[..., None, None]) / 255)


@pytest.fixture(scope="module")
def constant_flownet(tmp_path_factory) -> FlowNet2SBackend:
    """FlowNet2-S whose weights are zero except predict_flow2's bias: it outputs (4, -3) px everywhere."""
    network = FlowNet2S()
    with torch.no_grad():
        for tensor in network.state_dict().values():
            tensor.zero_()
        network.predict_flow2.bias.copy_(torch.tensor([4.0, -3.0]) / 20.0)  # div_flow = 20
    path = tmp_path_factory.mktemp("weights") / "constant.pth"
    torch.save({"state_dict": network.state_dict()}, path)
    return FlowNet2SBackend(path)


@pytest.mark.parametrize("height, width", [(70, 100), (64, 130), (128, 64)])
def test_flownet2s_resizes_to_multiples_of_64_and_rescales_the_flow(constant_flownet, height, width):
    assert next_multiple(height) % 64 == 0 and next_multiple(width) % 64 == 0
    image = torch.randint(0, 256, (2, 3, height, width), dtype=torch.uint8)
    flow = constant_flownet(image, image)
    assert flow.shape == (2, 2, height, width)
    # 4 px at the network's width next_multiple(W) is 4·W/next_multiple(W) px of the input.
    expected = torch.tensor([4.0 * width / next_multiple(width), -3.0 * height / next_multiple(height)])
    torch.testing.assert_close(flow, expected.view(1, 2, 1, 1).expand_as(flow))


def test_flownet2s_network_refuses_sizes_that_are_not_multiples_of_64():
    with pytest.raises(ValueError, match="multiples of 64"):
        FlowNet2S()(torch.zeros(1, 3, 64, 100), torch.zeros(1, 3, 64, 100))


def test_flownet2s_weights_errors(tmp_path):
    with pytest.raises(ConfigError, match="needs weights.*FlowNet2-S_checkpoint"):
        build_flow_backend("flownet2s")
    with pytest.raises(ConfigError, match="no such file"):
        build_flow_backend("flownet2s", weights=str(tmp_path / "missing.pth.tar"))
    (tmp_path / "garbage.pth").write_bytes(b"not a torch file")
    with pytest.raises(ConfigError, match="not a weights-only torch file"):
        FlowNet2SBackend(tmp_path / "garbage.pth")
    # A pickle that needs code to load (here a module object) is refused by weights_only=True.
    torch.save({"state_dict": torch.nn.Linear(2, 2)}, tmp_path / "pickled.pth")
    with pytest.raises(ConfigError, match="not a weights-only torch file"):
        FlowNet2SBackend(tmp_path / "pickled.pth")
    torch.save({"epoch": 3}, tmp_path / "nostate.pth")
    with pytest.raises(ConfigError, match="no state dict"):
        FlowNet2SBackend(tmp_path / "nostate.pth")

    state = FlowNet2S().state_dict()
    broken = dict(state)
    del broken["conv1.0.weight"], broken["predict_flow6.bias"]
    broken["corr.weight"] = torch.zeros(1)
    broken["deconv5.0.weight"] = torch.zeros(1024, 256, 4, 4)
    torch.save({"state_dict": broken}, tmp_path / "broken.pth")
    with pytest.raises(ConfigError) as error:
        FlowNet2SBackend(tmp_path / "broken.pth")
    message = str(error.value)
    for fragment in ("missing keys 2: conv1.0.weight, predict_flow6.bias", "unexpected keys 1: corr.weight",
                     "deconv5.0.weight (1024, 256, 4, 4) instead of (1024, 512, 4, 4)", "broken.pth"):
        assert fragment in message
    with pytest.raises(ConfigError, match="not both"):
        FlowNet2SBackend(tmp_path / "broken.pth", random_weights=True)


# -- RAFT ----------------------------------------------------------------------------------
@pytest.mark.parametrize("height, width", [(90, 100), (136, 140)])
def test_raft_shapes_with_padding(raft, height, width):
    # Random weights: only shapes and dtype mean anything. 90×100 is padded to RAFT's minimum
    # 128×128, 136×140 to the next multiples of 8.
    image = torch.randint(0, 256, (1, 3, height, width), dtype=torch.uint8)
    flow = raft(image, image)
    assert flow.shape == (1, 2, height, width) and flow.dtype == torch.float32
    assert torch.isfinite(flow).all()


def test_raft_weights_load_from_a_local_state_dict(tmp_path, raft):
    path = tmp_path / "raft_small.pth"
    torch.save(raft.network.state_dict(), path)
    loaded = build_flow_backend("raft_small", weights=str(path), num_flow_updates=2)
    assert loaded.name == "raft_small" and loaded.settings() == raft.settings()
    image = torch.randint(0, 256, (1, 3, 128, 128), dtype=torch.uint8)
    torch.testing.assert_close(loaded(image, image.flip(-1)), raft(image, image.flip(-1)))
    # The same weights under "state_dict", or saved from nn.DataParallel ("module." prefix), load too.
    state = raft.network.state_dict()
    torch.save({"state_dict": state, "epoch": 3}, tmp_path / "wrapped.pth")
    torch.save({f"module.{key}": value for key, value in state.items()}, tmp_path / "parallel.pth")
    for name in ("wrapped.pth", "parallel.pth"):
        other = RaftBackend("small", tmp_path / name, num_flow_updates=2)
        torch.testing.assert_close(other.network.state_dict(), state)
    with pytest.raises(ConfigError, match="raft_large needs weights"):
        build_flow_backend("raft_large")
    with pytest.raises(ConfigError, match="does not fit"):
        build_flow_backend("raft_large", weights=str(path))


# -- factory -------------------------------------------------------------------------------
def test_factory_names_default_rule_and_errors(checkpoint):
    assert BACKEND_NAMES == ("dis", "flownet2s", "raft_small", "raft_large")
    assert default_backend_name(None) == "dis" and default_backend_name("w.pth") == "flownet2s"
    assert isinstance(build_flow_backend(), DisBackend)
    assert build_flow_backend("dis", preset="ultrafast").settings()["preset"] == "ultrafast"
    path, _ = checkpoint
    assert isinstance(build_flow_backend(weights=str(path)), FlowNet2SBackend)
    with pytest.raises(ConfigError, match="expected one of dis, flownet2s, raft_small, raft_large"):
        build_flow_backend("farneback")
    with pytest.raises(ConfigError, match="takes no weights"):
        build_flow_backend("dis", weights=str(path))
    with pytest.raises(ConfigError, match="unknown option.*presett.*accepted: .*preset"):
        build_flow_backend("dis", presett="fast")


def test_backends_check_their_inputs():
    backend = DisBackend("ultrafast")
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        backend(torch.zeros(3, 64, 64, dtype=torch.uint8), torch.zeros(3, 64, 64, dtype=torch.uint8))
    with pytest.raises(ValueError, match="same shape"):
        backend(torch.zeros(1, 3, 64, 64, dtype=torch.uint8), torch.zeros(1, 3, 64, 32, dtype=torch.uint8))
    with pytest.raises(ValueError, match="uint8 or floating"):
        backend(torch.zeros(1, 3, 8, 8, dtype=torch.int64), torch.zeros(1, 3, 8, 8, dtype=torch.int64))


def test_device_policies():
    assert DisBackend.device_policy == "cpu"
    assert FlowNet2SBackend.device_policy == "input" and RaftBackend.device_policy == "input"


@needs_cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_torch_backends_run_on_the_inputs_device(flownet, raft):
    image1, image2 = shifted_pair(64, 128, dx=2, dy=1)
    for backend in (flownet, raft):
        on_cpu = backend(image1, image2)
        on_gpu = backend(image1.cuda(), image2.cuda())
        assert on_gpu.device.type == "cuda"
        torch.testing.assert_close(on_gpu.cpu(), on_cpu, atol=1e-2, rtol=1e-3)
        backend.to("cpu")
    dis = DisBackend("fast")
    assert dis(image1.cuda(), image2.cuda()).device.type == "cuda"


# -- zone features -------------------------------------------------------------------------
def test_zone_features_layout_is_u_zones_row_major_then_v_zones():
    # u = column index, v = 2 · row index on 64 × 64: zones of 4 × 4 pixels.
    rows, columns = torch.meshgrid(torch.arange(64.0), torch.arange(64.0), indexing="ij")
    flow = torch.stack([columns, 2 * rows])[None]
    features = zone_features(flow)
    assert features.shape == (1, 512) and features.dtype == torch.float32
    for r, c in [(0, 0), (0, 1), (1, 0), (5, 11), (15, 15)]:
        assert features[0, r * 16 + c] == pytest.approx(4 * c + 1.5)  # mean of columns 4c … 4c+3
        assert features[0, 256 + r * 16 + c] == pytest.approx(2 * (4 * r + 1.5))
    torch.testing.assert_close(features.view(1, 2, 16, 16), zone_means(flow))


def test_zone_means_are_exact_area_means_for_any_size():
    flow = torch.randn(2, 2, 120, 100, dtype=torch.float64)
    # Reference: repeat every pixel 16 × 16 times; then each zone is exactly H × W whole pixels.
    fine = flow.repeat_interleave(16, dim=2).repeat_interleave(16, dim=3)
    torch.testing.assert_close(zone_means(flow), F.adaptive_avg_pool2d(fine, 16))
    # The same as OpenCV's area resampling, and as adaptive pooling when 16 divides H and W.
    area = cv2.resize(flow[0, 0].numpy(), (16, 16), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(zone_means(flow)[0, 0].numpy(), area, atol=1e-6)
    divisible = torch.randn(1, 2, 64, 96)
    torch.testing.assert_close(zone_means(divisible), F.adaptive_avg_pool2d(divisible, 16))
    # A constant flow has that constant in every zone, also for sizes smaller than 16.
    torch.testing.assert_close(zone_means(torch.full((1, 2, 10, 7), 3.0)), torch.full((1, 2, 16, 16), 3.0))


def test_zone_features_units():
    flow = torch.zeros(1, 2, 48, 80)
    flow[:, 0], flow[:, 1] = 8.0, -6.0
    features = zone_features(flow, zones=4, units="fraction")
    assert features.shape == (1, 32)
    torch.testing.assert_close(features[0, :16], torch.full((16,), 8.0 / 80))
    torch.testing.assert_close(features[0, 16:], torch.full((16,), -6.0 / 48))
    with pytest.raises(ValueError, match="units"):
        zone_features(flow, units="metres")
    with pytest.raises(ValueError, match=r"\(B, 2, H, W\)"):
        zone_features(torch.zeros(1, 3, 8, 8))


def test_window_zone_features_stack_the_three_pairs():
    frames = torch.stack([to_batch(texture(64, 64, seed))[0] for seed in range(4)])
    frames = torch.stack([frames, frames.flip(0)])  # (B=2, 4, 3, 64, 64)
    backend = DisBackend("ultrafast")
    features = window_zone_features(backend, frames)
    assert features.shape == (2, 3, 512)
    for b in range(2):
        for pair in range(3):
            expected = zone_features(backend(frames[b, pair][None], frames[b, pair + 1][None]))[0]
            torch.testing.assert_close(features[b, pair], expected)
    with pytest.raises(ValueError, match=r"\(B, 4, 3, H, W\)"):
        window_zone_features(backend, frames[:, :3])
