"""Scenes as sets of axis-aligned boxes: the container and its builder.

World frame: metres, z up, floor at z = 0 (docs/design.md §2). Every surface of a scene (floor, wall
panels, ceiling strips, rack uprights, beams, goods, pillars, furniture) is an axis-aligned box
with a material (materials.py) and a few attributes that its texture reads: a base colour, a
printed number and a pattern seed. Boxes are grouped (one rack bay, one wall, one pillar) so that
the ray caster can skip a whole group with one bounding-box test (raycast.py).

Volatile boxes (paper §4.1: "volatile structures such as mobile work benches") are part of the
scene but flagged: :meth:`Scene.static` drops them, and the generator renders training sequences
with the static scene only.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from functools import cached_property

import torch

from vipr.synth.materials import Material

__all__ = ["Region", "Scene", "SceneBuilder"]


@dataclass(frozen=True)
class Region:
    """An axis-aligned free volume, ``[x0, x1] × [y0, y1] × [z0, z1]`` metres, that trajectories use.

    Nothing static or volatile is placed inside it, so a camera moving in it never enters a box.
    """

    x0: float
    y0: float
    x1: float
    y1: float
    z0: float = 0.0
    z1: float = 3.0

    @property
    def width(self) -> float:
        return self.x1 - self.x0

    @property
    def depth(self) -> float:
        return self.y1 - self.y0

    def shrunk(self, margin: float) -> "Region":
        """The region with ``margin`` metres taken off each side in x and y."""
        return Region(self.x0 + margin, self.y0 + margin, self.x1 - margin, self.y1 - margin, self.z0, self.z1)


@dataclass(frozen=True, eq=False)
class Scene:
    """A scene of N boxes, L point lights and M floor decals.

    Attributes:
        name: the scene's folder name in the 7-Scenes layout (``OUT/<name>/seq-XX``).
        box_min, box_max: ``(N, 3)`` float32 corners, ``box_min < box_max``.
        material: ``(N,)`` int64 :class:`~vipr.synth.materials.Material` ids.
        colour: ``(N, 3)`` float32 base albedo in ``[0, 1]``.
        number: ``(N,)`` int64 number printed on the box (label, bay code, pillar), -1 for none.
        pattern_seed: ``(N,)`` int64 seed of the box's noise patterns.
        group: ``(N,)`` int64 group id; a group's boxes share a bounding box in the ray caster.
        volatile: ``(N,)`` bool, boxes that only test sequences show.
        lights: ``(L, 4)`` float32 point lights ``x, y, z, radius`` (materials.illumination).
        decals: ``(M, 4)`` float32 floor rectangles ``x0, y0, x1, y1``; ``decal_kind (M,)`` int64
            (0 paint, 1 painted number, 2 hatching), ``decal_colour (M, 3)``, ``decal_number (M,)``.
        region: the free volume trajectories move in.
        max_depth_m: range of the simulated depth sensor; farther points get depth 0.
    """

    name: str
    box_min: torch.Tensor
    box_max: torch.Tensor
    material: torch.Tensor
    colour: torch.Tensor
    number: torch.Tensor
    pattern_seed: torch.Tensor
    group: torch.Tensor
    volatile: torch.Tensor
    lights: torch.Tensor
    decals: torch.Tensor
    decal_kind: torch.Tensor
    decal_colour: torch.Tensor
    decal_number: torch.Tensor
    region: Region
    max_depth_m: float = 40.0

    def __post_init__(self) -> None:
        n = self.box_min.shape[0]
        for name in ("box_max", "colour"):
            if getattr(self, name).shape != (n, 3):
                raise ValueError(f"scene {self.name}: {name} must have shape ({n}, 3)")
        for name in ("material", "number", "pattern_seed", "group", "volatile"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"scene {self.name}: {name} must have shape ({n},)")
        if n and not bool((self.box_max > self.box_min).all()):
            raise ValueError(f"scene {self.name}: every box needs box_max > box_min")

    def __len__(self) -> int:
        return self.box_min.shape[0]

    @cached_property
    def index(self):
        """The ray caster's group index (:class:`vipr.synth.raycast.BoxIndex`), built once."""
        from vipr.synth.raycast import BoxIndex

        return BoxIndex.from_groups(self.box_min, self.box_max, self.group)

    def select(self, keep: torch.Tensor) -> "Scene":
        """The scene with only the boxes where ``keep (N,)`` is true."""
        return Scene(
            name=self.name,
            box_min=self.box_min[keep],
            box_max=self.box_max[keep],
            material=self.material[keep],
            colour=self.colour[keep],
            number=self.number[keep],
            pattern_seed=self.pattern_seed[keep],
            group=self.group[keep],
            volatile=self.volatile[keep],
            lights=self.lights,
            decals=self.decals,
            decal_kind=self.decal_kind,
            decal_colour=self.decal_colour,
            decal_number=self.decal_number,
            region=self.region,
            max_depth_m=self.max_depth_m,
        )

    def static(self) -> "Scene":
        """The scene without its volatile boxes (what training sequences see)."""
        return self.select(~self.volatile)


@dataclass
class _Footprint:
    x0: float
    y0: float
    x1: float
    y1: float

    def overlaps(self, other: "_Footprint", gap: float = 0.0) -> bool:
        return not (
            self.x1 + gap <= other.x0 or other.x1 + gap <= self.x0
            or self.y1 + gap <= other.y0 or other.y1 + gap <= self.y0
        )


@dataclass
class SceneBuilder:
    """Collects boxes, lights and decals, then freezes them into a :class:`Scene`.

    Call :meth:`new_group` before the boxes of each group (a rack bay, a wall, an object); boxes
    added with ``obstacle=True`` (the default) reserve their floor footprint so that
    :meth:`free_spot` does not place other objects onto them.
    """

    rng: random.Random
    _boxes: list = field(default_factory=list)
    _lights: list = field(default_factory=list)
    _decals: list = field(default_factory=list)
    _footprints: list = field(default_factory=list)
    _group: int = -1
    _volatile: bool = False

    def new_group(self, volatile: bool = False) -> int:
        """Start a new group; the following boxes belong to it (and are volatile if asked)."""
        self._group += 1
        self._volatile = volatile
        return self._group

    def box(
        self,
        low: tuple[float, float, float],
        high: tuple[float, float, float],
        material: Material,
        colour: tuple[float, float, float],
        number: int = -1,
        obstacle: bool = True,
    ) -> None:
        """Add the box ``[low, high]`` (metres) of ``material`` to the current group."""
        if self._group < 0:
            raise RuntimeError("call new_group() before adding boxes")
        if not all(h > l for l, h in zip(low, high)):
            raise ValueError(f"empty box {low} - {high}")
        seed = self.rng.randrange(1, 2**31 - 1)
        self._boxes.append((low, high, int(material), colour, number, seed, self._group, self._volatile))
        if obstacle:
            self._footprints.append(_Footprint(low[0], low[1], high[0], high[1]))

    def light(self, x: float, y: float, z: float, radius: float) -> None:
        """Add a point light at ``(x, y, z)`` with fall-off radius ``radius`` metres."""
        self._lights.append((x, y, z, radius))

    def decal(self, x0: float, y0: float, x1: float, y1: float, colour, kind: int = 0, number: int = -1) -> None:
        """Paint the floor rectangle ``[x0, x1] × [y0, y1]``: kind 0 paint, 1 a number, 2 hatching."""
        self._decals.append((x0, y0, x1, y1, kind, colour, number))

    def reserve(self, x0: float, y0: float, x1: float, y1: float) -> None:
        """Keep objects placed by :meth:`free_spot` out of a floor rectangle."""
        self._footprints.append(_Footprint(x0, y0, x1, y1))

    def free_spot(self, width: float, depth: float, bounds: tuple[float, float, float, float],
                  gap: float = 0.3, tries: int = 200) -> tuple[float, float] | None:
        """A random lower-left corner for a ``width × depth`` footprint inside ``bounds``.

        ``bounds`` is ``(x0, y0, x1, y1)``; the footprint keeps ``gap`` metres from every
        reserved footprint. Returns None when no spot is found in ``tries`` draws.
        """
        x0, y0, x1, y1 = bounds
        if x1 - x0 < width or y1 - y0 < depth:
            return None
        for _ in range(tries):
            x = self.rng.uniform(x0, x1 - width)
            y = self.rng.uniform(y0, y1 - depth)
            candidate = _Footprint(x, y, x + width, y + depth)
            if not any(candidate.overlaps(other, gap) for other in self._footprints):
                return x, y
        return None

    def build(self, name: str, region: Region, max_depth_m: float) -> Scene:
        def tensor(values, dtype, width=None):
            if not values:
                return torch.zeros((0, width) if width else (0,), dtype=dtype)
            return torch.tensor(values, dtype=dtype)

        boxes = self._boxes
        decals = self._decals
        return Scene(
            name=name,
            box_min=tensor([b[0] for b in boxes], torch.float32, 3),
            box_max=tensor([b[1] for b in boxes], torch.float32, 3),
            material=tensor([b[2] for b in boxes], torch.int64),
            colour=tensor([b[3] for b in boxes], torch.float32, 3),
            number=tensor([b[4] for b in boxes], torch.int64),
            pattern_seed=tensor([b[5] for b in boxes], torch.int64),
            group=tensor([b[6] for b in boxes], torch.int64),
            volatile=tensor([b[7] for b in boxes], torch.bool),
            lights=tensor(self._lights, torch.float32, 4),
            decals=tensor([d[:4] for d in decals], torch.float32, 4),
            decal_kind=tensor([d[4] for d in decals], torch.int64),
            decal_colour=tensor([d[5] for d in decals], torch.float32, 3),
            decal_number=tensor([d[6] for d in decals], torch.int64),
            region=region,
            max_depth_m=max_depth_m,
        )
