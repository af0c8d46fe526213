"""Generating a dataset from a preset: scene, trajectories, rendering, effects, files.

Sequence numbering: runs in preset order, and within a run the rig's cameras in order, get
``seq-01``, ``seq-02``, …; ``sequences.json`` says which run, camera, trajectory and split
each one is. Training sequences are rendered with the static scene, test sequences whose
effects ask for it with the volatile objects as well (paper §4.1 "volatility").

Frames are rendered in batches of about 8 images, by up to two worker processes (one torch
thread each) that write straight into the temporary output folder.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import zlib
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import torch
from tqdm.auto import tqdm

import vipr
from vipr.core.errors import ViprError
from vipr.synth.effects import add_noise, apply_lighting, motion_blur, to_uint8
from vipr.synth.layouts import build_scene
from vipr.synth.presets import Preset, Run
from vipr.synth.render import render_frames
from vipr.synth.scene import Region
from vipr.synth.trajectory import Trajectory, make_trajectory
from vipr.synth.writer import (
    MARKER,
    atomic_folder,
    sequence_folder,
    write_color,
    write_depth,
    write_json,
    write_pose,
    write_split,
)

__all__ = ["GENERATOR_VERSION", "PlannedRun", "plan_runs", "generate"]

# Bump whenever the same preset and seed would give different bytes.
GENERATOR_VERSION = "1"

# Images rendered at once: bounds memory (rays × boxes temporaries) and amortises the per-group
# Python overhead of the ray caster.
IMAGES_PER_BATCH = 8


@dataclass(frozen=True)
class PlannedRun:
    """A run with its trajectory, its frame count and the numbers of its sequences (one per camera)."""

    run: Run
    trajectory: Trajectory
    frames: int
    sequence_numbers: tuple[int, ...]


def plan_runs(preset: Preset, region: Region, seed: int) -> list[PlannedRun]:
    """Trajectories and sequence numbers of every run of ``preset`` (no rendering)."""
    planned = []
    number = 1
    cameras = len(preset.rig.yaw_offsets_deg)
    for run in preset.runs:
        min_duration = 0.0 if run.frames is None else (run.frames - 1) / run.motion.frame_rate_hz
        trajectory = make_trajectory(run.trajectory, run_region(region, run.area), run.motion, run_height(preset, run),
                                     seed=f"{seed}/{run.name}", min_duration_s=min_duration)
        frames = run.frames if run.frames is not None else trajectory.frames_to_end()
        planned.append(PlannedRun(run, trajectory, frames, tuple(range(number, number + cameras))))
        number += cameras
    return planned


def run_region(region: Region, area: tuple[float, float, float, float]) -> Region:
    """The part ``area`` (fractions ``x0, y0, x1, y1`` of width and depth) of the free ``region``."""
    if tuple(area) == (0.0, 0.0, 1.0, 1.0):
        return region  # exactly the same floats: the other presets' bytes do not change
    x0, y0, x1, y1 = area
    return Region(region.x0 + x0 * region.width, region.y0 + y0 * region.depth, region.x0 + x1 * region.width,
                  region.y0 + y1 * region.depth, region.z0, region.z1)


def run_height(preset: Preset, run: Run) -> float:
    """The cameras' height on ``run``: its own, else the rig's."""
    return preset.rig.height_m if run.height_m is None else run.height_m


def _noise_generator(seed: int, sequence: int, frame: int) -> torch.Generator:
    generator = torch.Generator()
    generator.manual_seed(zlib.crc32(f"vipr-synth/noise/{seed}/{sequence}/{frame}".encode()))
    return generator


@contextmanager
def _one_thread() -> Iterator[None]:
    """Run torch on one intra-op thread, then restore the previous count.

    The renderer issues many small tensor operations; with two intra-op threads on a shared
    2-core machine each one waits for a busy core, and rendering slows down by more than 10×.
    Parallelism comes from worker processes instead.
    """
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


class _Renderer:
    """Renders and writes frames of the planned runs; one per process (the parent or a worker).

    Everything it computes is a function of the preset, the seed and the frame's batch, so the
    files do not depend on which process writes them.
    """

    def __init__(self, preset: Preset, seed: int, scene_folder: Path) -> None:
        self.preset = preset
        self.seed = seed
        self.scene = build_scene(preset.scene, seed)
        self.static_scene = self.scene.static()
        self.intrinsics = preset.rig.intrinsics(preset.width, preset.height)
        self.K = self.intrinsics.matrix()
        self.planned = plan_runs(preset, self.scene.region, seed)
        self.scene_folder = scene_folder
        self.steps_per_batch = max(1, IMAGES_PER_BATCH // len(preset.rig.yaw_offsets_deg))

    def tasks(self, batches_per_task: int) -> list[tuple[int, int, int]]:
        """``(run index, first frame, end frame)`` work items of whole batches each."""
        size = self.steps_per_batch * batches_per_task
        return [
            (index, start, min(start + size, plan.frames))
            for index, plan in enumerate(self.planned)
            for start in range(0, plan.frames, size)
        ]

    def render(self, run_index: int, first: int, end: int) -> int:
        """Render and write frames ``first … end-1`` of every camera of a run; returns the image count."""
        plan = self.planned[run_index]
        rig, effects = self.preset.rig, plan.run.effects
        world = self.scene if effects.volatile else self.static_scene
        folders = [sequence_folder(self.scene_folder, number) for number in plan.sequence_numbers]
        times = plan.trajectory.frame_times(plan.frames)
        cameras = len(rig.yaw_offsets_deg)
        for start in range(first, end, self.steps_per_batch):
            batch_times = times[start : min(start + self.steps_per_batch, end)]
            steps = batch_times.shape[0]
            poses = rig.camera_poses(plan.trajectory.rig_poses(batch_times)).reshape(-1, 4, 4)  # camera-major
            frame = render_frames(world, self.intrinsics, poses, antialias=self.preset.antialias)
            colour = frame.colour
            if effects.exposure_s > 0:
                # Poses at instants spread over the exposure, (S, C·steps, 4, 4) in the frames' order.
                offsets = torch.linspace(-effects.exposure_s / 2, effects.exposure_s / 2, effects.blur_samples,
                                         dtype=torch.float64)
                instants = (offsets[:, None] + batch_times[None]).reshape(-1)
                instant_poses = rig.camera_poses(plan.trajectory.rig_poses(instants))  # (C, S·steps, 4, 4)
                instant_poses = instant_poses.reshape(cameras, effects.blur_samples, steps, 4, 4)
                instant_poses = instant_poses.permute(1, 0, 2, 3, 4).reshape(effects.blur_samples, -1, 4, 4)
                colour = motion_blur(colour, frame.depth, self.K, poses, instant_poses, far_m=world.max_depth_m)
            colour = apply_lighting(colour, effects)
            for camera_index, folder in enumerate(folders):
                for step in range(steps):
                    image = camera_index * steps + step
                    index = start + step
                    noise = _noise_generator(self.seed, plan.sequence_numbers[camera_index], index)
                    write_color(folder, index, to_uint8(add_noise(colour[image], effects.noise_sigma, noise)))
                    write_depth(folder, index, frame.depth[image])
                    write_pose(folder, index, poses[image])
        return (end - first) * cameras


_WORKER: _Renderer | None = None


def _start_worker(preset: Preset, seed: int, scene_folder: str) -> None:
    global _WORKER
    torch.set_num_threads(1)
    _WORKER = _Renderer(preset, seed, Path(scene_folder))


def _work(run_index: int, first: int, end: int) -> int:
    assert _WORKER is not None, "worker not initialised"
    return _WORKER.render(run_index, first, end)


def _sequences_json(renderer: _Renderer) -> dict:
    rig = renderer.preset.rig
    sequences = {}
    for plan in renderer.planned:
        for camera_index, number in enumerate(plan.sequence_numbers):
            sequences[f"seq-{number:02d}"] = {
                "camera": rig.cameras[camera_index],
                "camera_yaw_offset_deg": rig.yaw_offsets_deg[camera_index],
                "run": plan.run.name,
                "trajectory": plan.run.trajectory,
                "split": plan.run.split,
                "frames": plan.frames,
                "frame_rate_hz": plan.run.motion.frame_rate_hz,
                "path_length_m": round(plan.trajectory.length_m, 3),
                "rig_height_m": run_height(renderer.preset, plan.run),
                "effects": plan.run.effects.to_json(),
            }
    return sequences


#: Frames (every camera's) from which ``workers=None`` starts a pool: each worker process imports
#: torch and builds the scene before its first frame, which costs more than a few dozen frames
#: take to render in this process.
POOL_MIN_FRAMES = 200


def generate(preset: Preset, out: str | Path, *, seed: int = 0, overwrite: bool = False,
             progress: bool = True, workers: int | None = None) -> Path:
    """Write the dataset ``preset`` describes to ``out`` (see :func:`vipr.synth.synth`).

    Args:
        workers: rendering processes; None uses up to 2 (one per CPU core) for at least
            :data:`POOL_MIN_FRAMES` frames, else 1; 1 renders in this process. The
            files are the same whatever the number.

    Returns:
        The absolute path of ``out``.
    """
    problems = preset.problems()
    if problems:
        raise ViprError(f"preset {preset.name!r}: " + "; ".join(problems))
    out = Path(out).absolute()
    with atomic_folder(out, overwrite) as root:
        scene_folder = root / preset.scene.name
        scene_folder.mkdir()
        renderer = _Renderer(preset, seed, scene_folder)
        total = sum(plan.frames for plan in renderer.planned) * len(preset.rig.yaw_offsets_deg)
        tasks = renderer.tasks(batches_per_task=4)
        if workers is None:
            workers = min(2, os.cpu_count() or 1) if total >= POOL_MIN_FRAMES else 1
        with tqdm(total=total, disable=not progress, desc=f"vipr synth {preset.name}", unit="frame") as bar:
            if workers <= 1 or len(tasks) == 1:
                with _one_thread():
                    for task in tasks:
                        bar.update(renderer.render(*task))
            else:
                pool = ProcessPoolExecutor(
                    max_workers=workers,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_start_worker,
                    initargs=(preset, seed, str(scene_folder)),
                )
                try:
                    for done in as_completed([pool.submit(_work, *task) for task in tasks]):
                        bar.update(done.result())
                finally:
                    # On failure or Ctrl-C, stop the workers before the temporary folder goes.
                    pool.shutdown(wait=True, cancel_futures=True)
        sequences = _sequences_json(renderer)
        for split, file_name in (("train", "TrainSplit.txt"), ("test", "TestSplit.txt")):
            numbers = [n for plan in renderer.planned if plan.run.split == split for n in plan.sequence_numbers]
            write_split(scene_folder, file_name, numbers)
        write_json(scene_folder / "intrinsics.json", renderer.intrinsics.to_json())
        write_json(scene_folder / "sequences.json", sequences)
        write_json(root / MARKER, {
            "generator": "vipr.synth",
            "generator_version": GENERATOR_VERSION,
            "vipr_version": vipr.__version__,
            "preset": preset.name,
            "seed": seed,
            "width": preset.width,
            "height": preset.height,
            "scene": preset.scene.name,
            "sequences": len(sequences),
            "frames": total,
            "preset_config": dataclasses.asdict(preset),
        })
    return out
