"""Named dataset presets: a scene, a camera rig, image size and the runs (sequences) to record.

========== ==================================================================================
quickstart one warehouse hall 20 × 14 m, one 90° camera at 1.7 m, 160 × 120, 3.5 Hz; horizontal
           zig-zag and orthogonal-grid training runs with the camera scanning ±90°, a diagonal
           test run looking ahead under other light (paper §4.1 Scenario #1/#2 patterns); small
           enough that APR, RPR and PE train on a laptop CPU in minutes.
industry1  paper §4.1 Scenario #1: eight 60° cameras covering 360° at 1.7 m on an apparatus at a
           constant 0.3 m/s, horizontal and vertical zig-zag training, one test run per
           challenge (scale transition, cross, large scale, small scale, generalize open,
           generalize racks, motion artifacts on a forklift at 2.26 m, volatility).
industry2  paper §4.1 Scenario #2: three wide (110°) cameras at 1.7 m on an apparatus,
           horizontal zig-zag training, diagonal test, 0-0.3 m/s (SD 0.05) with stops.
industry3  paper §4.1 Scenario #3: a forklift at 2.26 m with four wide cameras covering 360°,
           0-1.5 m/s with stops and sharp turns, motion blur, in training and test.
sevenscenes a 7-Scenes-like office room (5.6 × 4.4 × 2.6 m, camera volume about 3 × 2 × 0.8 m), hand-held camera at 30 Hz with
           under 2 cm between frames, jitter in all six degrees of freedom, motion blur.
========== ==================================================================================

The paper's wide-angle cameras have 170° lenses; a pinhole camera cannot show that much, so the
wide presets use 110° (still with overlaps between cameras).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from vipr.synth.effects import Effects
from vipr.synth.layouts import SceneSpec
from vipr.synth.rig import Rig
from vipr.synth.trajectory import PATTERNS, Motion

__all__ = ["Run", "Preset", "PRESETS", "SPLITS"]

SPLITS = ("train", "test")


@dataclass(frozen=True)
class Run:
    """One recording: the rig follows one trajectory; every camera of the rig gives a sequence.

    Attributes:
        name: e.g. ``"train-zigzag"``, written to sequences.json.
        split: ``"train"`` or ``"test"``.
        trajectory: a pattern name (:data:`vipr.synth.trajectory.PATTERNS`).
        motion: speeds, frame rate and orientation variation.
        frames: frames per camera; None records the whole pattern once (patterns that have
            an end; forklift and hand-held routes need a number).
        effects: lighting, blur, noise and volatile objects of this run's sequences.
        area: the part of the scene's free region the run drives in, as fractions
            ``(x0, y0, x1, y1)`` of the region's width and depth (the whole region by default):
            industry1's test runs probe the region's parts (near the racks, the open side).
        height_m: the cameras' height on this run; None: the rig's (industry1's forklift run is
            at 2.26 m, its apparatus at 1.7 m).
    """

    name: str
    split: str
    trajectory: str
    motion: Motion
    frames: int | None = None
    effects: Effects = Effects()
    area: tuple[float, float, float, float] = (0.0, 0.0, 1.0, 1.0)
    height_m: float | None = None


@dataclass(frozen=True)
class Preset:
    """Everything :func:`vipr.synth.synth` needs to write a dataset.

    Attributes:
        name: the user-visible preset name.
        scene: the scene to build.
        rig: the cameras.
        runs: the recordings, training runs first by convention.
        width, height: image size in pixels (multiples of 8).
        antialias: quincunx anti-aliasing of colour (about twice the rendering time).
    """

    name: str
    scene: SceneSpec
    rig: Rig
    runs: tuple[Run, ...]
    width: int = 160
    height: int = 120
    antialias: bool = False

    def with_overrides(self, width: int | None = None, height: int | None = None,
                       frames: int | None = None) -> "Preset":
        """A copy with another image size and/or ``frames`` frames per sequence for every run."""
        runs = self.runs if frames is None else tuple(dataclasses.replace(run, frames=frames) for run in self.runs)
        return dataclasses.replace(
            self,
            width=self.width if width is None else width,
            height=self.height if height is None else height,
            runs=runs,
        )

    def problems(self) -> list[str]:
        """What is wrong with this preset, as messages naming the value and what is allowed."""
        found = []
        for name in ("width", "height"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 8 or value % 8:
                found.append(f"{name}={value!r} must be a positive multiple of 8 (e.g. 64, 160, 640)")
        if not self.runs:
            found.append("a preset needs at least one run")
        for run in self.runs:
            if run.split not in SPLITS:
                found.append(f"run {run.name!r}: split={run.split!r}, allowed: {', '.join(SPLITS)}")
            if run.trajectory not in PATTERNS:
                found.append(f"run {run.name!r}: trajectory={run.trajectory!r}, allowed: {', '.join(sorted(PATTERNS))}")
            if run.frames is None and run.trajectory in ("forklift", "handheld"):
                found.append(f"run {run.name!r}: a {run.trajectory} route has no end; set frames")
            if run.frames is not None and run.frames < 2:
                found.append(f"run {run.name!r}: frames={run.frames!r} must be at least 2")
            x0, y0, x1, y1 = run.area
            if not (0.0 <= x0 < x1 <= 1.0 and 0.0 <= y0 < y1 <= 1.0):
                found.append(f"run {run.name!r}: area={run.area!r} must be fractions x0 < x1, y0 < y1 in [0, 1]")
            if run.height_m is not None and not 0.2 <= run.height_m <= 5.0:
                found.append(f"run {run.name!r}: height_m={run.height_m!r} must be within 0.2-5 m")
        return found


# Paper §4.1, Scenario #1/#2: an apparatus moved at about 0.3 m/s, turning at most 10°/s, its
# orientation wobbling slowly.
_APPARATUS = Motion(
    frame_rate_hz=1.75,
    speed_m_s=0.3,
    lane_spacing_m=2.6,
    corner_radius_m=1.3,
    lateral_acceleration_m_s2=0.2,
    max_turn_rate_deg_s=10.0,
    acceleration_m_s2=0.2,
    yaw_wobble_deg=30.0,
    pitch_wobble_deg=4.0,
    roll_wobble_deg=2.0,
    height_wobble_m=0.02,
    wobble_period_s=60.0,
)

# The quickstart's mapping runs: one camera has to see every place from many directions, since a
# pose regressor interpolates between the views it was trained on and the diagonal test run looks
# along headings the lanes never face. So the camera scans (±90° of yaw, 20 s period) as the
# apparatus drives the lanes, at 3.5 Hz so that a scan turns it a few degrees per frame.
_MAPPING = dataclasses.replace(_APPARATUS, frame_rate_hz=3.5, yaw_wobble_deg=90.0, wobble_period_s=20.0)
_QUICKSTART_TEST = dataclasses.replace(_APPARATUS, frame_rate_hz=3.5)

# Scenario #2: 0-0.3 m/s, SD 0.05, stops at some lane ends; three cameras cover 360°, so the
# body turns only a little about its heading.
_APPARATUS_VARIED = dataclasses.replace(
    _APPARATUS,
    frame_rate_hz=2.0,
    speed_m_s=0.22,
    speed_variation_m_s=0.05,
    max_speed_m_s=0.3,
    stop_probability=0.3,
    stop_duration_s=2.0,
    lane_spacing_m=3.0,
    corner_radius_m=1.5,
    yaw_wobble_deg=10.0,
)

# Scenario #3: a forklift, 0-1.5 m/s (SD about 0.4), stops, sharp turns, some pitch and roll; at
# 8 Hz consecutive frames are at most 19 cm apart.
_FORKLIFT = Motion(
    frame_rate_hz=8.0,
    speed_m_s=1.1,
    speed_variation_m_s=0.3,
    max_speed_m_s=1.5,
    stop_probability=0.2,
    stop_duration_s=1.5,
    corner_radius_m=1.0,
    lateral_acceleration_m_s2=0.8,
    max_turn_rate_deg_s=60.0,
    acceleration_m_s2=0.8,
    yaw_wobble_deg=3.0,
    pitch_wobble_deg=1.5,
    roll_wobble_deg=1.0,
    height_wobble_m=0.01,
    wobble_period_s=20.0,
)

# 7-Scenes: a hand-held Kinect at 30 Hz, walking slowly and looking around; 1000 frames per
# training sequence as there.
_HANDHELD = Motion(
    frame_rate_hz=30.0,
    speed_m_s=0.25,
    speed_variation_m_s=0.04,
    max_speed_m_s=0.3,
    corner_radius_m=0.5,
    lateral_acceleration_m_s2=0.3,
    acceleration_m_s2=0.3,
    yaw_wobble_deg=45.0,
    pitch_wobble_deg=12.0,
    pitch_offset_deg=-12.0,
    roll_wobble_deg=6.0,
    wobble_period_s=24.0,
    jitter_position_m=0.003,
    jitter_rotation_deg=0.3,
    handheld_height=True,
)

_SENSOR = Effects(noise_sigma=1.0)
_TEST_LIGHT = Effects(gain=0.88, colour_temperature=0.35, gradient=0.25, gradient_angle_deg=20.0, noise_sigma=1.5)

# Scenario #1: the apparatus at a constant 0.3 m/s (no stops, no speed variation); eight cameras
# cover 360°, so the body hardly turns about its heading. At 2 Hz frames are 15 cm apart.
_APPARATUS_CONSTANT = dataclasses.replace(_APPARATUS, frame_rate_hz=2.0, yaw_wobble_deg=5.0, lane_spacing_m=2.6)
# Its "motion artifacts" run: a forklift at 2.26 m with faster rotations than the apparatus.
_FORKLIFT_ROTATIONS = dataclasses.replace(_FORKLIFT, frame_rate_hz=5.0, speed_m_s=0.6, speed_variation_m_s=0.15,
                                          max_speed_m_s=0.9, max_turn_rate_deg_s=90.0, yaw_wobble_deg=15.0,
                                          wobble_period_s=6.0)
_BLUR = dataclasses.replace(_SENSOR, exposure_s=0.03, blur_samples=4)
# Scenario #1's test runs (paper §4.1), one per challenge, each a run of its own so that the report
# has a row each. Areas are fractions of the free region: x0 is its side towards the rack block
# (structures within a few metres: small scale), x1 its side towards the open east area (far
# walls: large scale).
_INDUSTRY1_TESTS = (
    # From beside the racks across to the open side and back: the scale changes along the run.
    Run("test-scale-transition", "test", "diagonal", _APPARATUS_CONSTANT, frames=150, effects=_SENSOR,
        area=(0.0, 0.3, 1.0, 0.7)),
    Run("test-cross", "test", "cross", _APPARATUS_CONSTANT, frames=150, effects=_SENSOR),
    Run("test-large-scale", "test", "diagonal", _APPARATUS_CONSTANT, frames=150, effects=_SENSOR,
        area=(0.55, 0.0, 1.0, 1.0)),
    Run("test-small-scale", "test", "zigzag-vertical", _APPARATUS_CONSTANT, frames=150, effects=_SENSOR,
        area=(0.0, 0.0, 0.3, 1.0)),
    # Grid lines between the training zig-zags' lanes (half a spacing off the lanes along x): of
    # all test runs these keep farthest from the training paths.
    Run("test-generalize-open", "test", "grid", _APPARATUS_CONSTANT, frames=150, effects=_SENSOR,
        area=(0.5, 0.0, 1.0, 1.0)),
    Run("test-generalize-racks", "test", "grid", _APPARATUS_CONSTANT, frames=150, effects=_SENSOR,
        area=(0.0, 0.0, 0.5, 1.0)),
    Run("test-motion-artifacts", "test", "forklift", _FORKLIFT_ROTATIONS, frames=150, effects=_BLUR, height_m=2.26),
    Run("test-volatility", "test", "diagonal", _APPARATUS_CONSTANT, frames=150,
        effects=dataclasses.replace(_SENSOR, volatile=True)),
)

PRESETS: dict[str, Preset] = {
    "quickstart": Preset(
        name="quickstart",
        scene=SceneSpec(layout="warehouse", name="warehouse", width_m=20.0, depth_m=14.0, height_m=8.0,
                        volatile_objects=4),
        rig=Rig(height_m=1.7, yaw_offsets_deg=(0.0,), horizontal_fov_deg=90.0, mount_radius_m=0.0),
        runs=(
            Run("train-zigzag", "train", "zigzag-horizontal", _MAPPING, effects=_SENSOR),
            # Grid lines between the zig-zag's lanes, 1.5 lane spacings apart.
            Run("train-grid", "train", "grid", dataclasses.replace(_MAPPING, lane_spacing_m=3.9), effects=_SENSOR),
            Run("test-diagonal", "test", "diagonal", _QUICKSTART_TEST, frames=400, effects=_TEST_LIGHT),
        ),
        width=160,
        height=120,
    ),
    "industry1": Preset(
        name="industry1",
        scene=SceneSpec(layout="warehouse", name="industry1", width_m=32.0, depth_m=22.0, height_m=9.0,
                        volatile_objects=10),
        # Eight 60° cameras every 45°: 360° with 15° of overlap between neighbours.
        rig=Rig(height_m=1.7, yaw_offsets_deg=tuple(float(45 * index) for index in range(8)), horizontal_fov_deg=60.0,
                mount_radius_m=0.15),
        runs=(
            Run("train-zigzag-horizontal", "train", "zigzag-horizontal", _APPARATUS_CONSTANT, effects=_SENSOR),
            Run("train-zigzag-vertical", "train", "zigzag-vertical", _APPARATUS_CONSTANT, effects=_SENSOR),
            *_INDUSTRY1_TESTS,
        ),
        width=128,
        height=96,
    ),
    "industry2": Preset(
        name="industry2",
        scene=SceneSpec(layout="warehouse", name="industry2", width_m=30.0, depth_m=20.0, height_m=9.0,
                        volatile_objects=8),
        rig=Rig(height_m=1.7, yaw_offsets_deg=(0.0, 120.0, -120.0), horizontal_fov_deg=110.0, mount_radius_m=0.1),
        runs=(
            Run("train-zigzag", "train", "zigzag-horizontal", _APPARATUS_VARIED, effects=_SENSOR),
            Run("test-diagonal", "test", "diagonal", _APPARATUS_VARIED, frames=300,
                effects=dataclasses.replace(_TEST_LIGHT, volatile=True)),
        ),
        width=160,
        height=96,
    ),
    "industry3": Preset(
        name="industry3",
        scene=SceneSpec(layout="warehouse", name="industry3", width_m=30.0, depth_m=20.0, height_m=9.0,
                        volatile_objects=8),
        rig=Rig(height_m=2.26, yaw_offsets_deg=(0.0, 90.0, 180.0, -90.0), horizontal_fov_deg=110.0,
                mount_radius_m=0.3),
        runs=(
            # Two training drives from different corners cover (nearly) every aisle of the lattice.
            Run("train-forklift-1", "train", "forklift", _FORKLIFT, frames=400,
                effects=Effects(exposure_s=0.03, blur_samples=4, noise_sigma=1.0)),
            Run("train-forklift-2", "train", "forklift", _FORKLIFT, frames=400,
                effects=Effects(exposure_s=0.03, blur_samples=4, noise_sigma=1.0)),
            Run("test-forklift", "test", "forklift", _FORKLIFT, frames=250,
                effects=dataclasses.replace(_TEST_LIGHT, exposure_s=0.03, blur_samples=4, volatile=True)),
        ),
        width=160,
        height=96,
    ),
    "sevenscenes": Preset(
        name="sevenscenes",
        scene=SceneSpec(layout="room", name="office", width_m=5.6, depth_m=4.4, height_m=2.6, skylights=False,
                        volatile_objects=2, max_depth_m=10.0),
        # fx = 525 px at 640 px width: the 7-Scenes Kinect's 62.7° horizontal FoV.
        rig=Rig(height_m=1.4, yaw_offsets_deg=(0.0,), horizontal_fov_deg=62.7, mount_radius_m=0.0),
        runs=(
            Run("train-handheld-1", "train", "handheld", _HANDHELD, frames=1000,
                effects=Effects(exposure_s=0.02, noise_sigma=1.5)),
            Run("train-handheld-2", "train", "handheld", _HANDHELD, frames=1000,
                effects=Effects(exposure_s=0.02, noise_sigma=1.5, gain=1.05)),
            Run("test-handheld-1", "test", "handheld", _HANDHELD, frames=500,
                effects=Effects(exposure_s=0.02, noise_sigma=1.5, gain=0.95)),
            Run("test-handheld-2", "test", "handheld", _HANDHELD, frames=500,
                effects=Effects(exposure_s=0.02, noise_sigma=1.5, colour_temperature=-0.2)),
        ),
        width=160,
        height=120,
    ),
}
