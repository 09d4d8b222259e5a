"""Three-vector helpers on plain float tuples.

On this project's control path a 3-vector numpy operation costs 1–4 µs of call overhead, the same
operation on floats a tenth of that, so the APF law (a few dozen 3-vector operations per hand) is
written with these.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec3 = tuple[float, float, float]
ZERO: Vec3 = (0.0, 0.0, 0.0)


def vec(x: Sequence[float]) -> Vec3:
    return (float(x[0]), float(x[1]), float(x[2]))


def add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(s: float, a: Vec3) -> Vec3:
    return (s * a[0], s * a[1], s * a[2])


def dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a: Vec3) -> float:
    return math.hypot(a[0], a[1], a[2])


def unit(a: Vec3, eps: float = 1e-12) -> Vec3 | None:
    """a/|a|, or None when |a| <= eps (the direction is undefined)."""
    n = math.hypot(a[0], a[1], a[2])
    return None if n <= eps else (a[0] / n, a[1] / n, a[2] / n)


def clamp_norm(a: Vec3, limit: float) -> Vec3:
    n = norm(a)
    return a if n <= limit else scale(limit / n, a)


def closest_on_polyline(points: Sequence[Vec3], p: Vec3) -> tuple[Vec3, float]:
    """The point of the polyline through `points` nearest to `p`, and its distance to `p`."""
    best, d2_best = points[0], math.inf
    for a, b in zip(points, points[1:]):
        ab = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
        ap = (p[0] - a[0], p[1] - a[1], p[2] - a[2])
        L2 = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
        s = 0.0 if L2 <= 0.0 else min(1.0, max(0.0, (ap[0] * ab[0] + ap[1] * ab[1] + ap[2] * ab[2]) / L2))
        c = (a[0] + s * ab[0], a[1] + s * ab[1], a[2] + s * ab[2])
        d2 = (p[0] - c[0]) ** 2 + (p[1] - c[1]) ** 2 + (p[2] - c[2]) ** 2
        if d2 < d2_best:
            best, d2_best = c, d2
    return best, math.sqrt(d2_best)
