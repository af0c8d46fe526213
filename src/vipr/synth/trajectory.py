"""Rig trajectories after the paper's Industry scenarios (§4.1) and 7-Scenes-like hand-held motion.

A trajectory is built in three steps:

1. a waypoint pattern in the scene's free region (zig-zag lanes, an orthogonal grid, diagonal
   legs, a cross, a forklift's Manhattan route, a hand-held wander);
2. a smooth path through it: corners rounded (points inserted ``corner_radius_m`` before and after
   each corner, then Chaikin corner cutting, which keeps the path inside the convex hull of the
   waypoints, hence inside the region), resampled every 2 cm;
3. a speed profile along the path (cruise speed with a smooth variation, slow-downs so that
   the lateral acceleration in curves stays bounded, stops with a dwell time, limited
   acceleration), integrated into arc length as a function of time.

Orientation follows the path's heading, plus slow yaw/pitch/roll wobbles (so that an absolute
pose regressor has to learn rotation too, paper §3.1) and, for hand-held motion, a small
high-frequency jitter in all six degrees of freedom. The result is a continuous function of
time (:meth:`Trajectory.rig_poses`), so that motion blur can sample poses inside the exposure.

World frame z up; the rig (body) frame is x forward, y left, z up; yaw is about world z from
world x, positive pitch raises the nose, positive roll lowers the left side.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass

import torch

from vipr.synth.scene import Region

__all__ = ["Motion", "Trajectory", "PATTERNS", "make_trajectory", "rotation_zyx"]

STEP_M = 0.02  # arc-length resolution of the path


@dataclass(frozen=True)
class Motion:
    """How a rig moves (per run).

    Attributes:
        frame_rate_hz: camera frame rate; with the speed it sets the spacing of frames.
        speed_m_s: cruise speed.
        speed_variation_m_s: standard deviation of a smooth variation of the cruise speed along
            the path (wavelengths of 4-20 m).
        max_speed_m_s: upper bound of the speed (defaults to ``speed_m_s + 2·variation``).
        stop_probability: chance that the rig stops at a waypoint (corner), for
            ``stop_duration_s`` seconds.
        stop_duration_s: dwell time of a stop.
        corner_radius_m: how far before and after a corner the path starts to turn.
        lateral_acceleration_m_s2: bound on ``v²·curvature`` in curves.
        max_turn_rate_deg_s: bound on the heading's rate of change ``v·curvature`` (slow
            turns keep the rotation between frames, hence the optical flow, moderate).
        acceleration_m_s2: bound on speed changes.
        lane_spacing_m: distance between zig-zag lanes and grid lines.
        yaw_wobble_deg, pitch_wobble_deg, roll_wobble_deg: amplitudes of slow orientation
            variations about the heading.
        pitch_offset_deg: constant pitch (negative looks down).
        height_wobble_m: amplitude of a slow height variation.
        wobble_period_s: period of the slowest wobble component.
        jitter_position_m, jitter_rotation_deg: amplitudes of a 1-3 Hz jitter (hand-held).
        handheld_height: hand-held motion moves within the region's z range instead of the
            rig's fixed height.
    """

    frame_rate_hz: float
    speed_m_s: float
    speed_variation_m_s: float = 0.0
    max_speed_m_s: float | None = None
    stop_probability: float = 0.0
    stop_duration_s: float = 1.5
    corner_radius_m: float = 1.0
    lateral_acceleration_m_s2: float = 0.3
    max_turn_rate_deg_s: float = 30.0
    acceleration_m_s2: float = 0.3
    lane_spacing_m: float = 2.5
    yaw_wobble_deg: float = 0.0
    pitch_wobble_deg: float = 0.0
    roll_wobble_deg: float = 0.0
    pitch_offset_deg: float = 0.0
    height_wobble_m: float = 0.0
    wobble_period_s: float = 30.0
    jitter_position_m: float = 0.0
    jitter_rotation_deg: float = 0.0
    handheld_height: bool = False

    @property
    def top_speed(self) -> float:
        if self.max_speed_m_s is not None:
            return self.max_speed_m_s
        return self.speed_m_s + 2.0 * self.speed_variation_m_s


# ---------------------------------------------------------------------------------------------
# Waypoint patterns. Each takes the region (already shrunk by a safety margin), the motion, a
# random generator and a repeat count, and returns waypoints [(x, y), ...].


def _lanes(low: float, high: float, spacing: float, offset: float = 0.0) -> list[float]:
    """Lane positions from ``low + offset`` to ``high - offset``, about ``spacing`` apart."""
    start, end = low + offset, high - offset
    count = max(1, round((end - start) / spacing))
    return [start + (end - start) * i / count for i in range(count + 1)]


def _zigzag(region: Region, spacing: float, along_x: bool, offset: float = 0.0) -> list[tuple[float, float]]:
    points = []
    if along_x:
        for i, y in enumerate(_lanes(region.y0, region.y1, spacing, offset)):
            xs = (region.x0, region.x1) if i % 2 == 0 else (region.x1, region.x0)
            points += [(xs[0], y), (xs[1], y)]
    else:
        for i, x in enumerate(_lanes(region.x0, region.x1, spacing, offset)):
            ys = (region.y0, region.y1) if i % 2 == 0 else (region.y1, region.y0)
            points += [(x, ys[0]), (x, ys[1])]
    return points


def _ping_pong(pattern: list[tuple[float, float]], repeats: int, region: Region,
               turn_m: float) -> list[tuple[float, float]]:
    """The pattern, then back along it reversed, and so on, ``repeats`` passes in all.

    Before going back, the route steps ``turn_m`` sideways (towards the region's centre), so
    that it turns around in two corners instead of reversing on the spot (a cusp, where the
    heading would flip by 180° at once).
    """
    points = list(pattern)
    centre = ((region.x0 + region.x1) / 2, (region.y0 + region.y1) / 2)
    for index in range(1, repeats):
        (bx, by), (ex, ey) = points[-2], points[-1]
        length = math.hypot(ex - bx, ey - by)
        nx, ny = -(ey - by) / length, (ex - bx) / length
        if nx * (centre[0] - ex) + ny * (centre[1] - ey) < 0:
            nx, ny = -nx, -ny
        points.append((ex + turn_m * nx, ey + turn_m * ny))
        points += list(reversed(pattern))[1:] if index % 2 else pattern[1:]
    return points


def _zigzag_horizontal(region, motion, rng, repeats):
    """Paper §4.1, Scenarios #1/#2 training: lanes along x, stepping in y."""
    return _ping_pong(_zigzag(region, motion.lane_spacing_m, along_x=True), repeats, region, motion.corner_radius_m)


def _zigzag_vertical(region, motion, rng, repeats):
    """Paper §4.1, Scenario #1 training: lanes along y, stepping in x."""
    return _ping_pong(_zigzag(region, motion.lane_spacing_m, along_x=False), repeats, region, motion.corner_radius_m)


def _grid(region, motion, rng, repeats):
    """An orthogonal grid: lanes along x, then lanes along y, both half a spacing off the zig-zag's."""
    spacing = motion.lane_spacing_m
    horizontal = _zigzag(region, spacing, along_x=True, offset=spacing / 2)
    vertical = _zigzag(region, spacing, along_x=False, offset=spacing / 2)
    # Of the four mirror images of the vertical lanes, start with the one whose first point is
    # nearest to where the horizontal lanes end, so that the route does not double back.
    mirrored = [
        [(region.x0 + region.x1 - x if flip_x else x, region.y0 + region.y1 - y if flip_y else y) for x, y in vertical]
        for flip_x in (False, True)
        for flip_y in (False, True)
    ]
    vertical = min(mirrored, key=lambda lanes: math.dist(lanes[0], horizontal[-1]))
    return _ping_pong(horizontal + vertical, repeats, region, motion.corner_radius_m)


def _diagonal(region, motion, rng, repeats):
    """Paper §4.1, Scenario #2 test: diagonal legs across the region and back across the first ones.

    Out: legs from one long side to the other, left to right; along the end edge; back: the
    mirrored legs right to left, which cross the first ones (a lattice of diagonals).
    """
    legs = max(2, round(region.width / region.depth))
    other = {region.y0: region.y1, region.y1: region.y0}
    out = [(region.x0 + region.width * i / legs, region.y0 if i % 2 == 0 else region.y1) for i in range(legs + 1)]
    start = other[out[-1][1]]
    back = [(region.x1 - region.width * i / legs, start if i % 2 == 0 else other[start]) for i in range(legs + 1)]
    return _ping_pong(out + back, repeats, region, motion.corner_radius_m)


def _cross(region, motion, rng, repeats):
    """Paper §4.1, Scenario #1 "cross" test: both diagonals of the region, joined along one side."""
    points = [(region.x0, region.y0), (region.x1, region.y1), (region.x0, region.y1), (region.x1, region.y0)]
    return _ping_pong(points, repeats, region, motion.corner_radius_m)


def _forklift(region, motion, rng, repeats):
    """Paper §4.1, Scenario #3: a forklift driving the aisles, straight legs with sharp turns.

    The aisles are the lines of a 3 × 3 lattice over the region; the forklift walks from node
    to node, never straight back, preferring the aisles it has driven least, so that training
    and test routes drive the same aisles and each covers most of them.
    """
    xs = [region.x0, (region.x0 + region.x1) / 2, region.x1]
    ys = [region.y0, (region.y0 + region.y1) / 2, region.y1]
    node = rng.choice([(0, 0), (2, 2), (0, 2), (2, 0)])
    previous = None
    driven: dict[tuple, int] = {}
    points = [(xs[node[0]], ys[node[1]])]
    for _ in range(14 * repeats):
        neighbours = [
            (node[0] + dx, node[1] + dy)
            for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= node[0] + dx <= 2 and 0 <= node[1] + dy <= 2 and (node[0] + dx, node[1] + dy) != previous
        ]
        least = min(driven.get(frozenset((node, n)), 0) for n in neighbours)
        following = rng.choice([n for n in neighbours if driven.get(frozenset((node, n)), 0) == least])
        edge = frozenset((node, following))
        driven[edge] = driven.get(edge, 0) + 1
        previous, node = node, following
        points.append((xs[node[0]], ys[node[1]]))
    return points


def _handheld(region, motion, rng, repeats):
    """7-Scenes-like: a person wandering through the middle of a room.

    The region is split into 3 × 2 cells, visited in a random order with a random point in
    each, so that every sequence, training or test, crosses the whole camera volume.
    """
    cells = [(i, j) for i in range(3) for j in range(2)]
    points = []
    for _ in range(repeats):
        order = cells[:]
        rng.shuffle(order)
        if points and order[0] == last:
            order.append(order.pop(0))
        for i, j in order:
            points.append((region.x0 + region.width * (i + rng.uniform(0.1, 0.9)) / 3,
                           region.y0 + region.depth * (j + rng.uniform(0.1, 0.9)) / 2))
        last = order[-1]
    return points


PATTERNS: dict[str, Callable] = {
    "zigzag-horizontal": _zigzag_horizontal,
    "zigzag-vertical": _zigzag_vertical,
    "grid": _grid,
    "diagonal": _diagonal,
    "cross": _cross,
    "forklift": _forklift,
    "handheld": _handheld,
}


# ---------------------------------------------------------------------------------------------
# Path smoothing and speed profile.


def _round_corners(points: list[tuple[float, float]], radius: float, iterations: int = 5) -> torch.Tensor:
    """A smooth polyline ``(M, 2)`` float64 through the waypoints, corners cut within ``radius``."""
    cleaned = [points[0]]
    for point in points[1:]:
        if math.dist(point, cleaned[-1]) > 1e-6:
            cleaned.append(point)
    if len(cleaned) < 2:
        raise ValueError("a path needs at least two distinct waypoints")
    control = [cleaned[0]]
    for before, corner, after in zip(cleaned, cleaned[1:], cleaned[2:]):
        into, out = math.dist(before, corner), math.dist(corner, after)
        cut = min(radius, into / 2, out / 2)
        control.append(tuple(c + (b - c) * cut / into for b, c in zip(before, corner)))
        control.append(corner)
        control.append(tuple(c + (a - c) * cut / out for a, c in zip(after, corner)))
    control.append(cleaned[-1])
    path = torch.tensor(control, dtype=torch.float64)
    for _ in range(iterations):
        # Chaikin: replace every segment by its 1/4 and 3/4 points; the ends stay fixed.
        quarter = 0.75 * path[:-1] + 0.25 * path[1:]
        three_quarters = 0.25 * path[:-1] + 0.75 * path[1:]
        middle = torch.stack((quarter, three_quarters), dim=1).reshape(-1, 2)
        path = torch.cat((path[:1], middle, path[-1:]))
    return path


def _interp(x: torch.Tensor, xp: torch.Tensor, fp: torch.Tensor) -> torch.Tensor:
    """Piecewise-linear interpolation of ``fp (M, ...)`` at ``x (N,)`` on increasing ``xp (M,)``, clamped."""
    x = x.clamp(xp[0], xp[-1])
    upper = torch.searchsorted(xp, x, right=True).clamp(1, xp.shape[0] - 1)
    lower = upper - 1
    span = (xp[upper] - xp[lower]).clamp_min(1e-12)
    weight = ((x - xp[lower]) / span).clamp(0.0, 1.0)
    weight = weight.reshape(-1, *([1] * (fp.dim() - 1)))
    return fp[lower] * (1.0 - weight) + fp[upper] * weight


def _resample(path: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Points every ``STEP_M`` along the polyline: arc lengths ``(M,)`` and points ``(M, 2)``."""
    lengths = torch.cat((path.new_zeros(1), (path[1:] - path[:-1]).norm(dim=-1).cumsum(0)))
    keep = torch.cat((torch.tensor([True]), lengths[1:] > lengths[:-1]))
    lengths, path = lengths[keep], path[keep]
    s = torch.arange(0.0, float(lengths[-1]), STEP_M, dtype=torch.float64)
    s = torch.cat((s, lengths[-1:]))
    return s, _interp(s, lengths, path)


def _heading(points: torch.Tensor) -> torch.Tensor:
    """Unwrapped heading ``atan2(dy, dx)`` along a dense polyline, ``(M,)`` radians."""
    delta = torch.empty_like(points)
    delta[1:-1] = points[2:] - points[:-2]
    delta[0] = points[1] - points[0]
    delta[-1] = points[-1] - points[-2]
    angle = torch.atan2(delta[:, 1], delta[:, 0])
    step = torch.remainder(angle[1:] - angle[:-1] + math.pi, 2 * math.pi) - math.pi
    return torch.cat((angle[:1], angle[0] + step.cumsum(0)))


def _smooth_noise(rng: random.Random, x: torch.Tensor, wavelengths: tuple[float, ...]) -> torch.Tensor:
    """A sum of sinusoids of ``x`` with random phases, unit standard deviation."""
    total = torch.zeros_like(x)
    for wavelength in wavelengths:
        total = total + torch.sin(2 * math.pi * x / wavelength + rng.uniform(0, 2 * math.pi))
    return total * math.sqrt(2.0 / len(wavelengths))


def _speed_profile(s: torch.Tensor, heading: torch.Tensor, stops: torch.Tensor, motion: Motion,
                   rng: random.Random) -> torch.Tensor:
    """Speed ``(M,)`` along the path: cruise with variation, curve limits (lateral acceleration and
    turn rate), stops, acceleration limits."""
    cruise = motion.speed_m_s + motion.speed_variation_m_s * _smooth_noise(rng, s, (4.0, 9.0, 20.0))
    cruise = cruise.clamp(0.1 * motion.speed_m_s, motion.top_speed)
    # Curvature dθ/ds: averaged over 10 cm so that the 2 cm discretisation does not spike it,
    # then the largest within ±10 cm, so that no frame interval straddles an unseen peak.
    curvature = torch.zeros_like(s)
    curvature[1:] = (heading[1:] - heading[:-1]).abs() / STEP_M
    curvature = torch.nn.functional.avg_pool1d(curvature[None, None], 5, 1, 2, count_include_pad=False)
    curvature = torch.nn.functional.max_pool1d(curvature, 11, 1, 5)[0, 0]
    curvature = curvature.clamp_min(1e-6)
    limit = torch.minimum(torch.sqrt(motion.lateral_acceleration_m_s2 / curvature),
                          math.radians(motion.max_turn_rate_deg_s) / curvature)
    speed = torch.minimum(cruise, limit)
    speed[stops] = 0.0
    # Acceleration limits forwards and backwards: v² changes by at most 2·a·ds per step.
    values = speed.tolist()
    steps = (s[1:] - s[:-1]).tolist()
    accel = motion.acceleration_m_s2
    for i in range(1, len(values)):
        values[i] = min(values[i], math.sqrt(values[i - 1] ** 2 + 2 * accel * steps[i - 1]))
    for i in range(len(values) - 2, -1, -1):
        values[i] = min(values[i], math.sqrt(values[i + 1] ** 2 + 2 * accel * steps[i]))
    return torch.tensor(values, dtype=torch.float64)


class _Wobble:
    """A slow periodic variation: two sinusoids (periods T and 0.41·T) with random phases."""

    def __init__(self, rng: random.Random, amplitude: float, period: float) -> None:
        self.amplitude = amplitude
        self.period = period
        self.phases = (rng.uniform(0, 2 * math.pi), rng.uniform(0, 2 * math.pi))

    def __call__(self, t: torch.Tensor) -> torch.Tensor:
        first = torch.sin(2 * math.pi * t / self.period + self.phases[0])
        second = torch.sin(2 * math.pi * t / (0.41 * self.period) + self.phases[1])
        return self.amplitude * (0.65 * first + 0.35 * second)


def rotation_zyx(yaw: torch.Tensor, pitch: torch.Tensor, roll: torch.Tensor) -> torch.Tensor:
    """Body-to-world rotations ``Rz(yaw) · Ry(-pitch) · Rx(roll)``, ``(N, 3, 3)`` from ``(N,)`` radians.

    Body axes x forward, y left, z up; positive pitch raises the nose (hence ``-pitch`` about y).
    """
    cy, sy = torch.cos(yaw), torch.sin(yaw)
    cp, sp = torch.cos(-pitch), torch.sin(-pitch)
    cr, sr = torch.cos(roll), torch.sin(roll)
    zero, one = torch.zeros_like(yaw), torch.ones_like(yaw)
    rz = torch.stack((cy, -sy, zero, sy, cy, zero, zero, zero, one), -1).reshape(-1, 3, 3)
    ry = torch.stack((cp, zero, sp, zero, one, zero, -sp, zero, cp), -1).reshape(-1, 3, 3)
    rx = torch.stack((one, zero, zero, zero, cr, -sr, zero, sr, cr), -1).reshape(-1, 3, 3)
    return rz @ ry @ rx


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A rig's motion as a function of time.

    Attributes:
        kind: the pattern name (:data:`PATTERNS`).
        duration_s: time to run the whole path.
        length_m: path length.
        frame_rate_hz: the run's frame rate; :meth:`frame_times` samples at it.
    """

    kind: str
    duration_s: float
    length_m: float
    frame_rate_hz: float
    _time: torch.Tensor  # (K,) node times, non-decreasing
    _arc: torch.Tensor  # (K,) arc length at the node times
    _s: torch.Tensor  # (M,) dense arc lengths of the path
    _points: torch.Tensor  # (M, 2) path points
    _heading: torch.Tensor  # (M,) heading
    _height: float
    _z_range: tuple[float, float]
    _motion: Motion
    _wobbles: dict

    def frame_times(self, frames: int) -> torch.Tensor:
        """Times ``(frames,)`` float64 of the first ``frames`` frames, ``k / frame_rate``."""
        return torch.arange(frames, dtype=torch.float64) / self.frame_rate_hz

    def frames_to_end(self) -> int:
        """How many frames the whole path takes at the frame rate."""
        return int(math.floor(self.duration_s * self.frame_rate_hz)) + 1

    def rig_poses(self, times: torch.Tensor) -> torch.Tensor:
        """Body-to-world poses ``(N, 4, 4)`` float64 of the rig at ``times (N,)`` seconds.

        Times beyond the end hold the last pose of the path (wobbles go on).
        """
        times = times.to(torch.float64)
        arc = _interp(times, self._time, self._arc)
        xy = _interp(arc, self._s, self._points)
        heading = _interp(arc, self._s, self._heading)
        w = self._wobbles
        motion = self._motion
        if motion.handheld_height:
            low, high = self._z_range
            z = (low + high) / 2 + (high - low) / 2 * w["height"](times)
        else:
            z = self._height + w["height"](times)
        yaw = heading + w["yaw"](times)
        pitch = math.radians(motion.pitch_offset_deg) + w["pitch"](times)
        roll = w["roll"](times)
        position = torch.stack((xy[:, 0], xy[:, 1], z), dim=-1)
        for axis in range(3):
            position[:, axis] = position[:, axis] + w[f"jitter{axis}"](times)
        yaw = yaw + w["jitter_yaw"](times)
        pitch = pitch + w["jitter_pitch"](times)
        roll = roll + w["jitter_roll"](times)
        poses = torch.zeros(times.shape[0], 4, 4, dtype=torch.float64)
        poses[:, :3, :3] = rotation_zyx(yaw, pitch, roll)
        poses[:, :3, 3] = position
        poses[:, 3, 3] = 1.0
        return poses


def make_trajectory(kind: str, region: Region, motion: Motion, height_m: float, seed: str,
                    min_duration_s: float = 0.0, margin_m: float = 0.4) -> Trajectory:
    """Build a trajectory of pattern ``kind`` in ``region`` (shrunk by ``margin_m``).

    Args:
        kind: a key of :data:`PATTERNS`.
        region: the scene's free region.
        motion: speeds, frame rate, wobbles.
        height_m: the rig's height above the floor (ignored for ``motion.handheld_height``).
        seed: a string seed; the same seed gives the same trajectory.
        min_duration_s: the pattern is repeated (back and forth) until it lasts at least this.
        margin_m: distance kept from the region's border.
    """
    if kind not in PATTERNS:
        raise ValueError(f"unknown trajectory {kind!r}; known: {sorted(PATTERNS)}")
    inner = region.shrunk(margin_m)
    if inner.width <= 0 or inner.depth <= 0:
        raise ValueError(f"region {region} is too small for a margin of {margin_m} m")
    repeats = 1
    while True:
        trajectory = _build(kind, inner, motion, height_m, seed, repeats)
        if trajectory.duration_s >= min_duration_s or repeats >= 64:
            return trajectory
        repeats = max(repeats + 1, math.ceil(repeats * min_duration_s / max(trajectory.duration_s, 1e-6)))


def _build(kind, region: Region, motion: Motion, height_m: float, seed: str, repeats: int) -> Trajectory:
    rng = random.Random(f"vipr-synth/trajectory/{seed}/{kind}")
    waypoints = PATTERNS[kind](region, motion, rng, repeats)
    path = _round_corners(waypoints, motion.corner_radius_m)
    s, points = _resample(path)
    heading = _heading(points)
    # Stops at waypoints (not the first or the last), at the nearest path point.
    stops = []
    for waypoint in waypoints[1:-1]:
        if rng.random() < motion.stop_probability:
            distance = (points - torch.tensor(waypoint, dtype=torch.float64)).norm(dim=-1)
            stops.append(int(distance.argmin()))
    stops_tensor = torch.tensor(sorted(set(stops)), dtype=torch.int64)
    speed = _speed_profile(s, heading, stops_tensor, motion, rng)
    # Time along the path: trapezoidal ds / v, plus the dwell time at each stop.
    step_time = 2.0 * (s[1:] - s[:-1]) / (speed[1:] + speed[:-1]).clamp_min(1e-3)
    dwell = torch.zeros_like(s)
    dwell[stops_tensor] = motion.stop_duration_s
    arrive = torch.cat((s.new_zeros(1), (step_time + dwell[:-1]).cumsum(0)))
    depart = arrive + dwell
    times = torch.stack((arrive, depart), dim=1).reshape(-1)
    arcs = torch.stack((s, s), dim=1).reshape(-1)
    wobble_rng = random.Random(f"vipr-synth/wobble/{seed}/{kind}")
    period = motion.wobble_period_s
    wobbles = {
        "yaw": _Wobble(wobble_rng, math.radians(motion.yaw_wobble_deg), period),
        "pitch": _Wobble(wobble_rng, math.radians(motion.pitch_wobble_deg), period * 0.37),
        "roll": _Wobble(wobble_rng, math.radians(motion.roll_wobble_deg), period * 0.23),
        "height": _Wobble(wobble_rng, motion.height_wobble_m if not motion.handheld_height else 1.0, period * 0.53),
    }
    # Hand-held jitter: 1-3 Hz, small, in all six degrees of freedom.
    for axis in range(3):
        wobbles[f"jitter{axis}"] = _Wobble(wobble_rng, motion.jitter_position_m, wobble_rng.uniform(0.35, 1.0))
    for name in ("jitter_yaw", "jitter_pitch", "jitter_roll"):
        wobbles[name] = _Wobble(wobble_rng, math.radians(motion.jitter_rotation_deg), wobble_rng.uniform(0.35, 1.0))
    return Trajectory(
        kind=kind,
        duration_s=float(depart[-1]),
        length_m=float(s[-1]),
        frame_rate_hz=motion.frame_rate_hz,
        _time=times,
        _arc=arcs,
        _s=s,
        _points=points,
        _heading=heading,
        _height=height_m,
        _z_range=(region.z0, region.z1),
        _motion=motion,
        _wobbles=wobbles,
    )
