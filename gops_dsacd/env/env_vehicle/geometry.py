"""Collision geometry (two-circle vehicle model) and straight-lane helpers, vectorised in numpy.

Each vehicle is covered by two equal circles whose centres sit at +/- d along its heading from the
vehicle centre; by default d = L/4 and r = sqrt((L/4)^2 + (W/2)^2), so each circle circumscribes
one half (L/2 x W) of the L x W rectangle (conservative: the rectangle lies inside the circles).

Contact convention (all functions here): a collision needs a *strict* overlap, distance < limit,
where limit = r_a + r_b + margin (vehicle/vehicle) or r + margin (circle/box).  Touching exactly at
the limit is NOT a collision; a positive margin enlarges the safety zone.  Vehicle/vehicle compares
squared distances, so an exactly representable touching case stays exact (no sqrt rounding); circle/box
compares the distance itself (the box's rotation rounds first), so a touching case there can fall either way
by one rounding.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

DEFAULT_LENGTH = 4.8  # m, passenger car
DEFAULT_WIDTH = 2.0  # m


def circle_params(length: float = DEFAULT_LENGTH, width: float = DEFAULT_WIDTH) -> tuple[float, float]:
    """(d, r): centre offset along the heading and circle radius of the two-circle model."""
    d = length / 4.0
    return d, float(np.sqrt(d * d + (width / 2.0) ** 2))


def circle_centres(pose: np.ndarray, length: float = DEFAULT_LENGTH, width: float = DEFAULT_WIDTH) -> np.ndarray:
    """pose [N, 3] = [x, y, phi] -> centres [N, 2 circles, 2 coords] (front circle first)."""
    pose = np.asarray(pose, dtype=np.float64)
    d, _ = circle_params(length, width)
    along = np.stack([np.cos(pose[..., 2]), np.sin(pose[..., 2])], axis=-1)  # [N, 2] unit heading
    xy = pose[..., None, :2]  # [N, 1, 2]
    signs = np.array([1.0, -1.0])[:, None]  # [2, 1]
    return xy + signs * d * along[..., None, :]


def vehicles_collide(a: np.ndarray, b: np.ndarray, margin: float = 0.0, length: float = DEFAULT_LENGTH,
                     width: float = DEFAULT_WIDTH, length_b: float | None = None,
                     width_b: float | None = None) -> np.ndarray:
    """Row-wise test of vehicle a[i] against b[i] (poses [N, 3]) -> bool [N].

    True when any of the 4 circle pairs has centre distance < r_a + r_b + margin (strict, see module doc).
    Vehicle b may have its own size (defaults to a's).  Broadcasts like numpy (e.g. a [1, 3], b [N, 3]).
    """
    lb = length if length_b is None else length_b
    wb = width if width_b is None else width_b
    ca = circle_centres(a, length, width)[..., :, None, :]  # [N, 2, 1, 2]
    cb = circle_centres(b, lb, wb)[..., None, :, :]  # [N, 1, 2, 2]
    limit = circle_params(length, width)[1] + circle_params(lb, wb)[1] + margin
    if limit < 0:  # the squared test below would flip: far vehicles would collide
        raise ValueError(f"margin={margin!r}: allowed: a number >= -(r_a + r_b) = {margin - limit:g}")
    d2 = np.sum((ca - cb) ** 2, axis=-1)  # [N, 2, 2]
    return np.any(d2 < limit * limit, axis=(-2, -1))


def circle_box_distance(centres: np.ndarray, box: Sequence[float]) -> np.ndarray:
    """Distance from points [..., 2] to a rotated rectangle box = (cx, cy, half_l, half_w, angle); 0 inside."""
    cx, cy, hl, hw, ang = (float(t) for t in box)
    p = np.asarray(centres, dtype=np.float64) - np.array([cx, cy])
    c, s = np.cos(ang), np.sin(ang)
    # Rotate into the box frame (by -angle): there the box is axis-aligned [-hl, hl] x [-hw, hw].
    px = c * p[..., 0] + s * p[..., 1]
    py = -s * p[..., 0] + c * p[..., 1]
    dx = np.maximum(np.abs(px) - hl, 0.0)  # excess beyond the faces, 0 when within the slab
    dy = np.maximum(np.abs(py) - hw, 0.0)
    return np.sqrt(dx * dx + dy * dy)


def vehicle_hits_box(pose: np.ndarray, box: Sequence[float], margin: float = 0.0, length: float = DEFAULT_LENGTH,
                     width: float = DEFAULT_WIDTH) -> np.ndarray:
    """pose [N, 3] against one static box (cx, cy, half_l, half_w, angle) -> bool [N].

    A circle hits when its centre-to-box distance < r + margin (strict); a centre inside the box has
    distance 0 and always hits.  angle = 0 gives an axis-aligned box.
    """
    _, r = circle_params(length, width)
    dist = circle_box_distance(circle_centres(pose, length, width), box)  # [N, 2]
    return np.any(dist < r + margin, axis=-1)


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap to (-pi, pi] (pi stays pi, -pi maps to pi)."""
    a = np.asarray(a, dtype=np.float64)
    out = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    out = np.where(out <= -np.pi, np.pi, out)  # np.mod can round up to 2 pi just above pi
    return np.where((a > -np.pi) & (a <= np.pi), a, out)  # in range: unchanged (the formula moved it by 4e-16)


def lateral_error_to_line(xy: np.ndarray, point: Sequence[float] = (0.0, 0.0), heading: float = 0.0) -> np.ndarray:
    """Signed distance of points [N, 2] to the straight line through `point` with direction `heading`.

    Positive = left of the line (looking along `heading`), matching a positive y for a road along +x.
    """
    p = np.asarray(xy, dtype=np.float64) - np.asarray(point, dtype=np.float64)
    return -np.sin(heading) * p[..., 0] + np.cos(heading) * p[..., 1]


def heading_error(phi: np.ndarray | float, heading: float = 0.0) -> np.ndarray:
    """Vehicle heading minus the line heading, wrapped to (-pi, pi] (positive = pointing left of the road)."""
    return wrap_angle(np.asarray(phi, dtype=np.float64) - heading)
