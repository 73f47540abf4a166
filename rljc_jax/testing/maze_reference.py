"""Plain NumPy oracle of the maze rules (loops, float32 arithmetic), for tests and benchmarks.

Implements exactly the rules of ``rljc_jax.envs.maze`` (see its module docstring), one move at a
time, with Python loops over walls and exits.
"""

from __future__ import annotations

import math

import numpy as np

F32 = np.float32


def orient(a, b, c) -> int:
    """Sign of (b - a) x (c - a) in float32 arithmetic."""
    cross = (F32(b[0]) - F32(a[0])) * (F32(c[1]) - F32(a[1])) - (F32(b[1]) - F32(a[1])) * (
        F32(c[0]) - F32(a[0])
    )
    return int(np.sign(cross))


def within(a, b, c) -> bool:
    """``c`` in the closed bounding box of ``a``, ``b``."""
    return bool(
        min(a[0], b[0]) <= c[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= c[1] <= max(a[1], b[1])
    )


def segments_intersect(p, q, a, b) -> bool:
    """Closed segments [p, q] and [a, b] share a point (touching and collinear overlap count)."""
    d1, d2, d3, d4 = orient(a, b, p), orient(a, b, q), orient(p, q, a), orient(p, q, b)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return True
    if d1 == 0 and within(a, b, p):
        return True
    if d2 == 0 and within(a, b, q):
        return True
    if d3 == 0 and within(p, q, a):
        return True
    return d4 == 0 and within(p, q, b)


def resolve_move(pos, target, walls, exits):
    """(next_pos float32[2], reward float, done bool) for an intended target."""
    pos = np.asarray(pos, F32)
    target = np.asarray(target, F32)
    if not np.all(np.isfinite(target)):
        return pos.copy(), 0.0, False
    if not all(0.0 <= v <= 1.0 for v in target):
        return pos.copy(), 0.0, False
    for x0, y0, x1, y1 in np.asarray(walls, F32):
        if segments_intersect(pos, target, (x0, y0), (x1, y1)):
            return pos.copy(), 0.0, False
    for xmin, ymin, xmax, ymax in np.asarray(exits, F32):
        if xmin <= target[0] <= xmax and ymin <= target[1] <= ymax:
            return target, 100.0, True
    return target, 0.0, False


def step(pos, heading, noise_xy, walls, exits, step_len, noise_sd, length=1.0):
    """One move with a given standard-normal draw ``noise_xy`` (float32[2]); ``length`` is the
    action's second component (the maze with more to control), clipped to ``[0, 1]``."""
    pos = np.asarray(pos, F32)
    heading = F32(heading)
    length = F32(length)
    if not (math.isfinite(heading) and math.isfinite(length)):
        return pos.copy(), 0.0, False
    rad = np.deg2rad(heading)
    direction = np.array([np.cos(rad), np.sin(rad)], F32)
    scale = F32(step_len) * F32(min(max(length, F32(0.0)), F32(1.0)))
    target = pos + scale * direction + F32(noise_sd) * np.asarray(noise_xy, F32)
    return resolve_move(pos, target, walls, exits)
