"""The concrete scenes: a warehouse hall (paper §4.1, the Industry dataset) and an office room (7-Scenes-like).

Both are built from a :class:`SceneSpec` and a seed; the same seed gives the same scene.

Warehouse (x along the hall's width, y along its depth, z up)::

    y = D  ┌───────────── wall racks (facing south) ────┬──gap──┬─────────┐
           │ rack │ aisle │ rack║rack │   pillars ·  ·  ·  ·      │ open    │
           │ rows │       │ rows║     │ ┌── free region ──┐       │ area,   │
           │ (N-S)│       │     ║     │ │ trajectories    │       │ benches,│
           │      │       │     ║     │ └─────────────────┘       │ pallets │
           │      │       │     ║     │   pillars ·  ·  ·  ·      │         │
    y = 0  └─ doors / white wall ─────┴── wall racks (facing north) ─────────┘
          x = 0                                                          x = W

Walls are panels of plain white, plain black (the paper's ambiguous, textureless walls),
corrugated metal, concrete blocks, rolling doors and window bands, with a few big numbered
boards as landmarks; the ceiling has skylights (sky: depth 0) and rows of lamps. Racks have
uprights, orange beams with bay codes, decks and
goods (cardboard boxes, plastic crates, wrapped pallets) of random sizes with printed numbers;
the floor has slab joints, stains, yellow lines, hatched zones and painted cell numbers.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from dataclasses import dataclass

from vipr.synth.materials import Material
from vipr.synth.scene import Region, Scene, SceneBuilder

__all__ = ["SceneSpec", "LAYOUTS", "build_scene", "build_warehouse", "build_room"]


@dataclass(frozen=True)
class SceneSpec:
    """What scene to build.

    Attributes:
        layout: ``"warehouse"`` or ``"room"`` (:data:`LAYOUTS`).
        name: folder name of the scene in the output (``OUT/<name>/seq-XX``).
        width_m, depth_m, height_m: hall or room size (x, y, z).
        skylights: openings in the warehouse ceiling (sky, depth 0).
        volatile_objects: how many volatile objects (benches, pallets, carts; paper §4.1) the
            scene holds for test sequences that ask for them.
        max_depth_m: depth-sensor range; farther points are stored as 0 (invalid).
    """

    layout: str = "warehouse"
    name: str = "warehouse"
    width_m: float = 20.0
    depth_m: float = 14.0
    height_m: float = 8.0
    skylights: bool = True
    volatile_objects: int = 6
    max_depth_m: float = 40.0


# Rack geometry (metres): a typical pallet rack, 1 m deep, 2.7 m bays, beams every 1.5 m.
RACK_DEPTH = 1.0
BAY_LENGTH = 2.7
POST = 0.1
BEAM_HEIGHT = 0.12
BEAM_DEPTH = 0.06
AISLE = 2.5
REGION_GAP = 1.6  # rack front to free region: room for pillars and volatile objects

WHITE = (0.92, 0.92, 0.9)
BLACK = (0.05, 0.05, 0.06)
YELLOW = (0.9, 0.74, 0.1)
ORANGE = (0.9, 0.45, 0.06)
UPRIGHT_COLOURS = [(0.1, 0.3, 0.7), (0.85, 0.4, 0.05), (0.15, 0.5, 0.3), (0.6, 0.12, 0.12), (0.25, 0.25, 0.3)]
CORRUGATED_COLOURS = [(0.62, 0.68, 0.74), (0.7, 0.72, 0.62), (0.75, 0.7, 0.6), (0.55, 0.62, 0.58)]
CRATE_COLOURS = [(0.1, 0.3, 0.75), (0.75, 0.12, 0.1), (0.1, 0.55, 0.2), (0.9, 0.7, 0.05), (0.35, 0.35, 0.38)]


def _xy(along: int, u: tuple[float, float], w: tuple[float, float], z: tuple[float, float]):
    """Box corners for a box spanning ``u`` along axis ``along`` (0 = x, 1 = y) and ``w`` across it."""
    if along == 0:
        return (u[0], w[0], z[0]), (u[1], w[1], z[1])
    return (w[0], u[0], z[0]), (w[1], u[1], z[1])


def _positions(low: float, high: float, spacing: float) -> list[float]:
    """Evenly spread positions from ``low`` to ``high``, about ``spacing`` apart (at least one)."""
    count = max(1, round((high - low) / spacing) + 1)
    if count == 1:
        return [(low + high) / 2]
    return [low + (high - low) * i / (count - 1) for i in range(count)]


def _jitter(rng: random.Random, colour, amount: float = 0.08):
    return tuple(min(1.0, max(0.0, c * rng.uniform(1 - amount, 1 + amount))) for c in colour)


def _walls(b: SceneBuilder, width: float, depth: float, height: float) -> list[tuple[float, float, float]]:
    """Wall panels of random length and style; returns the centres of window bands (daylight).

    Every hall gets at least one plain black panel (on the east wall) and one plain white panel
    (on the south wall): the paper's ambiguous, textureless walls (§4.1).
    """
    styles = {
        # wall: ((style, weight), ...); the east wall is mostly plain black, as in the paper's hall.
        "south": ((Material.WALL_DOOR, 2), ("white", 2), (Material.WALL_CORRUGATED, 2), (Material.WALL_WINDOWS, 1)),
        "north": ((Material.WALL_CORRUGATED, 2), ("white", 2), (Material.WALL_BLOCKS, 2), (Material.WALL_WINDOWS, 1)),
        "west": ((Material.WALL_BLOCKS, 2), (Material.WALL_CORRUGATED, 2), (Material.WALL_DOOR, 1), ("black", 1)),
        "east": (("black", 3), (Material.WALL_WINDOWS, 1), ("white", 1), (Material.WALL_CORRUGATED, 1)),
    }
    panels = []  # (wall, start, end, style)
    for wall, length in (("south", width), ("north", width), ("west", depth), ("east", depth)):
        cursor = 0.0
        while cursor < length - 1e-6:
            size = b.rng.uniform(3.0, 7.0)
            if length - (cursor + size) < 2.0:
                size = length - cursor
            style = b.rng.choices([s for s, _ in styles[wall]], [w for _, w in styles[wall]])[0]
            panels.append([wall, cursor, cursor + size, style])
            cursor += size
    for required, wall in (("black", "east"), ("white", "south")):
        if not any(panel[3] == required for panel in panels):
            longest = max((panel for panel in panels if panel[0] == wall), key=lambda panel: panel[2] - panel[1])
            longest[3] = required

    thickness = 0.2
    windows = []
    previous_wall = None
    for wall, a0, a1, style in panels:
        if wall != previous_wall:
            b.new_group()
            previous_wall = wall
        if style == "white":
            material, colour = Material.WALL_PLAIN, WHITE
        elif style == "black":
            material, colour = Material.WALL_PLAIN, BLACK
        elif style == Material.WALL_CORRUGATED:
            material, colour = style, b.rng.choice(CORRUGATED_COLOURS)
        elif style == Material.WALL_BLOCKS:
            material, colour = style, _jitter(b.rng, (0.72, 0.71, 0.68))
        else:
            material, colour = style, _jitter(b.rng, (0.8, 0.78, 0.74))
        if wall == "south":
            low, high = (a0, -thickness, 0.0), (a1, 0.0, height)
            centre = ((a0 + a1) / 2, 0.6)
        elif wall == "north":
            low, high = (a0, depth, 0.0), (a1, depth + thickness, height)
            centre = ((a0 + a1) / 2, depth - 0.6)
        elif wall == "west":
            low, high = (-thickness, a0, 0.0), (0.0, a1, height)
            centre = (0.6, (a0 + a1) / 2)
        else:
            low, high = (width, a0, 0.0), (width + thickness, a1, height)
            centre = (width - 0.6, (a0 + a1) / 2)
        b.box(low, high, material, colour, obstacle=False)
        if material == Material.WALL_WINDOWS:
            windows.append((centre[0], centre[1], 3.4))
    return windows


def _ceiling(b: SceneBuilder, width: float, depth: float, height: float, skylights: bool) -> None:
    """Ceiling strips (z = H … H+0.3) with two skylight bands along x, and rows of lamps."""
    b.new_group()
    colour = (0.45, 0.46, 0.48)
    bands = [depth / 3, 2 * depth / 3] if skylights else []
    edges = [0.0]
    for centre in bands:
        edges += [centre - 0.6, centre + 0.6]
    edges.append(depth)
    for index in range(len(edges) - 1):
        y0, y1 = edges[index], edges[index + 1]
        if index % 2 == 0:
            b.box((0.0, y0, height), (width, y1, height + 0.3), Material.CEILING, colour, obstacle=False)
        else:  # a skylight band: ceiling only at its ends
            b.box((0.0, y0, height), (2.0, y1, height + 0.3), Material.CEILING, colour, obstacle=False)
            b.box((width - 2.0, y0, height), (width, y1, height + 0.3), Material.CEILING, colour, obstacle=False)
    for row in (depth / 6, depth / 2, 5 * depth / 6):
        b.new_group()
        count = max(1, round(width / 5.0))
        for column in range(count):
            x = (column + 0.5) * width / count
            b.box((x - 0.6, row - 0.12, height - 0.8), (x + 0.6, row + 0.12, height - 0.7), Material.LAMP,
                  (1.0, 0.97, 0.9), obstacle=False)
            b.light(x, row, height - 0.9, 5.5)


SIGN_COLOURS = [(0.8, 0.1, 0.1), (0.1, 0.25, 0.75), (0.1, 0.55, 0.2), (0.85, 0.65, 0.05), (0.5, 0.15, 0.6),
                (0.05, 0.55, 0.6), (0.9, 0.4, 0.05), (0.75, 0.1, 0.45)]


def _signs(b: SceneBuilder, width: float, depth: float, height: float, spots: list[tuple[str, float]]) -> None:
    """Big numbered boards on the walls (landmarks): one per ``(wall, position along it)``.

    Low boards (2.4-3.4 m) where no rack stands in front of the wall, banners high up (above
    the racks) elsewhere, so that every part of the hall has something to recognise it by.
    """
    previous_wall = None
    for number, (wall, centre, low) in enumerate(spots, start=1):
        if wall != previous_wall:  # one group per wall: boards far apart share no bounds
            b.new_group()
            previous_wall = wall
        z0, z1 = (2.4, 3.4) if low else (min(5.7, height - 2.0), min(6.5, height - 1.2))
        half = 0.8
        colour = SIGN_COLOURS[(number - 1) % len(SIGN_COLOURS)]
        if wall == "south":
            low_corner, high_corner = (centre - half, 0.0, z0), (centre + half, 0.04, z1)
        elif wall == "north":
            low_corner, high_corner = (centre - half, depth - 0.04, z0), (centre + half, depth, z1)
        elif wall == "west":
            low_corner, high_corner = (0.0, centre - half, z0), (0.04, centre + half, z1)
        else:
            low_corner, high_corner = (width - 0.04, centre - half, z0), (width, centre + half, z1)
        b.box(low_corner, high_corner, Material.SIGN, colour, number, obstacle=False)


def _goods(b: SceneBuilder, along: int, u0: float, u1: float, w_front: float, facing: int,
           z0: float, clearance: float) -> None:
    """Fill one rack level ``u0 … u1`` with goods standing ``z0`` up, front at ``w_front``."""
    rng = b.rng
    cursor = u0 + rng.uniform(0.03, 0.15)
    while True:
        size = rng.uniform(0.45, 1.25)
        if cursor + size > u1:
            size = u1 - cursor
            if size < 0.35:
                break
        if rng.random() < 0.15:  # an empty slot
            cursor += size + rng.uniform(0.04, 0.2)
            continue
        kind = rng.choices([Material.CARDBOARD, Material.CRATE, Material.WRAPPED], [0.45, 0.2, 0.35])[0]
        depth = rng.uniform(0.6, 0.95) * RACK_DEPTH
        w = (w_front - 0.04 - depth, w_front - 0.04) if facing > 0 else (w_front + 0.04, w_front + 0.04 + depth)
        number = rng.randrange(10000)
        if kind == Material.CARDBOARD:
            colour = _jitter(rng, (0.62, 0.46, 0.28), 0.12)
            height = rng.uniform(0.3, min(clearance, 0.9))
            b.box(*_xy(along, (cursor, cursor + size), w, (z0, z0 + height)), kind, colour, number)
            # Sometimes a second, smaller box on top.
            if clearance - height > 0.35 and rng.random() < 0.5:
                inset = rng.uniform(0.03, 0.15) * size
                top = rng.uniform(0.25, min(0.7, clearance - height))
                b.box(*_xy(along, (cursor + inset, cursor + size - inset), w, (z0 + height, z0 + height + top)),
                      kind, _jitter(rng, (0.6, 0.44, 0.26), 0.12), rng.randrange(10000))
        elif kind == Material.CRATE:
            colour = rng.choice(CRATE_COLOURS)
            height = rng.uniform(0.25, min(clearance, 0.6))
            b.box(*_xy(along, (cursor, cursor + size), w, (z0, z0 + height)), kind, colour, number % 100)
        else:
            tint = rng.choice([(0.88, 0.9, 0.9), (0.8, 0.85, 0.92), (0.85, 0.9, 0.82), (0.92, 0.88, 0.8)])
            height = rng.uniform(0.6, clearance) if clearance > 0.6 else clearance
            b.box(*_xy(along, (cursor, cursor + size), w, (z0, z0 + height)), kind, tint, number)
        cursor += size + rng.uniform(0.04, 0.2)


def _rack_row(b: SceneBuilder, along: int, start: float, bays: int, w0: float, facing: int,
              height: float, levels: list[float], row: int, skip: set[int] = frozenset()) -> None:
    """A row of pallet-rack bays along axis ``along`` from ``start``, ``w0 … w0+1`` across it.

    ``facing`` (+1 / -1) is the direction of the aisle side along the across axis; ``levels``
    the beam tops; ``row`` numbers the beam labels (bay code ``row·100 + bay·10 + level``);
    bays in ``skip`` are left out (a gap in the row).
    """
    upright = UPRIGHT_COLOURS[row % len(UPRIGHT_COLOURS)]
    w_front = w0 + RACK_DEPTH if facing > 0 else w0
    w_back = w0 if facing > 0 else w0 + RACK_DEPTH
    built = [j for j in range(bays) if j not in skip]
    for j in built:
        b.new_group()
        u0 = start + j * BAY_LENGTH
        u1 = u0 + BAY_LENGTH
        posts = [u0]
        if j + 1 not in built:  # the last bay before a gap or the row's end closes itself
            posts.append(u1 - POST)
        for u in posts:
            for w in (w0, w0 + RACK_DEPTH - POST):
                b.box(*_xy(along, (u, u + POST), (w, w + POST), (0.0, height)), Material.UPRIGHT, upright)
        inner0, inner1 = u0 + POST, u1 - (POST if j + 1 not in built else 0.0)
        for level, top in enumerate(levels):
            code = (row % 10) * 100 + (j % 10) * 10 + level + 1
            for w_edge, number in ((w_front, code), (w_back, -1)):
                # Beams sit inside the rack's depth, flush with its front or back face.
                w = (w0, w0 + BEAM_DEPTH) if w_edge == w0 else (w0 + RACK_DEPTH - BEAM_DEPTH, w0 + RACK_DEPTH)
                b.box(*_xy(along, (inner0, inner1), w, (top - BEAM_HEIGHT, top)), Material.BEAM, ORANGE, number)
            b.box(*_xy(along, (inner0, inner1), (w0 + BEAM_DEPTH, w0 + RACK_DEPTH - BEAM_DEPTH), (top - 0.03, top)),
                  Material.DECK, (0.55, 0.56, 0.58))
        floors = [0.0] + levels
        for level, z0 in enumerate(floors):
            ceiling = levels[level] - BEAM_HEIGHT if level < len(levels) else min(height + 0.6, z0 + 1.2)
            _goods(b, along, inner0, inner1, w_front, facing, z0, ceiling - z0 - 0.08)


def _object(b: SceneBuilder, kind: str, x: float, y: float, size: tuple[float, float]) -> None:
    """A free-standing object with lower-left floor corner ``(x, y)`` and footprint ``size``."""
    rng = b.rng
    sx, sy = size
    if kind == "pallet_stack":
        b.box((x, y, 0.0), (x + sx, y + sy, 0.14), Material.PALLET, _jitter(rng, (0.66, 0.5, 0.32)))
        top = rng.uniform(0.5, 1.4)
        material = rng.choice([Material.WRAPPED, Material.CARDBOARD])
        colour = (0.88, 0.9, 0.9) if material == Material.WRAPPED else _jitter(rng, (0.62, 0.46, 0.28), 0.12)
        b.box((x + 0.03, y + 0.03, 0.14), (x + sx - 0.03, y + sy - 0.03, 0.14 + top), material, colour, rng.randrange(10000))
    elif kind == "bench":
        legs = (0.55, 0.56, 0.6)
        for lx, ly in ((x, y), (x + sx - 0.06, y), (x, y + sy - 0.06), (x + sx - 0.06, y + sy - 0.06)):
            b.box((lx, ly, 0.0), (lx + 0.06, ly + 0.06, 0.86), Material.METAL, legs)
        b.box((x, y, 0.86), (x + sx, y + sy, 0.92), Material.WOOD, _jitter(rng, (0.7, 0.52, 0.32)))
        b.box((x + 0.06, y + 0.06, 0.2), (x + sx - 0.06, y + sy - 0.06, 0.24), Material.METAL, legs)
        b.box((x + 0.2, y + 0.15, 0.92), (x + 0.6, y + 0.45, 1.12), Material.CRATE, rng.choice(CRATE_COLOURS), rng.randrange(100))
    elif kind == "cart":
        frame = rng.choice([(0.2, 0.35, 0.7), (0.7, 0.2, 0.15), (0.3, 0.3, 0.32)])
        for z in (0.15, 0.55, 0.95):
            b.box((x, y, z), (x + sx, y + sy, z + 0.04), Material.METAL, frame)
        for lx, ly in ((x, y), (x + sx - 0.04, y), (x, y + sy - 0.04), (x + sx - 0.04, y + sy - 0.04)):
            b.box((lx, ly, 0.05), (lx + 0.04, ly + 0.04, 1.0), Material.METAL, frame)
        b.box((x + 0.05, y + 0.05, 0.59), (x + sx * 0.6, y + sy - 0.05, 0.85), Material.CARDBOARD,
              _jitter(rng, (0.62, 0.46, 0.28), 0.12), rng.randrange(10000))
    else:
        raise ValueError(f"unknown object kind {kind!r}")


_OBJECT_SIZES = {"pallet_stack": (1.2, 0.8), "bench": (1.6, 0.7), "cart": (1.0, 0.6)}


def _place_objects(b: SceneBuilder, count: int, areas: list[tuple[float, float, float, float]],
                   volatile: bool, kinds=("pallet_stack", "bench", "cart")) -> None:
    for _ in range(count):
        kind = b.rng.choice(kinds)
        size = _OBJECT_SIZES[kind]
        if b.rng.random() < 0.5:
            size = (size[1], size[0])
        spot = b.free_spot(*size, b.rng.choice(areas), gap=0.25)
        if spot is None:
            continue
        b.new_group(volatile=volatile)
        _object(b, kind, spot[0], spot[1], size)


def build_warehouse(spec: SceneSpec, seed: int) -> Scene:
    """The warehouse hall of the sketch in the module docstring, ``spec.width_m × spec.depth_m``."""
    width, depth, height = spec.width_m, spec.depth_m, spec.height_m
    if width < 16 or depth < 10 or height < 5:
        raise ValueError(f"a warehouse needs at least 16 × 10 × 5 m, got {width} × {depth} × {height}")
    b = SceneBuilder(random.Random(f"vipr-synth/{seed}/warehouse"))
    rack_height = min(5.2, height - 1.5)
    levels = [z for z in (1.6, 3.1, 4.6) if z < rack_height - 0.3]

    b.new_group()
    b.box((0.0, 0.0, -0.2), (width, depth, 0.0), Material.FLOOR, (0.56, 0.56, 0.54), obstacle=False)
    daylight = _walls(b, width, depth, height)
    _ceiling(b, width, depth, height, spec.skylights)
    for x, y, z in daylight:
        b.light(x, y, z, 6.0)

    # Wall racks along the north wall (with a gap that shows the wall) and the east part of the
    # south wall (the west part is a loading area in front of the doors).
    row = 0
    north_bays = int((width - 2.0) // BAY_LENGTH)
    gap = b.rng.randrange(1, max(2, north_bays - 1))
    _rack_row(b, 0, 1.0, north_bays, depth - 0.1 - RACK_DEPTH, -1, rack_height, levels, row, skip={gap})
    row += 1
    south_start = round(width * 0.4, 1)
    _rack_row(b, 0, south_start, int((width - 1.0 - south_start) // BAY_LENGTH), 0.1, +1, rack_height, levels, row)

    # Landmark boards: low ones on the racks-free walls (the east wall, the loading area, the
    # gap in the north racks), banners above the wall racks every 8 m.
    spots = [("east", depth / 4, True), ("east", 3 * depth / 4, True),
             ("south", south_start / 2, True), ("north", 1.0 + (gap + 0.5) * BAY_LENGTH, True)]
    spots += [("north", x, False) for x in _positions(2.0, width - 2.0, 8.0) if abs(x - spots[3][1]) > 2.0]
    spots += [("south", x, False) for x in _positions(south_start + 1.0, width - 2.0, 8.0)]
    spots += [("west", y, False) for y in _positions(3.0, depth - 3.0, 8.0)]
    _signs(b, width, depth, height, spots)

    # A block of rack rows running north-south at the west end, with aisles between them.
    y_start, y_end = 2.6, depth - 2.6
    bays = int((y_end - y_start) // BAY_LENGTH)
    row += 1
    _rack_row(b, 1, y_start, bays, 0.1, +1, rack_height, levels, row)
    x = 0.1 + RACK_DEPTH + AISLE
    for _ in range(1 if width < 26 else 2):
        row += 1
        _rack_row(b, 1, y_start, bays, x, -1, rack_height, levels, row)
        row += 1
        _rack_row(b, 1, y_start, bays, x + RACK_DEPTH, +1, rack_height, levels, row)
        x += 2 * RACK_DEPTH + AISLE
    block_end = x - AISLE

    region = Region(
        x0=block_end + REGION_GAP,
        y0=0.1 + RACK_DEPTH + REGION_GAP,
        x1=width - 4.0,
        y1=depth - 0.1 - RACK_DEPTH - REGION_GAP,
        z0=0.3,
        z1=rack_height,
    )
    b.reserve(region.x0 - 0.3, region.y0 - 0.3, region.x1 + 0.3, region.y1 + 0.3)
    # Keep the aisles of the rack block free as well (they are walkways).
    b.reserve(0.0, y_start - 0.2, block_end, y_end + 0.2)

    # Pillars between the rack fronts and the free region, every 6 m, numbered.
    number = 1
    for y in (0.1 + RACK_DEPTH + REGION_GAP / 2, depth - 0.1 - RACK_DEPTH - REGION_GAP / 2):
        x = region.x0 + 1.0
        while x < region.x1:
            b.new_group()
            b.box((x - 0.25, y - 0.25, 0.0), (x + 0.25, y + 0.25, height), Material.PILLAR, (0.7, 0.7, 0.68), number)
            number += 1
            x += 6.0

    # The open area at the east end: static pallets and benches, then the volatile objects.
    east = (width - 3.8, 0.2, width - 0.2, depth - 0.2)
    south_band = (region.x0 - 1.0, 0.1 + RACK_DEPTH + 0.15, region.x1, region.y0 - 0.1)
    north_band = (region.x0 - 1.0, region.y1 + 0.1, region.x1, depth - 0.1 - RACK_DEPTH - 0.15)
    _place_objects(b, 4, [east], volatile=False)
    _place_objects(b, spec.volatile_objects, [east, south_band, north_band], volatile=True)

    # Floor markings: yellow lines around the free region and along the rack fronts, a hatched
    # zone in the open area, painted cell numbers in the free region every 4 m.
    line = 0.15
    r = region.shrunk(-0.25)
    b.decal(r.x0, r.y0, r.x1, r.y0 + line, YELLOW)
    b.decal(r.x0, r.y1 - line, r.x1, r.y1, YELLOW)
    b.decal(r.x0, r.y0, r.x0 + line, r.y1, YELLOW)
    b.decal(r.x1 - line, r.y0, r.x1, r.y1, YELLOW)
    front_south, front_north = 0.1 + RACK_DEPTH + 0.35, depth - 0.1 - RACK_DEPTH - 0.35
    b.decal(south_start, front_south, width - 1.0, front_south + line, YELLOW)
    b.decal(1.0, front_north - line, width - 1.0, front_north, YELLOW)
    for aisle in range(1 if width < 26 else 2):
        x0 = 0.1 + RACK_DEPTH + aisle * (2 * RACK_DEPTH + AISLE)
        b.decal(x0 + 0.2, y_start, x0 + 0.2 + line, y_end, WHITE)
        b.decal(x0 + AISLE - 0.2 - line, y_start, x0 + AISLE - 0.2, y_end, WHITE)
        b.decal(x0 + 0.6, y_start - 1.2, x0 + AISLE - 0.6, y_start - 0.4, YELLOW, kind=1, number=aisle + 1)
    hatch_y = b.rng.uniform(2.0, depth - 5.0)
    b.decal(width - 3.6, hatch_y, width - 0.6, hatch_y + 2.5, YELLOW, kind=2)
    cell = 1
    y = region.y0 + 1.0
    while y + 0.6 < region.y1:
        x = region.x0 + 1.0
        while x + 0.9 < region.x1:
            b.decal(x, y, x + 0.9, y + 0.6, WHITE, kind=1, number=cell)
            cell += 1
            x += 4.0
        y += 4.0

    return b.build(spec.name, region, spec.max_depth_m)


def build_room(spec: SceneSpec, seed: int) -> Scene:
    """An office room (7-Scenes-like, paper §4): desk, monitor, bookshelf, posters, whiteboard, window.

    The camera volume is the room's middle, ``[1.0, W-1.0] × [0.95, D-0.95] × [1.0, 1.8]`` m
    (about 3.6 × 2.5 × 0.8 m for the default 5.6 × 4.4 m room; trajectories keep 0.4 m from its
    border).
    """
    width, depth, height = spec.width_m, spec.depth_m, spec.height_m
    if width < 4.6 or depth < 3.6 or height < 2.3:
        raise ValueError(f"a room needs at least 4.6 × 3.6 × 2.3 m, got {width} × {depth} × {height}")
    b = SceneBuilder(random.Random(f"vipr-synth/{seed}/room"))
    rng = b.rng
    b.new_group()
    b.box((0.0, 0.0, -0.1), (width, depth, 0.0), Material.PARQUET, (0.62, 0.45, 0.28), obstacle=False)
    paints = [(0.88, 0.85, 0.76), (0.7, 0.78, 0.85), (0.9, 0.9, 0.88), (0.72, 0.78, 0.68)]
    rng.shuffle(paints)
    walls = [
        ((0.0, -0.1, 0.0), (width, 0.0, height)),
        ((0.0, depth, 0.0), (width, depth + 0.1, height)),
        ((-0.1, 0.0, 0.0), (0.0, depth, height)),
        ((width, 0.0, 0.0), (width + 0.1, depth, height)),
    ]
    for (low, high), paint in zip(walls, paints):
        b.new_group()
        b.box(low, high, Material.PAINT, paint, obstacle=False)
    b.new_group()
    b.box((0.0, 0.0, height), (width, depth, height + 0.1), Material.PAINT, (0.92, 0.92, 0.9), obstacle=False)
    for x in (width / 3, 2 * width / 3):
        b.box((x - 0.3, depth / 2 - 0.3, height - 0.03), (x + 0.3, depth / 2 + 0.3, height), Material.LAMP,
              (1.0, 0.98, 0.92), obstacle=False)
        b.light(x, depth / 2, height - 0.25, 2.2)

    # Wall furniture: window (daylight) and posters on the north wall, whiteboard (plain white)
    # on the west wall, a black screen (plain black) on the east wall, a door on the south wall.
    b.new_group()
    wx = width * 0.25
    b.box((wx, depth - 0.02, 0.95), (wx + 1.4, depth, 2.2), Material.LAMP, (0.8, 0.88, 1.0), obstacle=False)
    for x0, x1, z0, z1 in ((wx - 0.06, wx, 0.9, 2.25), (wx + 1.4, wx + 1.46, 0.9, 2.25)):
        b.box((x0, depth - 0.05, z0), (x1, depth, z1), Material.WOOD, (0.9, 0.9, 0.88), obstacle=False)
    b.box((wx - 0.06, depth - 0.05, 0.9), (wx + 1.46, depth, 0.95), Material.WOOD, (0.9, 0.9, 0.88), obstacle=False)
    b.light(wx + 0.7, depth - 0.6, 1.6, 2.8)
    b.new_group()
    b.box((0.0, 1.0, 0.9), (0.02, min(depth - 0.8, 2.9), 2.0), Material.WALL_PLAIN, (0.95, 0.95, 0.95), obstacle=False)
    b.box((width - 0.04, 1.5, 1.0), (width, min(depth - 0.9, 2.6), 1.65), Material.SCREEN, (0.04, 0.04, 0.05), obstacle=False)
    b.box((width - 1.5, 0.0, 0.0), (width - 0.6, 0.04, 2.05), Material.WOOD, (0.55, 0.35, 0.2), obstacle=False)
    b.new_group()
    number = 1
    posters = [
        (wx + 1.65, depth, 1.2, 0.5, 0.8, "north"),
        (1.5, 0.0, 1.1, 0.9, 0.6, "south"),
        (2.7, 0.0, 1.4, 0.5, 0.7, "south"),
        (3.4, 0.0, 0.9, 0.4, 0.4, "south"),
        (0.0, 0.35, 1.2, 0.5, 0.7, "west"),
        (0.0, depth - 0.75, 1.0, 0.55, 0.8, "west"),
        (width, 1.5 + 1.2, 1.75, 0.5, 0.35, "east"),
        (width, 0.25, 1.3, 0.4, 0.5, "east"),
    ]
    for x0, y0, z0, sx, sz, wall in posters:
        if wall == "north":
            low, high = (x0, y0 - 0.015, z0), (x0 + sx, y0, z0 + sz)
        elif wall == "south":
            low, high = (x0, y0, z0), (x0 + sx, y0 + 0.015, z0 + sz)
        elif wall == "west":
            low, high = (x0, y0, z0), (x0 + 0.015, min(y0 + sx, depth - 0.05), z0 + sz)
        else:
            low, high = (x0 - 0.015, y0, z0), (x0, y0 + sx, z0 + sz)
        b.box(low, high, Material.POSTER, _jitter(rng, (0.6, 0.5, 0.5), 0.4), number, obstacle=False)
        number += 1

    # Desk along the north wall, east part, with a monitor, a keyboard and books.
    b.new_group()
    x0, y1 = width - 2.2, depth - 0.05
    y0 = y1 - 0.75
    for lx, ly in ((x0, y0), (x0 + 1.74, y0), (x0, y1 - 0.06), (x0 + 1.74, y1 - 0.06)):
        b.box((lx, ly, 0.0), (lx + 0.06, ly + 0.06, 0.72), Material.METAL, (0.3, 0.3, 0.32))
    b.box((x0, y0, 0.72), (x0 + 1.8, y1, 0.76), Material.WOOD, (0.78, 0.62, 0.42))
    b.box((x0 + 0.5, y1 - 0.3, 0.76), (x0 + 1.1, y1 - 0.25, 1.16), Material.SCREEN, (0.05, 0.05, 0.06))
    b.box((x0 + 0.55, y0 + 0.12, 0.76), (x0 + 1.0, y0 + 0.28, 0.785), Material.METAL, (0.15, 0.15, 0.17))
    z = 0.76
    for _ in range(3):
        thickness = rng.uniform(0.03, 0.06)
        b.box((x0 + 1.3, y0 + 0.2, z), (x0 + 1.6, y0 + 0.42, z + thickness), Material.BOOK,
              _jitter(rng, rng.choice(CRATE_COLOURS), 0.2))
        z += thickness
    b.box((x0 + 0.2, y0 + 0.2, 0.76), (x0 + 0.28, y0 + 0.28, 0.86), Material.CRATE, rng.choice(CRATE_COLOURS), 7)
    # A wall cabinet above the desk and a chair beside it.
    b.box((x0 + 0.2, depth - 0.35, 1.55), (x0 + 1.6, depth - 0.01, 2.15), Material.WOOD, (0.85, 0.84, 0.8), obstacle=False)
    for x in (x0 + 0.55, x0 + 1.25):
        b.box((x, depth - 0.37, 1.6), (x + 0.12, depth - 0.35, 1.63), Material.METAL, (0.6, 0.6, 0.62), obstacle=False)
    b.new_group()
    cx = x0 - 0.55
    b.box((cx, y1 - 0.5, 0.0), (cx + 0.45, y1 - 0.05, 0.45), Material.METAL, (0.2, 0.2, 0.22))
    b.box((cx, y1 - 0.5, 0.45), (cx + 0.45, y1 - 0.05, 0.5), Material.WOOD, (0.3, 0.3, 0.5))
    b.box((cx, y1 - 0.1, 0.5), (cx + 0.45, y1 - 0.05, 0.95), Material.WOOD, (0.3, 0.3, 0.5))

    # A bookshelf against the south wall, west part: one group per shelf.
    sx0, sx1, sy0, sy1 = 0.2, 1.2, 0.02, 0.36
    b.new_group()
    wood = (0.6, 0.42, 0.26)
    b.box((sx0, sy0, 0.0), (sx0 + 0.03, sy1, 1.9), Material.WOOD, wood)
    b.box((sx1 - 0.03, sy0, 0.0), (sx1, sy1, 1.9), Material.WOOD, wood)
    b.box((sx0, sy0, 0.0), (sx1, sy0 + 0.02, 1.9), Material.WOOD, wood)
    shelves = [0.05, 0.45, 0.85, 1.25, 1.65]
    for level, z0 in enumerate(shelves):
        b.new_group()
        b.box((sx0 + 0.03, sy0, z0 - 0.03), (sx1 - 0.03, sy1, z0), Material.WOOD, wood)
        x = sx0 + 0.05
        while x < sx1 - 0.1:
            thickness = rng.uniform(0.025, 0.07)
            tall = rng.uniform(0.18, 0.32)
            if rng.random() < 0.1:
                x += thickness * 2
                continue
            b.box((x, sy0 + 0.04, z0), (min(x + thickness, sx1 - 0.04), sy1 - rng.uniform(0.02, 0.1), z0 + tall),
                  Material.BOOK, _jitter(rng, rng.choice(CRATE_COLOURS + [(0.9, 0.88, 0.8)]), 0.25))
            x += thickness + 0.003
    b.new_group()
    b.box((sx0, sy0, 1.9), (sx1, sy1, 1.92), Material.WOOD, wood)

    # A cabinet and a plant in the east part, cardboard boxes in the west part.
    b.new_group()
    b.box((width - 0.5, 0.3, 0.0), (width - 0.02, 1.1, 1.0), Material.WOOD, (0.85, 0.85, 0.82))
    for z in (0.25, 0.55, 0.85):
        b.box((width - 0.52, 0.62, z), (width - 0.5, 0.78, z + 0.03), Material.METAL, (0.6, 0.6, 0.62))
    b.new_group()
    b.box((width - 0.55, depth - 1.0, 0.0), (width - 0.15, depth - 0.6, 0.35), Material.PAINT, (0.7, 0.35, 0.2))
    b.box((width - 0.6, depth - 1.05, 0.35), (width - 0.1, depth - 0.55, 1.3), Material.PLANT, (0.2, 0.5, 0.1))
    b.new_group()
    b.box((0.1, depth - 1.2, 0.0), (0.6, depth - 0.7, 0.4), Material.CARDBOARD, (0.62, 0.46, 0.28), 42)
    b.box((0.15, depth - 1.15, 0.4), (0.5, depth - 0.8, 0.65), Material.CARDBOARD, (0.6, 0.44, 0.27), 317)

    region = Region(1.0, 0.95, width - 1.0, depth - 0.95, z0=1.0, z1=1.8)
    b.reserve(region.x0 - 0.15, region.y0 - 0.15, region.x1 + 0.15, region.y1 + 0.15)
    margins = [(0.1, 0.1, width - 0.1, region.y0 - 0.1), (0.1, region.y1 + 0.1, width - 0.1, depth - 0.1)]
    _place_objects(b, spec.volatile_objects, margins, volatile=True, kinds=("cart",))
    b.decal(region.x0 + 0.3, region.y0 + 0.3, region.x1 - 0.3, region.y1 - 0.3, (0.6, 0.15, 0.12), kind=2)
    return b.build(spec.name, region, spec.max_depth_m)


LAYOUTS: dict[str, Callable[[SceneSpec, int], Scene]] = {"warehouse": build_warehouse, "room": build_room}


def build_scene(spec: SceneSpec, seed: int) -> Scene:
    """Build the scene ``spec`` describes (deterministic in ``seed``)."""
    try:
        builder = LAYOUTS[spec.layout]
    except KeyError:
        raise ValueError(f"unknown scene layout {spec.layout!r}; known: {sorted(LAYOUTS)}") from None
    return builder(spec, seed)
