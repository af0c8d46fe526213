"""The synthetic warehouse generator (vipr.synth): files, geometry, exactness, determinism, errors."""

from __future__ import annotations

import dataclasses
import json
import os
import stat
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from vipr.core.camera import backproject, transform_points, warp
from vipr.core.camera import Intrinsics
from vipr.core.errors import ViprError
from vipr.core.geometry import is_rotation_matrix
from vipr.synth import (
    GENERATOR_VERSION,
    PRESETS,
    Effects,
    Run,
    build_scene,
    plan_runs,
    render_frame,
    render_frames,
    synth,
)
from vipr.synth.effects import apply_lighting, motion_blur
from vipr.synth.materials import Material

SEED = 3
# In-process rendering (workers=1): spawning worker processes costs seconds, tiny data does not.
TINY = {"width": 64, "height": 48, "frames": 6, "workers": 1}


# Render on one intra-op thread, as generation does.
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def quickstart(tmp_path_factory, one_torch_thread) -> Path:
    out = tmp_path_factory.mktemp("synth") / "quickstart"
    synth(preset="quickstart", out=str(out), seed=SEED, progress=False, **TINY)
    return out


def read_pose(path: Path) -> torch.Tensor:
    return torch.tensor(np.loadtxt(path), dtype=torch.float64)


def read_depth(path: Path) -> torch.Tensor:
    millimetres = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert millimetres.dtype == np.uint16
    return torch.from_numpy(millimetres.astype(np.float32) / 1000.0)


def read_rgb(path: Path) -> torch.Tensor:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return torch.from_numpy(np.ascontiguousarray(bgr[..., ::-1])).permute(2, 0, 1).float() / 255.0


def depth_edges(depth: torch.Tensor, relative: float = 0.03) -> torch.Tensor:
    """Pixels next to a depth discontinuity, where bilinear resampling mixes two surfaces."""
    d = depth[None, None]
    high = F.max_pool2d(d, 3, 1, 1)
    low = -F.max_pool2d(-d, 3, 1, 1)
    return ((high - low) > relative * low.clamp_min(1e-3))[0, 0]


def test_layout_and_metadata(quickstart: Path):
    scene = quickstart / "warehouse"
    meta = json.loads((quickstart / "synth.json").read_text())
    assert meta["preset"] == "quickstart" and meta["seed"] == SEED
    assert (meta["width"], meta["height"]) == (64, 48)
    assert meta["generator_version"] == GENERATOR_VERSION
    assert sorted(p.name for p in scene.iterdir()) == [
        "TestSplit.txt", "TrainSplit.txt", "intrinsics.json", "seq-01", "seq-02", "seq-03", "sequences.json",
    ]
    assert (scene / "TrainSplit.txt").read_text() == "sequence1\nsequence2\n"
    assert (scene / "TestSplit.txt").read_text() == "sequence3\n"
    intrinsics = Intrinsics.from_json(scene / "intrinsics.json")
    assert (intrinsics.width, intrinsics.height) == (64, 48)
    assert intrinsics.cx == 31.5 and intrinsics.fx == intrinsics.fy
    sequences = json.loads((scene / "sequences.json").read_text())
    assert sorted(sequences) == ["seq-01", "seq-02", "seq-03"]
    assert [sequences[s]["split"] for s in sorted(sequences)] == ["train", "train", "test"]
    assert sequences["seq-01"]["trajectory"] == "zigzag-horizontal"
    assert sequences["seq-02"]["trajectory"] == "grid"
    assert sequences["seq-03"]["trajectory"] == "diagonal"
    for entry in sequences.values():
        assert entry["camera"] == "cam0" and entry["frames"] == 6 and entry["frame_rate_hz"] > 0
        assert set(entry["effects"]) >= {"gain", "exposure_s", "noise_sigma", "volatile"}
    for folder in ("seq-01", "seq-02", "seq-03"):
        names = sorted(p.name for p in (scene / folder).iterdir())
        expected = sorted(f"frame-{i:06d}.{kind}" for i in range(6) for kind in ("color.png", "depth.png", "pose.txt"))
        assert names == expected
    colour = cv2.imread(str(scene / "seq-01" / "frame-000000.color.png"), cv2.IMREAD_UNCHANGED)
    assert colour.shape == (48, 64, 3) and colour.dtype == np.uint8
    # Nothing but the output itself is left beside it.
    assert [p.name for p in quickstart.parent.iterdir()] == ["quickstart"]


def test_poses_are_camera_to_world_rotations_at_rig_height(quickstart: Path):
    scene = build_scene(PRESETS["quickstart"].scene, SEED)
    region = scene.region
    for path in sorted((quickstart / "warehouse").glob("seq-*/frame-*.pose.txt")):
        pose = read_pose(path)
        assert pose.shape == (4, 4)
        assert pose[3].tolist() == [0.0, 0.0, 0.0, 1.0]
        assert bool(is_rotation_matrix(pose[:3, :3], atol=1e-6))
        x, y, z = pose[:3, 3].tolist()
        assert abs(z - 1.7) < 0.05  # the camera centre (camera-to-world translation)
        assert region.x0 <= x <= region.x1 and region.y0 <= y <= region.y1
        assert pose[2, 1] < -0.9  # the camera's y axis (image down) points down in the world


def test_files_agree_with_a_fresh_render(quickstart: Path):
    """Depth PNG, pose.txt, intrinsics.json and colour PNG (RGB, not BGR) describe one frame."""
    scene = build_scene(PRESETS["quickstart"].scene, SEED).static()
    folder = quickstart / "warehouse"
    intrinsics = Intrinsics.from_json(folder / "intrinsics.json")
    for frame in ("seq-01/frame-000002", "seq-02/frame-000005"):
        pose = read_pose(folder / f"{frame}.pose.txt")
        fresh = render_frame(scene, intrinsics, pose)
        depth = read_depth(folder / f"{frame}.depth.png")
        assert torch.equal(depth > 0, fresh.depth > 0)
        assert (depth - fresh.depth).abs().max() < 0.001  # millimetre quantisation
        rgb = read_rgb(folder / f"{frame}.color.png")
        error = (rgb - fresh.colour).abs().mean()
        swapped = (rgb.flip(0) - fresh.colour).abs().mean()
        assert error < 3 / 255  # sensor noise of 1 grey level
        assert swapped > 3 * error


def test_depth_and_pose_put_every_pixel_on_the_surface_it_sees(quickstart: Path):
    scene = build_scene(PRESETS["quickstart"].scene, SEED).static()
    folder = quickstart / "warehouse"
    intrinsics = Intrinsics.from_json(folder / "intrinsics.json")
    pose = read_pose(folder / "seq-03" / "frame-000004.pose.txt")
    depth = read_depth(folder / "seq-03" / "frame-000004.depth.png")
    surface = render_frame(scene, intrinsics, pose).surface
    points = transform_points(pose, backproject(depth.double(), intrinsics.matrix()))
    valid = depth > 0
    box = surface[valid]
    low, high = scene.box_min[box].double(), scene.box_max[box].double()
    world = points[valid]
    tolerance = 0.002
    assert ((world >= low - tolerance) & (world <= high + tolerance)).all()
    to_face = torch.minimum((world - low).abs(), (world - high).abs()).amin(dim=-1)
    assert to_face.max() < tolerance
    floor = valid & (scene.material[surface.clamp_min(0)] == Material.FLOOR)
    assert floor.sum() > 50 and points[floor][:, 2].abs().max() < tolerance


def test_warping_the_next_frame_reproduces_the_frame():
    """The render is geometrically exact: frame t+1 warped with frame t's depth gives frame t."""
    preset = PRESETS["quickstart"]
    scene = build_scene(preset.scene, SEED).static()
    intrinsics = preset.rig.intrinsics(96, 72)
    K = intrinsics.matrix()
    for plan in plan_runs(preset, scene.region, SEED):
        # Frames 10 and 12: at 3.5 Hz one frame moves the camera too little to tell a warp from none.
        times = plan.trajectory.frame_times(13)[10:13:2]
        poses = preset.rig.camera_poses(plan.trajectory.rig_poses(times))[0]
        frame = render_frames(scene, intrinsics, poses, antialias=True)
        warped, valid = warp(frame.colour[1], frame.depth[0], K, poses[0], poses[1], depth_t1=frame.depth[1])
        # The 90° camera at 96×72: a pixel spans over a degree, so the floor's depth changes by a
        # few per cent between neighbours; 6 % still singles out the edges of objects.
        valid = valid & ~depth_edges(frame.depth[0], relative=0.06)
        assert valid.float().mean() > 0.25
        error = (warped - frame.colour[0]).abs().mean(0)[valid]
        unwarped = (frame.colour[1] - frame.colour[0]).abs().mean(0)[valid]
        assert error.mean() < 0.5 * unwarped.mean()
        assert error.median() < 0.02


def test_same_seed_gives_identical_bytes_and_another_seed_does_not(tmp_path: Path):
    tiny = {"width": 32, "height": 24, "frames": 9, "progress": False}
    first = synth(preset="quickstart", out=str(tmp_path / "a"), seed=5, workers=1, **tiny)
    # Two worker processes share the frames out differently and must write the same bytes.
    second = synth(preset="quickstart", out=str(tmp_path / "b"), seed=5, workers=2, **tiny)
    other = synth(preset="quickstart", out=str(tmp_path / "c"), seed=6, workers=1, **tiny)
    files = sorted(p.relative_to(first) for p in first.rglob("*") if p.is_file())
    assert len(files) == 3 * 9 * 3 + 4 + 1  # frames, splits + intrinsics + sequences, synth.json
    for relative in files:
        assert (first / relative).read_bytes() == (second / relative).read_bytes(), relative
    image = Path("warehouse/seq-01/frame-000000.color.png")
    assert (first / image).read_bytes() != (other / image).read_bytes()


def test_by_default_a_small_dataset_renders_in_this_process(tmp_path: Path, monkeypatch):
    from vipr.synth import generation

    def no_pool(*args, **kwargs):
        raise AssertionError("a pool of worker processes for 27 frames")

    monkeypatch.setattr(generation, "ProcessPoolExecutor", no_pool)
    tiny = {"width": 32, "height": 24, "frames": 9, "progress": False}
    assert generation.POOL_MIN_FRAMES > 3 * 9
    previous = os.umask(0o027)
    try:
        small = synth(preset="quickstart", out=str(tmp_path / "small"), seed=5, **tiny)
    finally:
        os.umask(previous)
    # Published from a temp folder: as readable to the group as any folder the user makes.
    assert stat.S_IMODE(small.stat().st_mode) == 0o750
    with pytest.raises(AssertionError, match="pool"):
        synth(preset="quickstart", out=str(tmp_path / "two"), seed=5, workers=2, **tiny)


def test_frame_spacing_and_free_space_for_every_preset():
    """Consecutive frames 2-20 cm apart (hand-held: under 2 cm), inside the free region, never in a box."""
    for name, preset in PRESETS.items():
        scene = build_scene(preset.scene, 0)
        for plan in plan_runs(preset, scene.region, 0):
            body = plan.trajectory.rig_poses(plan.trajectory.frame_times(plan.frames))
            centres = preset.rig.camera_poses(body)[..., :3, 3]  # (C, N, 3)
            spacing = (centres[:, 1:] - centres[:, :-1]).norm(dim=-1)
            label = f"{name}/{plan.run.name}"
            if plan.run.trajectory == "handheld":
                assert spacing.max() < 0.02, label
                assert spacing.median() > 0.003, label
            else:
                assert spacing.max() <= 0.2, label
                assert spacing.median() >= 0.02, label
            region = scene.region
            assert (body[:, 0, 3] >= region.x0).all() and (body[:, 0, 3] <= region.x1).all(), label
            assert (body[:, 1, 3] >= region.y0).all() and (body[:, 1, 3] <= region.y1).all(), label
            flat = centres.reshape(-1, 3).float()
            inside = ((flat[:, None] > scene.box_min[None]) & (flat[:, None] < scene.box_max[None])).all(-1)
            assert not inside.any(), label


def test_volatile_objects_only_in_test_sequences(tmp_path: Path):
    base = PRESETS["industry2"]
    motion = base.runs[0].motion
    preset = dataclasses.replace(
        base,
        runs=(
            Run("train-diagonal", "train", "diagonal", motion, frames=3),
            Run("test-diagonal", "test", "diagonal", motion, frames=3, effects=Effects(volatile=True)),
        ),
        width=64,
        height=48,
    )
    from vipr.synth import generate

    out = generate(preset, tmp_path / "volatile", seed=0, progress=False, workers=1)
    full = build_scene(preset.scene, 0)
    static = full.static()
    assert full.volatile.any() and not static.volatile.any()
    folder = out / base.scene.name
    sequences = json.loads((folder / "sequences.json").read_text())
    intrinsics = Intrinsics.from_json(folder / "intrinsics.json")
    volatile_seen = {"train": 0, "test": 0}
    for name, entry in sequences.items():
        assert entry["effects"]["volatile"] == (entry["split"] == "test")
        for index in range(3):
            pose = read_pose(folder / name / f"frame-{index:06d}.pose.txt")
            depth = read_depth(folder / name / f"frame-{index:06d}.depth.png")
            with_volatile = render_frame(full, intrinsics, pose).depth
            without = render_frame(static, intrinsics, pose).depth
            expected = with_volatile if entry["split"] == "test" else without
            assert (depth - expected).abs().max() < 0.001, name
            volatile_seen[entry["split"]] += int(((with_volatile - without).abs() > 0.01).any())
    # Volatile objects were in view in both splits, and only the test split shows them.
    assert volatile_seen["train"] > 0 and volatile_seen["test"] > 0


def test_failure_leaves_no_output(tmp_path: Path, monkeypatch):
    import vipr.synth.generation as generation_module

    calls = []
    original = generation_module.write_pose

    def failing_write_pose(folder, index, pose):
        calls.append(index)
        if len(calls) == 4:
            raise RuntimeError("disk full")
        return original(folder, index, pose)

    monkeypatch.setattr(generation_module, "write_pose", failing_write_pose)
    out = tmp_path / "data" / "quickstart"
    with pytest.raises(RuntimeError, match="disk full"):
        synth(preset="quickstart", out=str(out), width=32, height=24, frames=4, progress=False, workers=1)
    assert not out.exists()
    assert list(out.parent.iterdir()) == []


def test_refuses_non_empty_output_unless_overwrite(tmp_path: Path, monkeypatch):
    out = tmp_path / "existing"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    tiny = {"width": 32, "height": 24, "frames": 2, "progress": False, "workers": 1}
    with pytest.raises(ViprError, match="not empty") as error:
        synth(preset="quickstart", out=str(out), **tiny)
    assert str(out) in str(error.value)
    assert (out / "keep.txt").read_text() == "mine"
    # overwrite replaces only a dataset vipr synth wrote: not a folder of the user's ...
    with pytest.raises(ViprError, match="holds no synth.json"):
        synth(preset="quickstart", out=str(out), overwrite=True, **tiny)
    assert (out / "keep.txt").read_text() == "mine"
    # ... nor the working directory an empty --out names.
    monkeypatch.chdir(out)
    with pytest.raises(ViprError, match="holds no synth.json"):
        synth(preset="quickstart", out="", overwrite=True, **tiny)
    assert (out / "keep.txt").read_text() == "mine"
    generated = tmp_path / "generated"
    synth(preset="quickstart", out=str(generated), **tiny)
    (generated / "extra.txt").write_text("old")
    synth(preset="quickstart", out=str(generated), overwrite=True, **tiny)
    assert not (generated / "extra.txt").exists() and (generated / "synth.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing", "generated"]
    # An existing empty folder is fine without overwrite.
    empty = tmp_path / "empty"
    empty.mkdir()
    synth(preset="quickstart", out=str(empty), **tiny)
    assert (empty / "synth.json").exists()


def test_errors_name_the_value_and_the_allowed_ones(tmp_path: Path):
    with pytest.raises(ViprError) as error:
        synth(preset="warehouse9", out=str(tmp_path / "x"))
    assert "warehouse9" in str(error.value)
    for name in PRESETS:
        assert name in str(error.value)
    with pytest.raises(ViprError, match=r"width=100 .*multiple of 8"):
        synth(preset="quickstart", out=str(tmp_path / "x"), width=100)
    with pytest.raises(ViprError, match=r"height=50 .*multiple of 8"):
        synth(preset="quickstart", out=str(tmp_path / "x"), height=50)
    with pytest.raises(ViprError, match="frames=1"):
        synth(preset="quickstart", out=str(tmp_path / "x"), frames=1)
    assert not (tmp_path / "x").exists()


def test_presets_are_valid():
    assert set(PRESETS) == {"quickstart", "industry1", "industry2", "industry3", "sevenscenes"}
    for name, preset in PRESETS.items():
        assert preset.name == name
        assert preset.problems() == []
        assert any(run.split == "train" for run in preset.runs) and any(run.split == "test" for run in preset.runs)
    assert PRESETS["quickstart"].problems() == []
    broken = PRESETS["quickstart"].with_overrides(width=60)
    assert any("width=60" in problem for problem in broken.problems())
    assert len(PRESETS["industry2"].rig.cameras) == 3 and PRESETS["industry2"].rig.height_m == 1.7
    assert len(PRESETS["industry3"].rig.cameras) == 4 and PRESETS["industry3"].rig.height_m == 2.26


def test_render_frame_sees_sky_through_a_skylight_as_invalid_depth():
    preset = PRESETS["quickstart"]
    scene = build_scene(preset.scene, 0)
    intrinsics = Intrinsics(fx=20.0, fy=20.0, cx=7.5, cy=7.5, width=16, height=16)
    # Camera axes equal to world axes: forward (z) is up.
    looking_up = torch.eye(4, dtype=torch.float64)
    looking_up[:3, 3] = torch.tensor([preset.scene.width_m / 2, preset.scene.depth_m / 3, 1.7], dtype=torch.float64)
    frame = render_frame(scene, intrinsics, looking_up)
    assert frame.colour.shape == (3, 16, 16) and frame.depth.shape == (16, 16)
    assert 0.0 <= frame.colour.min() and frame.colour.max() <= 1.0
    assert frame.surface[8, 8] == -1 and frame.depth[8, 8] == 0.0
    assert ((frame.surface >= 0) == (frame.depth > 0)).all()
    # Looking straight down instead: the floor, 1.7 m away along the optical axis.
    looking_down = looking_up.clone()
    looking_down[:3, :3] = torch.tensor([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]], dtype=torch.float64)
    frame = render_frame(scene, intrinsics, looking_down)
    assert torch.allclose(frame.depth, torch.full_like(frame.depth, 1.7), atol=1e-4)
    assert (scene.material[frame.surface] == Material.FLOOR).all()


def test_screen_space_culling_changes_no_hit():
    """The renderer casts each group only against the pixels of its screen rectangle; casting
    every ray against every group must give the same hits."""
    from vipr.synth.raycast import cast_rays
    from vipr.synth.render import camera_rays

    preset = PRESETS["industry3"]
    scene = build_scene(preset.scene, 1)
    intrinsics = preset.rig.intrinsics(32, 24)
    plan = plan_runs(preset, scene.region, 1)[0]
    times = plan.trajectory.frame_times(plan.frames)[::150]
    poses = preset.rig.camera_poses(plan.trajectory.rig_poses(times)).reshape(-1, 4, 4)
    frame = render_frames(scene, intrinsics, poses)
    origins, directions = camera_rays(intrinsics, poses)
    hits = cast_rays(origins, directions, scene.box_min, scene.box_max, scene.index)
    assert torch.equal(frame.surface.reshape(-1), hits.box)


def test_effects_lighting_and_blur():
    colour = torch.rand(1, 3, 24, 32, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(apply_lighting(colour, Effects(gain=0.5)), colour * 0.5)
    warm = apply_lighting(colour, Effects(colour_temperature=1.0))
    assert (warm[:, 0] > colour[:, 0]).all() and (warm[:, 2] < colour[:, 2]).all()
    depth = torch.full((1, 24, 32), 3.0)
    K = torch.tensor([[30.0, 0.0, 15.5], [0.0, 30.0, 11.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
    pose = torch.eye(4, dtype=torch.float64)[None]
    # A camera at rest does not blur.
    assert torch.allclose(motion_blur(colour, depth, K, pose, pose.expand(3, 1, 4, 4)), colour, atol=1e-6)
    # Moving sideways during the exposure smooths the image along u.
    instants = pose.repeat(5, 1, 1, 1)
    for index, offset in enumerate(torch.linspace(-0.2, 0.2, 5).tolist()):
        instants[index, 0, 0, 3] = offset
    blurred = motion_blur(colour, depth, K, pose, instants)
    horizontal = lambda image: (image[..., 1:] - image[..., :-1]).abs().mean()  # noqa: E731
    assert horizontal(blurred) < 0.6 * horizontal(colour)


def test_industry1_has_eight_cameras_and_a_test_run_per_challenge(tmp_path):
    """Paper §4.1, Scenario #1: eight 60° cameras at 1.7 m, horizontal and vertical zig-zag
    training, one named test run per challenge, the motion-artifacts run on a forklift at 2.26 m;
    each test run is a row of the report (its cameras' sequences carry the run's name)."""
    from vipr.runs.artifacts import ground_truth_streams
    from vipr.runs.report import build_report

    preset = PRESETS["industry1"]
    assert len(preset.rig.cameras) == 8 and preset.rig.horizontal_fov_deg == 60.0
    assert [run.trajectory for run in preset.runs if run.split == "train"] == ["zigzag-horizontal", "zigzag-vertical"]
    challenges = {"scale-transition", "cross", "large-scale", "small-scale", "generalize-open", "generalize-racks",
                  "motion-artifacts", "volatility"}
    assert {run.name for run in preset.runs if run.split == "test"} == {f"test-{name}" for name in challenges}
    root = synth(preset="industry1", out=str(tmp_path / "industry1"), width=32, height=24, frames=4, progress=False,
                 workers=1)
    streams = ground_truth_streams(root, "7scenes", None)
    assert len(streams) == 8 * 8
    runs = {values[5] for values in streams.values()}
    assert runs == {f"test-{name}" for name in challenges} and {values[3] for values in streams.values()} == set(
        preset.rig.cameras)
    heights = {values[5]: float(values[0][:, 2].mean()) for values in streams.values()}
    assert heights["test-motion-artifacts"] == pytest.approx(2.26, abs=0.05)
    assert heights["test-cross"] == pytest.approx(1.7, abs=0.05)
    # Each run keeps to its part of the free region: the small-scale run beside the rack block (low x).
    region = build_scene(preset.scene, 0).region
    small = [values[0][:, 0] for values in streams.values() if values[5] == "test-small-scale"]
    assert max(float(x.max()) for x in small) <= region.x0 + 0.3 * region.width + 0.3

    # The report: a row per test run (the mean over its eight cameras) and a row per camera.
    for method, offset in (("apr", 0.4), ("vipr_paper", 0.3)):
        folder = tmp_path / method
        (folder / "predictions").mkdir(parents=True)
        lines = ["sequence,frame,x,y,z,qw,qx,qy,qz"]
        for name, (positions, quaternions, *_) in streams.items():
            for frame in range(len(positions)):
                x, y, z = (positions[frame] + torch.tensor([offset, 0.0, 0.0], dtype=positions.dtype)).tolist()
                lines.append(f"{name},{frame}," + ",".join(f"{v:.6f}" for v in (x, y, z, *quaternions[frame].tolist())))
        (folder / "predictions" / "test.csv").write_text("\n".join(lines) + "\n")
        rows = {name: {"position_median_m": offset, "orientation_median_deg": 0.0} for name in streams}
        (folder / "metrics.json").write_text(json.dumps({
            "method": method, "split": "test", "position_median_m": offset, "orientation_median_deg": 0.0,
            "sequences": rows, "dataset": {"root": str(root), "format": "7scenes", "scenes": None}}))
    report = build_report([tmp_path / "apr", tmp_path / "vipr_paper"], tmp_path / "report", name="industry1")
    assert set(report["methods"]["apr"]["runs"]) == runs
    assert set(report["methods"]["apr"]["camera_rows"]) == set(preset.rig.cameras)
    assert report["improvement_percent"] == pytest.approx(25.0)
    table = (tmp_path / "report" / "report.md").read_text()
    assert "| test-cross | 0.40 / 0.0 | 0.30 / 0.0 | +25.0 % |" in table and "| cam7 (all runs) |" in table
