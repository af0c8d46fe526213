"""The synthetic warehouse generator: vipr's built-in data (``vipr synth``).

No public dataset can be downloaded everywhere vipr runs, so the quickstart, the tests and the
benchmarks run on data this package renders: warehouse halls after the paper's Industry dataset
(§4.1: high racks with goods, pillars, open areas, plain white and black walls, volatile objects,
light changes, motion blur) and a 7-Scenes-like room, written in the 7-Scenes layout
(docs/design.md §3) with exact depth and camera-to-world poses.

Modules, one concept each: ``patterns`` (noise, stripes, digits), ``materials`` (textures and
lighting), ``scene`` (boxes container and builder), ``layouts`` (the warehouse and the room),
``raycast`` (slab-test ray caster), ``render`` (frames), ``rig`` (cameras), ``trajectory``
(motion), ``effects`` (lighting change, blur, noise), ``presets``, ``writer`` (files, atomic
output), ``generation`` (putting it together).

Example::

    from vipr.synth import synth
    synth(preset="quickstart", out="data/quickstart")
"""

from __future__ import annotations

from pathlib import Path

from vipr.core.errors import ViprError
from vipr.synth.effects import Effects
from vipr.synth.generation import GENERATOR_VERSION, generate, plan_runs
from vipr.synth.layouts import SceneSpec, build_scene
from vipr.synth.presets import PRESETS, Preset, Run
from vipr.synth.render import Frame, render_frame, render_frames
from vipr.synth.rig import Rig
from vipr.synth.scene import Region, Scene
from vipr.synth.trajectory import Motion, Trajectory, make_trajectory

__all__ = [
    "synth",
    "PRESETS",
    "GENERATOR_VERSION",
    "Preset",
    "Run",
    "Rig",
    "Motion",
    "Effects",
    "SceneSpec",
    "Scene",
    "Region",
    "Frame",
    "Trajectory",
    "build_scene",
    "render_frame",
    "render_frames",
    "make_trajectory",
    "plan_runs",
    "generate",
]


def synth(
    *,
    preset: str = "quickstart",
    out: str,
    seed: int = 0,
    width: int | None = None,
    height: int | None = None,
    frames: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    workers: int | None = None,
) -> Path:
    """Render a synthetic dataset in the 7-Scenes layout.

    Writes ``OUT/<scene>/seq-XX/frame-XXXXXX.{color.png,depth.png,pose.txt}`` (RGB, uint16
    millimetre z-depth with 0 = invalid, 4×4 camera-to-world), ``TrainSplit.txt`` and
    ``TestSplit.txt``, ``intrinsics.json``, ``sequences.json`` (camera, run, trajectory, split,
    effects and frame rate of every sequence) and ``OUT/synth.json`` (preset, seed, size and
    generator version). Output is generated into a temporary sibling folder and moved into place
    at the end, so a failed run leaves nothing behind.

    Args:
        preset: one of ``quickstart``, ``industry1``, ``industry2``, ``industry3``, ``sevenscenes``
            (see :mod:`vipr.synth.presets`).
        out: output folder; must not exist or be empty unless ``overwrite``.
        seed: scene, trajectories and noise are a deterministic function of it (the same seed
            gives byte-identical files).
        width: image width in pixels, a multiple of 8 (default: the preset's).
        height: image height in pixels, a multiple of 8 (default: the preset's).
        frames: frames per sequence for every run (default: the preset's; the whole pattern for
            zig-zag, grid, diagonal and cross runs). The frame rate stays the preset's, so fewer
            frames cover less of the path.
        overwrite: replace an existing non-empty ``out``.
        progress: show a progress bar.
        workers: rendering processes (default: one per CPU core, at most 2, for a dataset big
            enough to repay their start-up, else 1; 1 renders in the calling process). The
            files do not depend on it.

    Returns:
        The absolute path of ``out``.

    Raises:
        ViprError: unknown preset, a size that is not a multiple of 8, ``out`` not empty.
    """
    if preset not in PRESETS:
        raise ViprError(f"unknown preset {preset!r}; choose one of: {', '.join(PRESETS)}")
    for name, value in (("width", width), ("height", height)):
        if value is not None and (not isinstance(value, int) or value < 8 or value % 8):
            raise ViprError(f"{name}={value!r} must be a positive multiple of 8 (e.g. 64, 160, 640)")
    if frames is not None and (not isinstance(frames, int) or frames < 2):
        raise ViprError(f"frames={frames!r} must be an integer of at least 2")
    chosen = PRESETS[preset].with_overrides(width=width, height=height, frames=frames)
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ViprError(f"workers={workers!r} must be a positive integer")
    return generate(chosen, out, seed=seed, overwrite=overwrite, progress=progress, workers=workers)
