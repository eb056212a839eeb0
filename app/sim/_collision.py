"""Collision primitives fitted to mesh vertices: bounding capsules and boxes along principal axes.

Every function takes vertices (n, 3) in one frame (metres) and returns a primitive in that frame:
centre position (m), orientation as a wxyz quaternion (the primitive's own z axis is the capsule's
axis; a box's half-sizes are along its x, y, z) and MuJoCo's size vector. Each primitive contains every
vertex, so the visual mesh never shows the bar sinking into a finger more than the contact's own
penetration.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from app.transforms import F64, quat_from_mat

Kind = Literal["capsule", "box"]


@dataclass(frozen=True, slots=True)
class Primitive:
    """A collision primitive in its body's frame: ``size`` is MuJoCo's (capsule: radius, half-length;
    box: three half-sizes), ``pos`` (m) and ``quat`` (wxyz) place its centre and axes."""

    kind: Kind
    pos: F64
    quat: F64
    size: F64

    def contains(self, v: F64, tol: float = 1e-9) -> bool:
        """True when every point of ``v`` (n, 3), same frame, lies inside (within ``tol`` m)."""
        R = _mat(self.quat)
        p = (np.asarray(v) - self.pos) @ R  # in the primitive's frame
        if self.kind == "box":
            return bool(np.all(np.abs(p) <= self.size[0:3] + tol))
        r, h = self.size[0], self.size[1]
        z = np.clip(p[:, 2], -h, h)
        d = np.sqrt(p[:, 0] ** 2 + p[:, 1] ** 2 + (p[:, 2] - z) ** 2)
        return bool(np.all(d <= r + tol))

    def volume(self) -> float:
        """Volume (m^3)."""
        if self.kind == "box":
            return float(8.0 * np.prod(self.size[0:3]))
        r, h = self.size[0], self.size[1]
        return float(np.pi * r * r * 2.0 * h + 4.0 / 3.0 * np.pi * r**3)


def _mat(q: F64) -> F64:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def principal_axes(v: F64) -> tuple[F64, F64]:
    """Centroid and principal axes of a point cloud: columns of R by decreasing spread (right-handed)."""
    c = v.mean(axis=0)
    _, _, wt = np.linalg.svd(v - c, full_matrices=False)
    R = wt.T.copy()
    if np.linalg.det(R) < 0:
        R[:, 2] = -R[:, 2]
    return c, R


def _hull_2d(p: F64) -> F64:
    """Vertices of the 2-D convex hull of ``p`` (n, 2), counter-clockwise."""
    from scipy.spatial import ConvexHull  # scipy only where a fit runs (the committed fit needs none)

    return p[ConvexHull(p).vertices]


def min_enclosing_circle(p: F64) -> tuple[F64, float]:
    """Smallest circle containing the 2-D points ``p`` (Welzl's incremental algorithm on their hull).

    Plain float arithmetic: the fit runs it a few hundred times on a few dozen points."""
    pts = _hull_2d(p) if len(p) > 3 else p
    pts = pts[np.random.default_rng(0).permutation(len(pts))]  # fixed order: the fit is reproducible
    xy = [(float(a), float(b)) for a, b in pts]

    def circle3(
        a: tuple[float, float], b: tuple[float, float], c: tuple[float, float]
    ) -> tuple[float, float, float]:
        ax, ay = a
        bx, by = b
        cx, cy = c
        d = 2.0 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
        if abs(d) < 1e-18:  # collinear: the widest pair spans the circle
            pairs = [(a, b), (a, c), (b, c)]
            u, w = max(pairs, key=lambda uw: math.dist(*uw))
            return 0.5 * (u[0] + w[0]), 0.5 * (u[1] + w[1]), 0.5 * math.dist(u, w)
        a2, b2, c2 = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
        ux = (a2 * (by - cy) + b2 * (cy - ay) + c2 * (ay - by)) / d
        uy = (a2 * (cx - bx) + b2 * (ax - cx) + c2 * (bx - ax)) / d
        return ux, uy, math.hypot(ax - ux, ay - uy)

    def outside(q: tuple[float, float], cx: float, cy: float, r: float) -> bool:
        return math.hypot(q[0] - cx, q[1] - cy) > r * (1.0 + 1e-12) + 1e-15

    cx, cy, r = xy[0][0], xy[0][1], 0.0
    for i in range(1, len(xy)):
        if not outside(xy[i], cx, cy, r):
            continue
        cx, cy, r = xy[i][0], xy[i][1], 0.0
        for j in range(i):
            if not outside(xy[j], cx, cy, r):
                continue
            pi, pj = xy[i], xy[j]
            cx, cy, r = 0.5 * (pi[0] + pj[0]), 0.5 * (pi[1] + pj[1]), 0.5 * math.dist(pi, pj)
            for k in range(j):
                if outside(xy[k], cx, cy, r):
                    cx, cy, r = circle3(pi, pj, xy[k])
    return np.array([cx, cy]), r


def _capsule_along(v: F64, R: F64) -> Primitive:
    """The bounding capsule of ``v`` whose axis is the first column of ``R``: the axis passes through the
    centre of the smallest circle around the cross-section (its radius is the capsule's), and the segment
    is the shortest whose rounded ends still contain every vertex."""
    p = v @ R
    cc, r = min_enclosing_circle(p[:, 1:3])
    rho2 = (p[:, 1] - cc[0]) ** 2 + (p[:, 2] - cc[1]) ** 2
    cap = np.sqrt(np.maximum(r * r - rho2, 0.0))  # how far a vertex may pass an end of the segment
    hi = float(np.max(p[:, 0] - cap))
    lo = float(np.min(p[:, 0] + cap))
    if hi < lo:  # short and thick: a sphere would do; keep a zero-length segment at the middle
        lo = hi = 0.5 * (lo + hi)
    centre = R @ np.array([0.5 * (lo + hi), cc[0], cc[1]])
    Rc = np.column_stack([R[:, 1], R[:, 2], R[:, 0]])  # the capsule's z along the axis
    return Primitive("capsule", centre, quat_from_mat(Rc), np.array([r, 0.5 * (hi - lo), 0.0]))


def _refine(R0: F64, volume: Callable[[F64], float]) -> F64:
    """The frame near ``R0`` (a local search over small rotations) that minimizes ``volume(R)``."""
    from scipy.optimize import minimize
    from scipy.spatial.transform import Rotation

    def f(w: F64) -> float:
        return volume(R0 @ Rotation.from_rotvec(w).as_matrix())

    simplex = np.vstack([np.zeros(3), 0.05 * np.eye(3)])
    res = minimize(
        f,
        np.zeros(3),
        method="Nelder-Mead",
        options={"xatol": 1e-4, "fatol": 1e-12, "initial_simplex": simplex},
    )
    w = res.x if res.fun < f(np.zeros(3)) else np.zeros(3)
    return R0 @ Rotation.from_rotvec(w).as_matrix()


def fit_capsule(v: F64) -> Primitive:
    """The smallest bounding capsule of ``v`` found from its principal axis: a local search tilts the
    axis (two angles; see ``_capsule_along`` for the radius and the segment)."""
    from scipy.optimize import minimize
    from scipy.spatial import ConvexHull
    from scipy.spatial.transform import Rotation

    c, R0 = principal_axes(v)
    hull = v[ConvexHull(v).vertices] - c  # the hull's vertices bound exactly what all vertices do

    def frame(w: F64) -> F64:  # R0 tilted about its second and third axes: the first is the capsule's
        return R0 @ Rotation.from_rotvec([0.0, w[0], w[1]]).as_matrix()

    res = minimize(
        lambda w: _capsule_along(hull, frame(w)).volume(),
        np.zeros(2),
        method="Nelder-Mead",
        options={"xatol": 1e-3, "fatol": 1e-12, "initial_simplex": [[0, 0], [0.05, 0], [0, 0.05]]},
    )
    R = frame(res.x) if res.fun < _capsule_along(hull, R0).volume() else R0
    cap = _capsule_along(hull, R)
    return Primitive("capsule", cap.pos + c, cap.quat, cap.size)


def _box_along(v: F64, R: F64) -> Primitive:
    """The bounding box of ``v`` with the axes of ``R``."""
    q = v @ R
    lo, hi = q.min(axis=0), q.max(axis=0)
    return Primitive("box", R @ (0.5 * (lo + hi)), quat_from_mat(R), 0.5 * (hi - lo))


def fit_box(v: F64) -> Primitive:
    """The smallest bounding box of ``v`` found from its principal axes: z starts as the direction of
    least spread (a plate's normal), x and y as the sides of the smallest-area rectangle around the
    vertices seen along it (rotating calipers); a local search over all three axes then refines it."""
    from scipy.spatial import ConvexHull

    c, R = principal_axes(v)
    hull = v[ConvexHull(v).vertices] - c
    p = hull @ R
    ring = _hull_2d(p[:, 0:2])
    best: tuple[float, float] | None = None
    for k in range(len(ring)):  # the optimal rectangle has a side on a hull edge
        e = ring[(k + 1) % len(ring)] - ring[k]
        a = float(np.arctan2(e[1], e[0]))
        ca, sa = np.cos(a), np.sin(a)
        u = ring @ np.array([[ca, -sa], [sa, ca]])
        area = float(np.ptp(u[:, 0]) * np.ptp(u[:, 1]))
        if best is None or area < best[0]:
            best = (area, a)
    assert best is not None
    a = best[1]
    Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    R = _refine(R @ Rz, lambda Q: _box_along(hull, Q).volume())
    box = _box_along(hull, R)
    return Primitive("box", box.pos + c, box.quat, box.size)
