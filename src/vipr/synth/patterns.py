"""Procedural pattern primitives: integer hashing, value noise, stripes and printed digits.

Every function is a pure function of its tensor arguments (a point, a seed), so a surface point
gets the same colour from every camera and every frame: the renderer has no view-dependent term
and warping one frame into another with exact depth reproduces it (see render.py).
Coordinates are float32 metres (or metres × frequency); seeds are int64 tensors or ints.
"""

from __future__ import annotations

import torch

__all__ = [
    "hash_uniform",
    "value_noise",
    "fractal_noise",
    "stripes",
    "box_mask",
    "digits_mask",
]

_MASK32 = 0xFFFFFFFF

# Seven-segment digits, segments (a, b, c, d, e, f, g): a top, b upper right, c lower right,
# d bottom, e lower left, f upper left, g middle.
_SEGMENTS = torch.tensor(
    [
        [1, 1, 1, 1, 1, 1, 0],  # 0
        [0, 1, 1, 0, 0, 0, 0],  # 1
        [1, 1, 0, 1, 1, 0, 1],  # 2
        [1, 1, 1, 1, 0, 0, 1],  # 3
        [0, 1, 1, 0, 0, 1, 1],  # 4
        [1, 0, 1, 1, 0, 1, 1],  # 5
        [1, 0, 1, 1, 1, 1, 1],  # 6
        [1, 1, 1, 0, 0, 0, 0],  # 7
        [1, 1, 1, 1, 1, 1, 1],  # 8
        [1, 1, 1, 1, 0, 1, 1],  # 9
    ],
    dtype=torch.bool,
)


def _mix(h: torch.Tensor) -> torch.Tensor:
    # One round of a 32-bit multiply-xorshift finaliser: enough to decorrelate neighbouring
    # lattice points for textures; every product stays below 2^63 in int64.
    h = ((h >> 16) ^ h) * 0x45D9F3B & _MASK32
    return (h >> 15) ^ h


def hash_uniform(
    ix: torch.Tensor, iy: torch.Tensor, iz: torch.Tensor, seed: torch.Tensor | int
) -> torch.Tensor:
    """Pseudo-random values in ``[0, 1)`` for integer lattice points, shape of the broadcast inputs.

    ``ix, iy, iz`` are int64 tensors (lattice coordinates, ``|i| < 2^20``); ``seed`` an int or an
    int64 tensor (``0 ≤ seed < 2^31``) that selects an independent pattern per surface.
    """
    seed = torch.as_tensor(seed, dtype=torch.int64) & 0x7FFFFFFF
    h = (ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791) ^ (seed * 2654435761)
    h = _mix(h & _MASK32)
    return h.to(torch.float32) * (1.0 / 4294967296.0)


def value_noise(points: torch.Tensor, seed: torch.Tensor | int) -> torch.Tensor:
    """Smooth value noise in ``[0, 1]`` of points ``(P, D)``, D = 2 or 3 (lattice spacing 1), ``(P,)``.

    Random values on the integer lattice, blended with a smoothstep so the noise is continuous
    with a continuous gradient; scale the points to set the feature size. Surfaces use D = 2 on
    their in-plane coordinates (half the cost of D = 3).
    """
    dimensions = points.shape[-1]
    if dimensions not in (2, 3):
        raise ValueError(f"points must have shape (P, 2) or (P, 3), got {tuple(points.shape)}")
    base = torch.floor(points)
    fraction = points - base
    weight = fraction * fraction * (3.0 - 2.0 * fraction)
    index = base.to(torch.int64)
    zero = torch.zeros_like(index[:, 0])
    result = torch.zeros(points.shape[0], dtype=points.dtype, device=points.device)
    for corner in range(2**dimensions):
        offsets = [(corner >> k) & 1 for k in range(dimensions)]
        w = torch.ones_like(result)
        for k, offset in enumerate(offsets):
            w = w * (weight[:, k] if offset else 1.0 - weight[:, k])
        iz = index[:, 2] + offsets[2] if dimensions == 3 else zero
        result = result + w * hash_uniform(index[:, 0] + offsets[0], index[:, 1] + offsets[1], iz, seed)
    return result


def fractal_noise(
    points: torch.Tensor, seed: torch.Tensor | int, feature_m: float, octaves: int = 3
) -> torch.Tensor:
    """Sum of ``octaves`` value noises (each half the size and amplitude), in ``[0, 1]``, ``(P,)``.

    ``points`` is ``(P, 2)`` or ``(P, 3)`` metres; ``feature_m`` the lattice spacing of the
    coarsest octave. Fine octaves are kept few and not much smaller than a pixel's footprint, so
    textures do not alias into flicker that would mislead optical flow.
    """
    total = torch.zeros(points.shape[0], dtype=points.dtype, device=points.device)
    amplitude, norm = 1.0, 0.0
    scale = 1.0 / feature_m
    for octave in range(octaves):
        total = total + amplitude * value_noise(points * scale, torch.as_tensor(seed) + 7919 * octave)
        norm += amplitude
        amplitude *= 0.5
        scale *= 2.0
    return total / norm


def stripes(coordinate: torch.Tensor, period: float, duty: float = 0.5, phase: float = 0.0) -> torch.Tensor:
    """Boolean stripes along a coordinate: true on the first ``duty`` fraction of each period."""
    return torch.remainder(coordinate / period + phase, 1.0) < duty


def box_mask(a: torch.Tensor, b: torch.Tensor, a0, b0, a1, b1) -> torch.Tensor:
    """Whether ``(a, b)`` lies in the rectangle ``[a0, a1] × [b0, b1]`` (bounds broadcast)."""
    return (a >= a0) & (a <= a1) & (b >= b0) & (b <= b1)


def digits_mask(a: torch.Tensor, b: torch.Tensor, number: torch.Tensor, digits: int) -> torch.Tensor:
    """Ink of a printed number in seven-segment style, shape of ``a``.

    Args:
        a: horizontal label coordinate in ``[0, 1]`` (left to right as the viewer reads it).
        b: vertical label coordinate in ``[0, 1]`` (top to bottom).
        number: int64 per point, the number printed (its last ``digits`` decimal digits, zero
            padded; negative prints nothing).
        digits: number of digit cells across the label.
    """
    x = a * digits
    cell = torch.floor(x).clamp(0, digits - 1)
    inside_label = (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1) & (number >= 0)
    powers = torch.tensor([10 ** (digits - 1 - i) for i in range(digits)], dtype=torch.int64, device=a.device)
    digit = torch.div(number.clamp_min(0), powers[cell.to(torch.int64)], rounding_mode="floor") % 10
    # Coordinates inside the glyph box of the cell: margins of 20 % left/right and 10 % top/bottom.
    gx = (x - cell - 0.2) / 0.6
    gy = (b - 0.1) / 0.8
    thick_x, thick_y = 0.22, 0.13
    in_glyph = (gx >= 0) & (gx <= 1) & (gy >= 0) & (gy <= 1)
    upper, lower = gy <= 0.5, gy >= 0.5
    left, right = gx <= thick_x, gx >= 1 - thick_x
    segment_shapes = (
        gy <= thick_y,  # a
        right & upper,  # b
        right & lower,  # c
        gy >= 1 - thick_y,  # d
        left & lower,  # e
        left & upper,  # f
        (gy - 0.5).abs() <= thick_y / 2,  # g
    )
    lit = _SEGMENTS.to(a.device)[digit]  # (P, 7)
    ink = torch.zeros_like(in_glyph)
    for index, shape in enumerate(segment_shapes):
        ink = ink | (shape & lit[..., index])
    return ink & in_glyph & inside_label
