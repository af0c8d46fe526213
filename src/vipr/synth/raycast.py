"""Vectorised ray casting against axis-aligned boxes (slab test), with one level of grouping.

A ray ``o + t·d`` hits the box ``[lo, hi]`` where the intervals ``(lo - o)/d`` … ``(hi - o)/d``
of the three axes overlap (Kay and Kajiya's slab test); the entry ``t`` is the largest of the
three near values and the axis that gives it is the face the ray enters through. Rays and boxes
are broadcast into ``(R, M)`` tensors. To keep that affordable, boxes come in groups (a rack bay,
a wall): rays are tested against a group's bounds first, and only those that enter it before
their current nearest hit are tested against its members. The caller can say which rays can
reach a group at all (the renderer uses each group's screen-space rectangle) and visit groups
nearest first, so that most rays never meet most groups.

Rays are float32 world coordinates; the caller scales ``d`` so that ``t`` is what it needs (the
renderer uses camera-z-normalised directions, so ``t`` is the z-depth).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["BoxIndex", "Hits", "slab_test", "entry_axis", "cast_rays"]


@dataclass(frozen=True)
class BoxIndex:
    """Bounds of each group of boxes and the indices of its members.

    Attributes:
        group_min, group_max: ``(C, 3)`` bounds of the C non-empty groups.
        members: C int64 tensors, the box indices of each group.
    """

    group_min: torch.Tensor
    group_max: torch.Tensor
    members: tuple[torch.Tensor, ...]

    @classmethod
    def from_groups(cls, box_min: torch.Tensor, box_max: torch.Tensor, group: torch.Tensor) -> "BoxIndex":
        """Index boxes ``(N, 3)`` by their group ids ``(N,)``."""
        members, lows, highs = [], [], []
        for value in torch.unique(group).tolist():
            index = (group == value).nonzero().squeeze(1)
            members.append(index)
            lows.append(box_min[index].amin(0))
            highs.append(box_max[index].amax(0))
        if not members:
            empty = torch.zeros(0, 3, dtype=box_min.dtype)
            return cls(empty, empty.clone(), ())
        return cls(torch.stack(lows), torch.stack(highs), tuple(members))


@dataclass(frozen=True)
class Hits:
    """Nearest hits of R rays.

    Attributes:
        t: ``(R,)`` ray parameter of the hit, ``inf`` where the ray hits nothing.
        box: ``(R,)`` int64 index of the box hit, -1 for none.
        axis: ``(R,)`` int64 axis of the face hit (0: x, 1: y, 2: z).
        sign: ``(R,)`` float32 outward normal of that face along ``axis`` (±1).
    """

    t: torch.Tensor
    box: torch.Tensor
    axis: torch.Tensor
    sign: torch.Tensor


def _safe_inverse(directions: torch.Tensor) -> torch.Tensor:
    # Components of exactly 0 would give 0·inf = nan in the slab test; a tiny non-zero value
    # gives huge but finite slab bounds, the same answer for every ray not on a slab plane.
    tiny = torch.where(directions >= 0, 1e-12, -1e-12).to(directions.dtype)
    return 1.0 / torch.where(directions.abs() < 1e-12, tiny, directions)


def slab_test(
    origins: torch.Tensor, inverse_directions: torch.Tensor, box_min: torch.Tensor, box_max: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Entry and exit parameters of R rays through M boxes.

    Args:
        origins: ``(R, 3)`` ray origins.
        inverse_directions: ``(R, 3)`` element-wise ``1 / d`` (see ``_safe_inverse``).
        box_min, box_max: ``(M, 3)``.

    Returns:
        ``t_near (R, M)`` and ``t_far (R, M)``. A ray hits a box in front of it where
        ``t_far >= t_near`` and ``t_near > 0``.
    """
    t_near = t_far = None
    # One axis at a time: (R, M) temporaries instead of (R, M, 3) ones, which is faster.
    for axis in range(3):
        low = (box_min[:, axis] - origins[:, axis, None]) * inverse_directions[:, axis, None]
        high = (box_max[:, axis] - origins[:, axis, None]) * inverse_directions[:, axis, None]
        near, far = torch.minimum(low, high), torch.maximum(low, high)
        t_near = near if t_near is None else torch.maximum(t_near, near)
        t_far = far if t_far is None else torch.minimum(t_far, far)
    return t_near, t_far


def entry_axis(
    origins: torch.Tensor, inverse_directions: torch.Tensor, box_min: torch.Tensor, box_max: torch.Tensor
) -> torch.Tensor:
    """The axis (0, 1, 2) of the face through which each of R rays enters its box, ``(R,)`` int64.

    All arguments are ``(R, 3)``: one box per ray. The entry face is the axis whose near slab
    parameter is the largest (the first such axis on a tie, at an edge).
    """
    low = (box_min - origins) * inverse_directions
    high = (box_max - origins) * inverse_directions
    return torch.minimum(low, high).argmax(dim=-1)


def cast_rays(
    origins: torch.Tensor,
    directions: torch.Tensor,
    box_min: torch.Tensor,
    box_max: torch.Tensor,
    index: BoxIndex,
    t_min: float = 1e-4,
    group_rays: list[torch.Tensor | None] | None = None,
    order: list[int] | None = None,
    chunk: int = 32768,
) -> Hits:
    """Nearest box hit of each ray ``origins + t·directions`` with ``t > t_min``.

    Args:
        origins, directions: ``(R, 3)`` float32.
        box_min, box_max: ``(N, 3)`` the boxes.
        index: the :class:`BoxIndex` of these boxes.
        t_min: hits nearer than this (and boxes containing the origin) are ignored.
        group_rays: optionally, per group of ``index``, the indices of the only rays that can
            hit it (a conservative superset, e.g. from the group's screen-space rectangle) or
            None for all rays; saves testing every ray against every group.
        order: the order to visit the groups in, nearest first (default: index order). Any
            order gives the same hits; a front-to-back one culls more.
        chunk: rays tested against one group at once; bounds the ``(chunk, members, 3)``
            temporaries.

    Returns:
        :class:`Hits` of the R rays.
    """
    if origins.shape != directions.shape or origins.dim() != 2 or origins.shape[-1] != 3:
        raise ValueError(
            f"origins and directions must both have shape (R, 3), got {tuple(origins.shape)} and "
            f"{tuple(directions.shape)}"
        )
    count = origins.shape[0]
    best_t = torch.full((count,), float("inf"), dtype=origins.dtype, device=origins.device)
    best_box = torch.full((count,), -1, dtype=torch.int64, device=origins.device)
    best_axis = torch.zeros(count, dtype=torch.int64, device=origins.device)
    inverse = _safe_inverse(directions)
    all_rays = torch.arange(count, device=origins.device)
    for group in order if order is not None else range(len(index.members)):
        rays = all_rays if group_rays is None or group_rays[group] is None else group_rays[group]
        for start in range(0, rays.numel(), chunk):
            _test_group(rays[start : start + chunk], group, origins, inverse, box_min, box_max, index, t_min,
                        best_t, best_box, best_axis)
    component = directions.gather(1, best_axis[:, None]).squeeze(1)
    sign = torch.where(component > 0, -1.0, 1.0).to(origins.dtype)
    return Hits(best_t, best_box, best_axis, sign)


def _test_group(rays, group, origins, inverse, box_min, box_max, index, t_min, best_t, best_box, best_axis) -> None:
    """Test ``rays`` against one group and update the nearest hits in place."""
    if rays.numel() == 0:
        return
    low, high = index.group_min[group : group + 1], index.group_max[group : group + 1]
    near, far = slab_test(origins[rays], inverse[rays], low, high)
    # A ray may start inside a group's bounds (a camera between the two racks of a bay group),
    # so the entry is clamped to 0; the group is skipped where it starts beyond the nearest hit.
    near, far = near[:, 0].clamp_min(0.0), far[:, 0]
    rays = rays[(far >= near) & (far > t_min) & (near < best_t[rays])]
    if rays.numel() == 0:
        return
    members = index.members[group]
    near, far = slab_test(origins[rays], inverse[rays], box_min[members], box_max[members])
    near = torch.where((far >= near) & (near > t_min), near, torch.full_like(near, float("inf")))
    nearest, which = near.min(dim=1)
    better = nearest < best_t[rays]
    rays, boxes = rays[better], members[which[better]]
    best_t[rays] = nearest[better]
    best_box[rays] = boxes
    best_axis[rays] = entry_axis(origins[rays], inverse[rays], box_min[boxes], box_max[boxes])
