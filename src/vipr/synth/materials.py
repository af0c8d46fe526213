"""Surface materials: an albedo for every surface point, and the (view-independent) lighting.

Each material is a pure function of the 3D surface point, the face it lies on and the attributes
of its box (base colour, printed number, pattern seed): no term depends on the viewing direction,
so the same point has the same colour in every frame and warping with exact depth reproduces a
frame (render.py). Lighting is also a function of the point and the face normal only: ceiling
lamps and windows as point-like sources with a smooth fall-off, and a fixed directional term per
face orientation so that box faces stay distinguishable.

Shapes: ``P`` surface points; ``points (P, 3)`` float32 world metres (z up), ``axis (P,)`` int64
(0, 1, 2: the face normal is ±x, ±y or ±z), ``sign (P,)`` float32 ±1 (outward normal direction).
"""

from __future__ import annotations

from enum import IntEnum

import torch

from vipr.synth.patterns import box_mask, digits_mask, fractal_noise, hash_uniform, stripes, value_noise

# The two world axes spanning a face with normal along axis 0, 1, 2.
_PLANE_AXES = torch.tensor([[1, 2], [0, 2], [0, 1]])

__all__ = ["Material", "FaceCoordinates", "albedo", "illumination", "sky_colour"]


class Material(IntEnum):
    """Material ids stored per box in :class:`vipr.synth.scene.Scene`."""

    FLOOR = 0
    CEILING = 1
    LAMP = 2
    WALL_PLAIN = 3
    WALL_CORRUGATED = 4
    WALL_BLOCKS = 5
    WALL_DOOR = 6
    WALL_WINDOWS = 7
    UPRIGHT = 8
    BEAM = 9
    DECK = 10
    CARDBOARD = 11
    CRATE = 12
    WRAPPED = 13
    PILLAR = 14
    PALLET = 15
    WOOD = 16
    METAL = 17
    PARQUET = 18
    PAINT = 19
    POSTER = 20
    SCREEN = 21
    BOOK = 22
    PLANT = 23
    SIGN = 24


class FaceCoordinates:
    """Metric coordinates of points on box faces, as a viewer facing the face reads them.

    ``a`` runs left to right and ``b`` top to bottom, both in metres from the face's top-left
    corner; ``width`` and ``height`` are the face's extents, ``vertical`` whether it is a wall-like
    face. Horizontal faces (axis 2) use ``a = x - x0`` and ``b = y1 - y``. All ``(P,)``.
    """

    def __init__(self, points: torch.Tensor, axis: torch.Tensor, sign: torch.Tensor,
                 box_min: torch.Tensor, box_max: torch.Tensor) -> None:
        x, y, z = points.unbind(-1)
        x0, y0, z0 = box_min.unbind(-1)
        x1, y1, z1 = box_max.unbind(-1)
        positive = sign > 0
        # A viewer looking at a face with normal -y faces +y and has +x on the right, so a = x;
        # for +y, a = -x; for +x, a = y; for -x, a = -y (camera right = forward × down).
        a_y_face = torch.where(positive, x1 - x, x - x0)
        a_x_face = torch.where(positive, y - y0, y1 - y)
        vertical = axis < 2
        self.a = torch.where(axis == 0, a_x_face, torch.where(axis == 1, a_y_face, x - x0))
        self.b = torch.where(vertical, z1 - z, y1 - y)
        self.width = torch.where(axis == 0, y1 - y0, x1 - x0)
        self.height = torch.where(vertical, z1 - z0, y1 - y0)
        self.vertical = vertical


def _mix(base: torch.Tensor, paint: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``paint`` where ``mask`` else ``base``; ``paint`` is ``(3,)`` or ``(P, 3)``."""
    paint = paint.expand_as(base) if paint.dim() == 1 else paint
    return torch.where(mask[:, None], paint, base)


def _rgb(r: float, g: float, b: float, like: torch.Tensor) -> torch.Tensor:
    return torch.tensor([r, g, b], dtype=like.dtype, device=like.device)


class _Surface:
    """The attributes of one material's surface points, gathered once for its texture function."""

    def __init__(self, scene, points, axis, sign, box) -> None:
        self.points = points
        self.axis = axis
        self.sign = sign
        self.colour = scene.colour[box]
        self.number = scene.number[box]
        self.seed = scene.pattern_seed[box]
        self.face = FaceCoordinates(points, axis, sign, scene.box_min[box], scene.box_max[box])
        self.box_min = scene.box_min[box]
        self.box_max = scene.box_max[box]
        self.plane_axes = _PLANE_AXES.to(points.device)[axis]
        self.plane = points.gather(1, self.plane_axes)
        self.scene = scene

    def noise(self, feature_m: float, offset: int = 0, octaves: int = 1, stretch=None) -> torch.Tensor:
        """2D fractal noise on the face's plane, ``(P,)`` in ``[0, 1]``.

        ``stretch`` multiplies the feature size along the world x, y, z axes (a tuple, or a
        ``(P, 3)`` tensor), for grain and streaks.
        """
        coords = self.plane
        if stretch is not None:
            stretch = torch.as_tensor(stretch, dtype=coords.dtype, device=coords.device).expand(coords.shape[0], 3)
            coords = coords / stretch.gather(1, self.plane_axes)
        return fractal_noise(coords, self.seed + offset, feature_m, octaves)


def _floor(s: _Surface) -> torch.Tensor:
    p = s.points
    coarse = s.noise(1.5, octaves=3)
    fine = s.noise(0.12, offset=17)
    shade = 0.78 + 0.35 * (coarse - 0.5) + 0.08 * (fine - 0.5)
    # Tyre marks and stains: a thresholded low-frequency noise, darker.
    stain = s.noise(2.5, offset=3, octaves=2)
    shade = shade * torch.where(stain > 0.62, 0.8, 1.0)
    colour = s.colour * shade[:, None]
    # Concrete slab joints every 6 m, 4 cm wide.
    joints = (torch.remainder(p[:, 0], 6.0) < 0.04) | (torch.remainder(p[:, 1], 6.0) < 0.04)
    colour = _mix(colour, colour * 0.55, joints)
    return _paint_decals(s, colour)


def _paint_decals(s: _Surface, colour: torch.Tensor) -> torch.Tensor:
    """Floor markings of the scene (paper §4.1: a marked industrial floor): lines, hatching, numbers."""
    scene = s.scene
    if scene.decals.shape[0] == 0:
        return colour
    x, y = s.points[:, 0], s.points[:, 1]
    x0, y0, x1, y1 = scene.decals.unbind(-1)
    inside = (x[:, None] >= x0) & (x[:, None] <= x1) & (y[:, None] >= y0) & (y[:, None] <= y1)  # (P, M)
    # Only the (point, decal) pairs that overlap are shaded: most floor points lie in no decal.
    point, decal = inside.nonzero().unbind(1)
    px, py = x[point], y[point]
    kind = scene.decal_kind[decal]
    # Hatching: 45° stripes, 0.8 m period, painted half of the time.
    hatch = torch.remainder((px + py) / 0.8, 1.0) < 0.5
    # Numbers: seven-segment digits filling the decal rectangle, read from the south.
    a = (px - x0[decal]) / (x1[decal] - x0[decal])
    b = (y1[decal] - py) / (y1[decal] - y0[decal])
    ink = digits_mask(a, b, scene.decal_number[decal], digits=2)
    painted = (kind == 0) | ((kind == 1) & ink) | ((kind == 2) & hatch)
    # The last decal listed wins where several overlap.
    top = torch.full((x.shape[0],), -1, dtype=torch.int64, device=x.device)
    top = top.scatter_reduce(0, point[painted], decal[painted], reduce="amax")
    hit = top >= 0
    paint = scene.decal_colour[top.clamp_min(0)]
    wear = 0.85 + 0.15 * s.noise(0.2, offset=99)
    return torch.where(hit[:, None], paint * wear[:, None], colour)


def _ceiling(s: _Surface) -> torch.Tensor:
    ribs = 0.8 + 0.2 * torch.cos(s.points[:, 0] * (2 * torch.pi / 0.6))
    beams = torch.where(torch.remainder(s.points[:, 1], 5.0) < 0.3, 0.6, 1.0)
    noise = 0.9 + 0.2 * s.noise(0.8)
    return s.colour * (ribs * beams * noise)[:, None]


def _lamp(s: _Surface) -> torch.Tensor:
    return s.colour


def _plain(s: _Surface) -> torch.Tensor:
    # The paper's blank white and dark black walls: no texture at all, on purpose (§4.1).
    return s.colour


def _corrugated(s: _Surface) -> torch.Tensor:
    f = s.face
    ribs = 0.82 + 0.18 * torch.cos(f.a * (2 * torch.pi / 0.5))
    dirt = 1.0 - 0.25 * torch.clamp(1.0 - (f.height - f.b) / 1.0, 0.0, 1.0) * s.noise(0.5)
    noise = 0.92 + 0.16 * s.noise(1.0, offset=5, octaves=2)
    return s.colour * (ribs * dirt * noise)[:, None]


def _blocks(s: _Surface) -> torch.Tensor:
    f = s.face
    row = torch.floor(f.b / 0.3)
    shifted = f.a + 0.3 * torch.remainder(row, 2.0)
    column = torch.floor(shifted / 0.6)
    tone = hash_uniform(row.to(torch.int64), column.to(torch.int64), torch.zeros_like(row, dtype=torch.int64), s.seed)
    mortar = (torch.remainder(f.b, 0.3) < 0.03) | (torch.remainder(shifted, 0.6) < 0.03)
    colour = s.colour * (0.85 + 0.25 * tone)[:, None]
    return _mix(colour, s.colour * 0.6, mortar)


def _door(s: _Surface) -> torch.Tensor:
    f = s.face
    wall = s.colour * (0.95 + 0.1 * s.noise(0.6))[:, None]
    door_width = torch.clamp(f.width - 1.0, max=3.2)
    left = (f.width - door_width) / 2
    door_top = f.height - torch.clamp(f.height - 0.5, max=3.6)
    in_door = box_mask(f.a, f.b, left, door_top, left + door_width, f.height)
    slats = 0.75 + 0.25 * torch.cos(f.b * (2 * torch.pi / 0.25))
    door = _rgb(0.55, 0.58, 0.62, wall) * slats[:, None]
    colour = _mix(wall, door, in_door)
    # Yellow-black warning frame, 15 cm wide, around the door.
    frame = box_mask(f.a, f.b, left - 0.15, door_top - 0.15, left + door_width + 0.15, f.height) & ~in_door
    warning = stripes(f.a + f.b, 0.3)
    frame_colour = torch.where(warning[:, None], _rgb(0.9, 0.75, 0.1, wall), _rgb(0.08, 0.08, 0.08, wall))
    return torch.where(frame[:, None], frame_colour, colour)


def _windows(s: _Surface) -> tuple[torch.Tensor, torch.Tensor]:
    f = s.face
    wall = s.colour * (0.93 + 0.12 * s.noise(0.7))[:, None]
    height_from_floor = f.height - f.b
    band = (height_from_floor > 2.6) & (height_from_floor < 4.2)
    pane = torch.remainder(f.a, 1.5) > 0.25
    glass = band & pane
    sky = _rgb(0.82, 0.9, 1.0, wall) * (0.9 + 0.1 * s.noise(2.0, offset=1))[:, None]
    return _mix(wall, sky, glass), glass


def _upright(s: _Surface) -> torch.Tensor:
    f = s.face
    z = s.points[:, 2]
    holes = (torch.remainder(z, 0.2) < 0.07) & (f.a > 0.3 * f.width) & (f.a < 0.7 * f.width) & f.vertical
    colour = _mix(s.colour, s.colour * 0.25, holes)
    guard = (z < 0.4) & stripes(z + f.a, 0.16)
    return _mix(colour, _rgb(0.95, 0.8, 0.1, colour), guard)


def _beam(s: _Surface) -> torch.Tensor:
    f = s.face
    centre = f.width / 2
    label = box_mask(f.a, f.b, centre - 0.18, 0.015, centre + 0.18, f.height - 0.015) & f.vertical
    colour = _mix(s.colour, _rgb(0.95, 0.95, 0.92, s.colour), label)
    a = (f.a - (centre - 0.18)) / 0.36
    b = (f.b - 0.015) / (f.height - 0.03)
    ink = label & digits_mask(a, b, s.number, digits=3)
    return _mix(colour, _rgb(0.05, 0.05, 0.05, colour), ink)


def _deck(s: _Surface) -> torch.Tensor:
    mesh = stripes(s.points[:, 0], 0.2, 0.3) | stripes(s.points[:, 1], 0.2, 0.3)
    return s.colour * torch.where(mesh, 1.0, 0.7)[:, None]


def _label(s: _Surface, colour: torch.Tensor, width_m: float, height_m: float, digits: int,
           left_fraction: float, top_fraction: float) -> torch.Tensor:
    """A white label with a printed number on the vertical faces of goods (paper §4.1: racks with goods)."""
    f = s.face
    left = f.width * left_fraction
    top = f.height * top_fraction
    in_label = box_mask(f.a, f.b, left, top, left + width_m, top + height_m) & f.vertical
    in_label = in_label & (left + width_m < f.width) & (top + height_m < f.height)
    colour = _mix(colour, _rgb(0.96, 0.96, 0.94, colour), in_label)
    ink = in_label & digits_mask((f.a - left) / width_m, (f.b - top) / height_m, s.number, digits)
    return _mix(colour, _rgb(0.05, 0.05, 0.08, colour), ink)


def _cardboard(s: _Surface) -> torch.Tensor:
    f = s.face
    shade = 0.88 + 0.2 * s.noise(0.4, octaves=2)
    colour = s.colour * shade[:, None]
    # Packing tape down the middle of every face, lighter and glossier than the board.
    tape = (f.a - f.width / 2).abs() < 0.035
    colour = _mix(colour, s.colour * 1.25, tape)
    # A printed logo block whose colour and place depend on the box.
    hue = hash_uniform(s.seed, s.seed + 1, s.seed + 2, 5)
    logo_colour = torch.stack((hue, 1.0 - hue, 0.4 + 0.5 * hash_uniform(s.seed, s.seed, s.seed, 6)), dim=-1) * 0.8
    logo = box_mask(f.a, f.b, f.width * 0.6, f.height * 0.55, f.width * 0.9, f.height * 0.85) & f.vertical
    colour = torch.where(logo[:, None], logo_colour, colour)
    return _label(s, colour, 0.24, 0.12, 3, 0.1, 0.15)


def _crate(s: _Surface) -> torch.Tensor:
    f = s.face
    ribs = 0.8 + 0.2 * torch.cos(f.b * (2 * torch.pi / 0.1))
    colour = s.colour * torch.where(f.vertical, ribs, 1.0)[:, None]
    handle = box_mask(f.a, f.b, f.width * 0.35, 0.04, f.width * 0.65, 0.1) & f.vertical
    colour = _mix(colour, colour * 0.2, handle)
    return _label(s, colour, 0.16, 0.08, 2, 0.2, 0.35)


def _wrapped(s: _Surface) -> torch.Tensor:
    f = s.face
    film = 0.85 + 0.2 * s.noise(1.0, stretch=(0.33, 0.33, 2.0))  # vertical streaks
    colour = s.colour * film[:, None]
    # The pallet under the goods: 14 cm of wood with two dark fork openings per face.
    pallet = (f.height - f.b < 0.14) & f.vertical
    opening = pallet & (f.height - f.b > 0.03) & (f.height - f.b < 0.11) & (
        box_mask(f.a, f.b, f.width * 0.12, 0.0, f.width * 0.38, 99.0) | box_mask(f.a, f.b, f.width * 0.62, 0.0, f.width * 0.88, 99.0)
    )
    colour = _mix(colour, _rgb(0.62, 0.48, 0.3, colour), pallet)
    colour = _mix(colour, _rgb(0.1, 0.08, 0.05, colour), opening)
    return _label(s, colour, 0.3, 0.15, 4, 0.35, 0.3)


def _pillar(s: _Surface) -> torch.Tensor:
    f = s.face
    z = s.points[:, 2]
    colour = s.colour * (0.85 + 0.3 * s.noise(0.6, octaves=2))[:, None]
    warning = (z < 1.2) & f.vertical
    stripe = stripes(f.a + z, 0.35)
    warning_colour = torch.where(stripe[:, None], _rgb(0.92, 0.75, 0.08, colour), _rgb(0.06, 0.06, 0.06, colour))
    colour = torch.where(warning[:, None], warning_colour, colour)
    # The pillar's number on every face, 2.2-2.7 m above the floor.
    sign_top = f.height - 2.7
    in_sign = box_mask(f.a, f.b, 0.05, sign_top, f.width - 0.05, sign_top + 0.5) & f.vertical
    colour = _mix(colour, _rgb(0.97, 0.97, 0.97, colour), in_sign)
    ink = in_sign & digits_mask((f.a - 0.05) / (f.width - 0.1), (f.b - sign_top) / 0.5, s.number, 2)
    return _mix(colour, _rgb(0.7, 0.05, 0.05, colour), ink)


def _wood_grain(s: _Surface, feature: float) -> torch.Tensor:
    # Grain stretched along the box's longest horizontal axis.
    extent = s.box_max - s.box_min
    along_x = extent[:, 0] >= extent[:, 1]
    device = s.points.device
    along = torch.where(along_x[:, None], torch.tensor([0.6, feature, feature], device=device),
                        torch.tensor([feature, 0.6, feature], device=device))
    return 0.8 + 0.3 * s.noise(1.0, stretch=along)


def _pallet(s: _Surface) -> torch.Tensor:
    f = s.face
    colour = s.colour * _wood_grain(s, 0.03)[:, None]
    openings = f.vertical & (f.b > f.height * 0.25) & (f.b < f.height * 0.8) & (
        box_mask(f.a, f.b, f.width * 0.1, 0.0, f.width * 0.4, 99.0) | box_mask(f.a, f.b, f.width * 0.6, 0.0, f.width * 0.9, 99.0)
    )
    return _mix(colour, colour * 0.15, openings)


def _wood(s: _Surface) -> torch.Tensor:
    return s.colour * _wood_grain(s, 0.02)[:, None]


def _metal(s: _Surface) -> torch.Tensor:
    return s.colour * (0.88 + 0.24 * s.noise(0.3, octaves=2))[:, None]


def _parquet(s: _Surface) -> torch.Tensor:
    x, y = s.points[:, 0], s.points[:, 1]
    plank = torch.floor(y / 0.14)
    shifted = x + 0.37 * plank
    piece = torch.floor(shifted / 0.9)
    tone = hash_uniform(plank.to(torch.int64), piece.to(torch.int64), torch.zeros_like(plank, dtype=torch.int64), s.seed)
    grain = 0.9 + 0.15 * s.noise(1.0, offset=1, stretch=(0.3, 0.01, 1.0))
    colour = s.colour * ((0.8 + 0.35 * tone) * grain)[:, None]
    seam = (torch.remainder(y, 0.14) < 0.01) | (torch.remainder(shifted, 0.9) < 0.01)
    return _paint_decals(s, _mix(colour, colour * 0.5, seam))  # a rug is a decal


def _paint(s: _Surface) -> torch.Tensor:
    # Painted plaster: a visible blotchy texture, so that walls carry some optical flow.
    return s.colour * (0.88 + 0.2 * s.noise(0.25, octaves=3))[:, None]


def _poster(s: _Surface) -> torch.Tensor:
    f = s.face
    # A grid of colour blocks (a chart or photo), then a big number in the lower half.
    cell_a = torch.floor(f.a / 0.12).to(torch.int64)
    cell_b = torch.floor(f.b / 0.12).to(torch.int64)
    r = hash_uniform(cell_a, cell_b, s.seed, 1)
    g = hash_uniform(cell_a, cell_b, s.seed, 2)
    b = hash_uniform(cell_a, cell_b, s.seed, 3)
    blocks = torch.stack((r, g, b), -1) * 0.8 + 0.1
    colour = 0.5 * blocks + 0.5 * s.colour
    margin = ~box_mask(f.a, f.b, 0.04, 0.04, f.width - 0.04, f.height - 0.04)
    colour = _mix(colour, _rgb(0.95, 0.95, 0.95, colour), margin)
    lower = box_mask(f.a, f.b, 0.1, f.height * 0.55, f.width - 0.1, f.height - 0.08)
    colour = _mix(colour, _rgb(0.96, 0.96, 0.9, colour), lower)
    ink = lower & digits_mask((f.a - 0.1) / (f.width - 0.2), (f.b - f.height * 0.55) / (f.height * 0.45 - 0.08), s.number, 2)
    return _mix(colour, _rgb(0.1, 0.1, 0.12, colour), ink)


def _sign(s: _Surface) -> torch.Tensor:
    """A big coloured board with a white border and a white number: a landmark seen from afar."""
    f = s.face
    border = ~box_mask(f.a, f.b, 0.06, 0.06, f.width - 0.06, f.height - 0.06)
    colour = _mix(s.colour.clone(), _rgb(0.95, 0.95, 0.95, s.colour), border)
    left, top = f.width * 0.2, f.height * 0.15
    ink = digits_mask((f.a - left) / (f.width * 0.6), (f.b - top) / (f.height * 0.7), s.number, 2)
    return _mix(colour, _rgb(0.97, 0.97, 0.97, colour), ink & f.vertical)


def _screen(s: _Surface) -> torch.Tensor:
    return s.colour


def _book(s: _Surface) -> torch.Tensor:
    f = s.face
    bands = (((f.b / f.height - 0.15).abs() < 0.04) | ((f.b / f.height - 0.85).abs() < 0.04)) & f.vertical
    colour = s.colour * (0.9 + 0.15 * s.noise(0.05))[:, None]
    return _mix(colour, _rgb(0.9, 0.8, 0.3, colour), bands)


def _plant(s: _Surface) -> torch.Tensor:
    leaves = s.noise(0.08, octaves=2)
    dark, light = _rgb(0.1, 0.3, 0.08, s.colour), _rgb(0.3, 0.6, 0.15, s.colour)
    return _mix(dark.expand_as(s.colour).clone(), light, leaves > 0.5)


_TEXTURES = {
    Material.FLOOR: _floor,
    Material.CEILING: _ceiling,
    Material.LAMP: _lamp,
    Material.WALL_PLAIN: _plain,
    Material.WALL_CORRUGATED: _corrugated,
    Material.WALL_BLOCKS: _blocks,
    Material.WALL_DOOR: _door,
    Material.UPRIGHT: _upright,
    Material.BEAM: _beam,
    Material.DECK: _deck,
    Material.CARDBOARD: _cardboard,
    Material.CRATE: _crate,
    Material.WRAPPED: _wrapped,
    Material.PILLAR: _pillar,
    Material.PALLET: _pallet,
    Material.WOOD: _wood,
    Material.METAL: _metal,
    Material.PARQUET: _parquet,
    Material.PAINT: _paint,
    Material.POSTER: _poster,
    Material.SCREEN: _screen,
    Material.BOOK: _book,
    Material.PLANT: _plant,
    Material.SIGN: _sign,
}

# Materials that emit light: drawn at their albedo, no lighting applied.
_EMISSIVE = {Material.LAMP}


def albedo(scene, points: torch.Tensor, axis: torch.Tensor, sign: torch.Tensor,
           box: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Albedo of surface points and whether each one emits light (is drawn unlit).

    Args:
        scene: the :class:`vipr.synth.scene.Scene` the boxes belong to.
        points: ``(P, 3)`` hit points; ``axis (P,)``, ``sign (P,)`` their face; ``box (P,)`` int64
            the box index (all valid).

    Returns:
        ``rgb (P, 3)`` float32 in ``[0, 1]`` and ``unlit (P,)`` bool.
    """
    rgb = torch.zeros(points.shape[0], 3, dtype=points.dtype, device=points.device)
    unlit = torch.zeros(points.shape[0], dtype=torch.bool, device=points.device)
    material = scene.material[box]
    for value in torch.unique(material).tolist():
        select = (material == value).nonzero().squeeze(1)
        surface = _Surface(scene, points[select], axis[select], sign[select], box[select])
        if value == Material.WALL_WINDOWS:
            colour, glass = _windows(surface)
            unlit[select] = glass
        else:
            colour = _TEXTURES[Material(value)](surface)
            if value in _EMISSIVE:
                unlit[select] = True
        rgb[select] = colour.clamp(0.0, 1.0)
    return rgb, unlit


def illumination(scene, points: torch.Tensor, axis: torch.Tensor, sign: torch.Tensor) -> torch.Tensor:
    """Irradiance factor of surface points, ``(P,)``, about 0.3 (dim, facing away) to 1.3 (under a lamp).

    Sum of a fixed directional term per face orientation (sky light from above and one side) and
    point lights (ceiling lamps, windows) with an inverse-square-like fall-off
    ``1 / (1 + d²/r²)``; no shadows and no viewing direction, so it is a pure function of the
    point and its face.
    """
    # Faces are axis-aligned, so n·x is sign · x[axis].
    direction = torch.tensor([0.3, 0.5, 0.81], dtype=points.dtype, device=points.device)
    directional = 0.7 + 0.3 * sign * direction[axis]
    lights = scene.lights  # (L, 4): x, y, z, radius
    if lights.shape[0] == 0:
        return directional
    # (P, L) tensors one axis at a time: cheaper than (P, L, 3) offsets.
    distance2 = torch.zeros(points.shape[0], lights.shape[0], dtype=points.dtype, device=points.device)
    for index in range(3):
        distance2 = distance2 + (points[:, index, None] - lights[None, :, index]) ** 2
    # Faces turned away from a light get less of it: a soft cosine term on the normal.
    along_normal = (points.gather(1, axis[:, None]) - lights[:, :3].T[axis]) * sign[:, None]  # (P, L)
    facing = (-along_normal / distance2.sqrt().clamp_min(1e-3)).clamp_min(0.0)
    radius2 = lights[None, :, 3] ** 2
    pools = ((0.35 + 0.65 * facing) / (1.0 + distance2 / radius2)).sum(-1)
    return directional * (0.55 + 0.6 * pools.clamp(max=1.2))


def sky_colour(directions: torch.Tensor) -> torch.Tensor:
    """Colour of rays that leave the scene (skylights), ``(R, 3)`` from directions ``(R, 3)``.

    A function of the direction only: points at infinity do not move under translation.
    """
    unit = directions / directions.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    clouds = value_noise(unit * 4.0, 12345)
    base = torch.tensor([0.72, 0.84, 1.0], dtype=directions.dtype, device=directions.device)
    return (base[None] * (0.85 + 0.15 * clouds[:, None])).clamp(0.0, 1.0)
