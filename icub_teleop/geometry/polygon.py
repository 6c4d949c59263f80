"""Support-polygon geometry on the ground plane (world xy, metres).

A convex polygon is kept both as its vertices (counter-clockwise) and as
halfspaces ``A p <= b`` with unit-norm rows (row i is the outward normal of
the edge from vertex i to vertex i+1), so that ``b - A p`` is the distance of
``p`` to each edge line. Shared by the ZMP corrector and the balance monitor.

All functions are pure; a :class:`SupportPolygon` is immutable (its arrays
are read-only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..errors import DegeneratePolygonError

__all__ = [
    "DegeneratePolygonError",
    "HeldHull",
    "SupportPolygon",
    "area",
    "centroid",
    "contains",
    "convex_hull",
    "from_points",
    "from_vertices",
    "project",
    "rect_corners",
    "rect_polygon",
    "shrink",
    "signed_distance",
    "translate",
]

# Points closer than this [m] are merged; turns smaller than this (as a
# distance of a vertex to the line of its neighbours) [m] are dropped as
# collinear; polygons with less area than its square are degenerate.
_GEOM_TOL_M = 1e-9


@dataclass(frozen=True, eq=False)
class SupportPolygon:
    """A convex polygon on the ground, in world xy.

    vertices: (K, 2) [m], counter-clockwise, no duplicates, no collinear runs.
    A: (K, 2) unit outward edge normals; b: (K,) [m]; inside iff A p <= b.
    """

    vertices: np.ndarray
    A: np.ndarray
    b: np.ndarray

    def __post_init__(self) -> None:
        V = np.array(self.vertices, dtype=float)
        A = np.array(self.A, dtype=float)
        b = np.array(self.b, dtype=float).reshape(-1)
        K = V.shape[0] if V.ndim == 2 else 0
        if V.ndim != 2 or V.shape[1] != 2 or K < 3:
            raise DegeneratePolygonError(
                f"a support polygon needs (K>=3, 2) vertices, got shape {np.shape(self.vertices)}")
        if A.shape != (K, 2) or b.shape != (K,):
            raise ValueError(f"A must be ({K}, 2) and b ({K},), got {A.shape} and {b.shape}")
        if not (np.isfinite(V).all() and np.isfinite(A).all() and np.isfinite(b).all()):
            raise ValueError("support polygon has non-finite vertices or halfspaces")
        # np.allclose(|A_i|, 1, atol=1e-9) (rtol 1e-5), without its overhead
        if not (np.abs(np.sqrt(np.einsum("ij,ij->i", A, A)) - 1.0) <= 1e-9 + 1e-5).all():
            raise ValueError("support polygon halfspace rows must have unit norm")
        for name, arr in (("vertices", V), ("A", A), ("b", b)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "_shrunk", {})

    @classmethod
    def _of_hull(cls, V: list, A: list, b: list) -> "SupportPolygon":
        """The polygon of convex_hull's own lists (K >= 3 CCW vertices [m],
        their edge normals and offsets [m]): __post_init__'s checks on
        Python floats (the shapes hold by construction; finite vertices, the
        normals' finiteness and unit norm can fail on an overflow), the
        arrays made here, so without its defensive copies."""
        if not all(map(math.isfinite, [c for row in V + A for c in row] + b)):
            raise ValueError("support polygon has non-finite vertices or halfspaces")
        if not all(abs(math.sqrt(nx * nx + ny * ny) - 1.0) <= 1e-9 + 1e-5 for nx, ny in A):
            raise ValueError("support polygon halfspace rows must have unit norm")
        poly = object.__new__(cls)
        for name, rows in (("vertices", V), ("A", A), ("b", b)):
            arr = np.array(rows, dtype=float)
            arr.setflags(write=False)
            object.__setattr__(poly, name, arr)
        object.__setattr__(poly, "_shrunk", {})
        return poly

    @property
    def num_edges(self) -> int:
        return int(self.b.shape[0])

    def __deepcopy__(self, memo) -> "SupportPolygon":
        """Immutable (read-only arrays): Drake deep-copies abstract state on
        every unrestricted update, so a copy may share this one."""
        return self

    def __repr__(self) -> str:
        return f"SupportPolygon(vertices={self.vertices.tolist()})"


def _next(n: int) -> np.ndarray:
    """Indices 1, 2, ..., n-1, 0 (np.roll(x, -1) as a gather)."""
    return (np.arange(n) + 1) % n


def _halfspaces_of_ccw(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit outward normals and offsets of the edges of CCW vertices V."""
    E = V[_next(V.shape[0])] - V
    N = np.column_stack([E[:, 1], -E[:, 0]])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    return N, np.einsum("ij,ij->i", N, V)


# Memos of convex_hull and shrink (pure functions of their arguments, whose
# results are immutable): the callers that ask for the same polygon tick after
# tick (sole corners rounded to 0.1 mm: the support phases; the ZMP
# corrector's shrinks) get the same object back (BalanceMonitor holds its
# feet polygon with a HeldHull instead). Small, cleared when full.
# Besides, each SupportPolygon keeps its own shrinks by margin (`_shrunk`,
# not a field: a cache), which the same polygon object asks for every tick.
_MEMO_SIZE = 64
_hull_memo: dict = {}
_shrink_memo: dict = {}


def _memo(memo: dict, key, make):
    hit = memo.get(key)
    if hit is None:
        hit = make()  # an exception is raised, not remembered
        if len(memo) >= _MEMO_SIZE:
            memo.clear()
        memo[key] = hit
    return hit


def convex_hull(points_xy: np.ndarray, tol: float = _GEOM_TOL_M) -> SupportPolygon:
    """Convex hull of (N, 2) (or (N, >=2), extra columns ignored) points [m].

    Duplicates and collinear points are dropped (Andrew's monotone chain with
    a distance tolerance ``tol`` [m]). Raises DegeneratePolygonError when the
    points span no area, ValueError on non-finite points. Memoised on the
    points' values (the same points give the same polygon object).
    """
    P = np.asarray(points_xy, dtype=float)
    if P.ndim == 2 and P.shape[1] >= 2:
        P2 = np.ascontiguousarray(P[:, :2])
        return _memo(_hull_memo, (P2.shape[0], P2.tobytes(), float(tol)),
                     lambda: _convex_hull(P2, tol))
    return _convex_hull(P, tol)


@dataclass(frozen=True, eq=False)
class HeldHull:
    """The convex hull of points that move a little (the corners of feet
    standing still, which drift by micrometres tick after tick): kept, the
    same polygon object, while no point moved more than `tol_m` [m] from
    where it was when the hull was made; else made again of the points as
    they are. Immutable: `update` returns the HeldHull to keep (itself when
    the hull holds), so a LeafSystem can keep it in its state.

    points: (N, 2) [m] the hull was made of (None before any); polygon: the
    hull (None when those points span no area)."""

    points: Optional[np.ndarray] = None
    polygon: Optional[SupportPolygon] = None
    tol_m: float = 1e-4

    def holds(self, points_xy: np.ndarray) -> bool:
        """Does the hull stand for these points (same count, each within tol_m)?"""
        P = self.points
        return (P is not None and points_xy.shape == P.shape
                and float(np.abs(points_xy - P).max(initial=0.0)) <= self.tol_m)

    def update(self, points_xy: np.ndarray) -> "HeldHull":
        """The HeldHull for the points now ((N, 2) [m]); raises ValueError on
        non-finite points (as convex_hull)."""
        P = np.asarray(points_xy, dtype=float)
        if self.holds(P):
            return self
        try:
            poly = convex_hull(P)
        except DegeneratePolygonError:
            poly = None
        P = P.copy()
        P.setflags(write=False)
        return HeldHull(P, poly, self.tol_m)

    def __deepcopy__(self, memo) -> "HeldHull":
        return self  # immutable (Drake copies abstract state on every update)


def _convex_hull(P: np.ndarray, tol: float) -> SupportPolygon:
    """convex_hull without the memo.

    The points are few (a handful of sole corners): the construction runs on
    Python floats, which is the same IEEE double arithmetic as numpy's
    elementwise operations without their per-call overhead (the results are
    bit-identical to the array formulation: squared distances dx*dx + dy*dy,
    the lexicographic sort, normals divided by sqrt(nx*nx + ny*ny), offsets
    0 + nx*x + ny*y as einsum sums them).
    """
    if P.ndim != 2 or P.shape[1] < 2:
        raise ValueError(f"points must be an (N, 2) array, got shape {P.shape}")
    P = P[:, :2]
    if not np.isfinite(P).all():
        raise ValueError("support points contain NaN or inf")
    if P.shape[0] < 3:
        raise DegeneratePolygonError(f"{P.shape[0]} point(s) span no area; need >= 3 non-collinear")
    pts = _merge_close(P.tolist(), tol)
    pts.sort()  # by x, then y (stable, like np.lexsort)

    def chain(points: list[list[float]]) -> list[list[float]]:
        # Exact predicate here (a tolerance would break the sort order's
        # assumptions); near-collinear vertices are removed afterwards.
        out: list[list[float]] = []
        for p in points:
            while len(out) >= 2:
                (ox, oy), (ax, ay) = out[-2], out[-1]  # _cross(o, a, p) <= 0, inlined
                if not (ax - ox) * (p[1] - oy) - (ay - oy) * (p[0] - ox) <= 0.0:
                    break  # a left turn (or NaN, on an overflow): keep a
                out.pop()
            out.append(p)
        return out

    lower = chain(pts)
    upper = chain(pts[::-1])
    hull = lower[:-1] + upper[:-1]
    # Drop vertices within tol of the line through their neighbours.
    changed = True
    while changed and len(hull) >= 3:
        changed = False
        for i in range(len(hull)):
            if _near_line(hull[i - 1], hull[i], hull[(i + 1) % len(hull)], tol):
                del hull[i]
                changed = True
                break
    if len(hull) < 3:
        raise DegeneratePolygonError(
            f"support points are collinear or coincident (hull has {len(hull)} vertex/vertices)")
    # One pass over the edges e: the shoelace products (for the sliver
    # test), the unit outward normals (ey, -ex) / |e| and their offsets (as
    # _halfspaces_of_ccw computes them).
    A, b, products = [], [], []
    for (x0, y0), (x1, y1) in zip(hull, hull[1:] + hull[:1]):
        products.append((x0 * y1, x1 * y0))
        nx, ny = y1 - y0, -(x1 - x0)
        norm = math.sqrt(nx * nx + ny * ny)
        if norm != 0.0:  # else numpy's NaN normal, refused below
            nx, ny = nx / norm, ny / norm
            A.append([nx, ny])
            b.append(0.0 + nx * x0 + ny * y0)  # einsum's sum starts at +0.0 (b is never -0.0)
    if _is_sliver(hull, products, tol):  # thinner than tol everywhere
        a = _shoelace_area(np.array(hull))
        raise DegeneratePolygonError(
            f"support polygon has zero area ({a:.3g} m^2, thinner than {tol} m)")
    if len(A) < len(hull):
        raise ValueError("support polygon has non-finite vertices or halfspaces")
    return SupportPolygon._of_hull(hull, A, b)


def _merge_close(pts: list[list[float]], tol: float) -> list[list[float]]:
    """The points [m] without those closer than tol [m] to an earlier kept
    one (greedy, in input order; N is small)."""
    tol2 = tol * tol
    keep = [True] * len(pts)
    for i, (xi, yi) in enumerate(pts):
        if keep[i]:
            for j in range(i + 1, len(pts)):
                if keep[j]:
                    dx, dy = xi - pts[j][0], yi - pts[j][1]
                    if dx * dx + dy * dy <= tol2:
                        keep[j] = False
    return [p for p, k in zip(pts, keep) if k]


def _cross(o: list[float], a: list[float], c: list[float]) -> float:
    """z of (a - o) x (c - o) [m^2]: > 0 for a left turn o -> a -> c."""
    return (a[0] - o[0]) * (c[1] - o[1]) - (a[1] - o[1]) * (c[0] - o[0])


def _near_line(o: list[float], a: list[float], c: list[float], tol: float) -> bool:
    """Is a within tol [m] of the line through o and c: |cross| <= tol |c - o|
    (|c - o| by np.hypot). Decided without it when |cross| exceeds the bound
    2 tol (|dx| + |dy|) >= tol hypot(dx, dy), i.e. for every clear turn."""
    dx, dy = c[0] - o[0], c[1] - o[1]
    cross = abs(_cross(o, a, c))
    if cross > 2.0 * tol * (abs(dx) + abs(dy)):
        return False
    return cross <= tol * float(np.hypot(dx, dy))


def _is_sliver(hull: list[list[float]], products: list[tuple[float, float]],
               tol: float) -> bool:
    """area <= tol diameter / 2 (shoelace area [m^2] and largest vertex
    distance [m], computed on arrays). products: per edge (x0 y1, x1 y0).
    Decided on Python floats when the area clearly exceeds the bound: the
    two summation orders of the area differ by far less than err, and the
    bounding box's w + h bounds the diameter."""
    K = len(hull)
    if 0.0 <= tol < math.inf and K <= 64:
        xs = [p[0] for p in hull]
        ys = [p[1] for p in hull]
        a = 0.5 * sum(u - v for u, v in products)
        err = 1e-14 * (K + 2) * sum(abs(u) + abs(v) for u, v in products)
        diameter_bound = 1.01 * ((max(xs) - min(xs)) + (max(ys) - min(ys)))
        if a - err > 0.5 * tol * diameter_bound:
            return False
    V = np.array(hull)
    a = _shoelace_area(V)
    diameter = float(np.max(np.linalg.norm(V[:, None, :] - V[None, :, :], axis=2)))
    return a <= 0.5 * tol * diameter


def from_points(points_xy: np.ndarray) -> SupportPolygon:
    """Alias of :func:`convex_hull` (e.g. the foot contact points in contact)."""
    return convex_hull(points_xy)


def from_vertices(vertices_xy: np.ndarray) -> SupportPolygon:
    """Polygon of convex vertices in any order/orientation (hull re-taken)."""
    return convex_hull(vertices_xy)


def rect_corners(center_xy: np.ndarray, size_xy: tuple[float, float],
                 yaw: float = 0.0) -> np.ndarray:
    """(4, 2) corners [m] of a rectangle of size (length along its x, width
    along its y) [m] centred at center_xy and rotated by yaw [rad] about z."""
    lx, ly = 0.5 * float(size_xy[0]), 0.5 * float(size_xy[1])
    local = np.array([[lx, ly], [-lx, ly], [-lx, -ly], [lx, -ly]])
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s], [s, c]])
    return local @ R.T + np.asarray(center_xy, dtype=float)[:2]


def rect_polygon(center_xy: np.ndarray, size_xy: tuple[float, float],
                 yaw: float = 0.0) -> SupportPolygon:
    """A (possibly rotated) rectangle as a SupportPolygon; see rect_corners."""
    return convex_hull(rect_corners(center_xy, size_xy, yaw))


def _shoelace_area(V: np.ndarray) -> float:
    x, y = V[:, 0], V[:, 1]
    nxt = _next(V.shape[0])
    return 0.5 * float(np.dot(x, y[nxt]) - np.dot(x[nxt], y))


def area(poly: SupportPolygon) -> float:
    """Area [m^2]."""
    return _shoelace_area(poly.vertices)


def centroid(poly: SupportPolygon) -> np.ndarray:
    """Area centroid (2,) [m]."""
    V = poly.vertices
    # Relative to a vertex for accuracy far from the origin.
    o = V[0]
    X = V - o
    x, y = X[:, 0], X[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    a = 0.5 * cross.sum()
    cx = ((x + xn) * cross).sum() / (6.0 * a)
    cy = ((y + yn) * cross).sum() / (6.0 * a)
    return o + np.array([cx, cy])


def signed_distance(poly: SupportPolygon, p: np.ndarray) -> np.ndarray | float:
    """min over edges of (b - A p) [m] for p (2,) or (N, 2).

    Positive inside: the distance to the nearest edge. Negative outside:
    minus the largest edge-line violation (a lower bound of the Euclidean
    distance to the polygon, exact when the closest feature is an edge).
    """
    P = np.asarray(p, dtype=float)
    if P.ndim == 1:
        return float((poly.b - poly.A @ P).min())
    return np.min(poly.b[None, :] - P @ poly.A.T, axis=1)


def contains(poly: SupportPolygon, p: np.ndarray, tol: float = 0.0) -> np.ndarray | bool:
    """True where signed_distance(poly, p) >= -tol (tol [m])."""
    d = signed_distance(poly, p)
    if np.ndim(d) == 0:
        return bool(d >= -tol)
    return d >= -tol


def project(poly: SupportPolygon, p: np.ndarray) -> np.ndarray:
    """Closest point (2,) [m] of the polygon to the point p (2,)."""
    q = np.asarray(p, dtype=float)[:2]
    if signed_distance(poly, q) >= 0.0:
        return q.copy()
    V = poly.vertices
    W = np.roll(V, -1, axis=0)
    E = W - V
    t = np.clip(np.einsum("ij,ij->i", q - V, E) / np.einsum("ij,ij->i", E, E), 0.0, 1.0)
    C = V + t[:, None] * E
    return C[np.argmin(np.einsum("ij,ij->i", C - q, C - q))].copy()


def translate(poly: SupportPolygon, d_xy: np.ndarray) -> SupportPolygon:
    """The polygon moved by d_xy (2,) [m]: vertices + d, the same normals A,
    offsets b + A d."""
    d = np.asarray(d_xy, dtype=float)[:2]
    return SupportPolygon(poly.vertices + d, poly.A, poly.b + poly.A @ d)


def shrink(poly: SupportPolygon, margin) -> SupportPolygon:
    """The polygon with every edge moved inward by margin [m] (>= 0).

    margin: a float (the same for every edge) or (m_x, m_y): the Minkowski
    difference with the box [-m_x, m_x] x [-m_y, m_y], i.e. each edge with
    unit normal a moves in by m_x |a_x| + m_y |a_y| (a larger margin
    sideways than fore-aft, say).
    Edges that vanish are dropped (the result is the intersection of the
    offset halfspaces). Raises DegeneratePolygonError when the margin leaves
    no area (margin >= the inradius), ValueError for a negative margin.
    Memoised: on the polygon object (by margin), then on the values.
    """
    # first the polygon's own results by margin (a float or tuple: hashable)
    shrunk = getattr(poly, "_shrunk", None)
    try:
        hit = shrunk.get(margin) if shrunk is not None else None
    except TypeError:  # an unhashable margin (an array)
        shrunk = hit = None
    if hit is not None:
        return hit
    m = np.atleast_1d(np.asarray(margin, dtype=float))
    if m.shape not in ((1,), (2,)) or not np.all(np.isfinite(m)) or np.any(m < 0.0):
        raise ValueError(f"shrink margin must be finite and >= 0 m (a float or (m_x, m_y)), "
                         f"got {margin}")
    if np.all(m == 0.0):
        return poly
    key = (poly.vertices.tobytes(), poly.A.tobytes(), poly.b.tobytes(), m.tobytes())
    out = _memo(_shrink_memo, key, lambda: _shrink(poly, m, margin))
    if shrunk is not None:
        shrunk[margin] = out
    return out


def _shrink(poly: SupportPolygon, m: np.ndarray, margin) -> SupportPolygon:
    """shrink without the memo (m: the validated margin, (1,) or (2,))."""
    offset = m[0] if m.shape == (1,) else np.abs(poly.A) @ m
    A, b = poly.A, poly.b - offset
    K = b.shape[0]
    # All pairwise intersections of the offset edge lines, kept if inside all
    # offset halfspaces; their hull is the shrunk polygon (K is small).
    i, j = np.triu_indices(K, k=1)
    a1, a2 = A[i], A[j]
    det = a1[:, 0] * a2[:, 1] - a1[:, 1] * a2[:, 0]
    ok = np.abs(det) > 1e-12
    i, j, a1, a2, det = i[ok], j[ok], a1[ok], a2[ok], det[ok]
    x = (b[i] * a2[:, 1] - a1[:, 1] * b[j]) / det
    y = (a1[:, 0] * b[j] - b[i] * a2[:, 0]) / det
    X = np.column_stack([x, y])
    scale = 1.0 + float(np.max(np.abs(poly.vertices)))
    inside = np.all(X @ A.T <= b[None, :] + 1e-12 * scale, axis=1)
    X = X[inside]
    if X.shape[0] < 3:
        raise DegeneratePolygonError(
            f"shrinking by {margin} m leaves no support area (polygon too small)")
    try:
        return convex_hull(X)
    except DegeneratePolygonError as e:
        raise DegeneratePolygonError(
            f"shrinking by {margin} m leaves no support area (polygon too small)") from e
