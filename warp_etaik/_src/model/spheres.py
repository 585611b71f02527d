"""Conservative sphere models of robot links.

Collision checking in the solver works on spheres: every link is replaced by a
small set of spheres ``[x, y, z, r]`` in its own frame whose union *covers* the
link's collision geometry. This module builds those sets.

* Capsules and spheres are fitted in closed form: equal spheres along the axis,
  spaced so that the union bulges at most ``tolerance`` beyond the cylinder wall.
* Cylinders and boxes get a closed-form fit too (spheres along the axis; one
  circumsphere per near-cubic cell), and a greedy set-cover fit with the same number of
  spheres; the one whose union has the smaller volume wins.
* Meshes (and any :class:`trimesh.Trimesh`) use the greedy set cover: candidate
  centres are interior grid points, each with the radius of its inscribed sphere
  plus ``tolerance``; candidates are picked greedily by how many still uncovered
  surface and interior samples they cover. Every triangle of the (subdivided)
  surface is then given to one chosen sphere, a few Lloyd-style steps move each
  centre to the smallest ball around its elements, and each radius is set to the
  farthest vertex of its triangles. A ball holds a triangle exactly when it holds
  the triangle's three vertices (balls are convex), so the union covers the whole
  mesh surface, not just the samples.
* :func:`adjacent_link_pairs` lists the link pairs self-collision checking skips.

Everything is deterministic: no random numbers are drawn except the fixed-seed
surface samples of :func:`fit_quality`; volumes are estimated on a regular grid
with a fixed irrational offset (a quasi-Monte-Carlo estimate).

Units: metres throughout.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError, cKDTree

from .urdf import MOVABLE_TYPES, UrdfGeometry, UrdfJoint, UrdfRobot

__all__ = [
    "DEFAULT_MAX_SPHERES",
    "DEFAULT_TOLERANCE",
    "FIT_METHOD",
    "FIT_VERSION",
    "adjacent_link_pairs",
    "fit_geometry_spheres",
    "fit_quality",
    "fit_robot_spheres",
    "fit_spheres",
    "geometry_to_mesh",
    "link_poses",
    "overlap_fraction",
    "spheres_overlap",
]

DEFAULT_TOLERANCE = 0.01  # m: how far the union may bulge beyond a surface
DEFAULT_MAX_SPHERES = 12  # per fitted mesh and per link
FIT_VERSION = "1"  # bump when a fit or the pair rules change: part of any sphere-cache key
FIT_METHOD = "analytic primitives + greedy set cover (inscribed radius + tolerance); radii grown to hold every triangle"

_COVER_EPS = 1e-9  # m: numerical slack of the coverage test
_GRID_OFFSET = np.array([0.5127, 0.4861, 0.5309])  # grid nodes avoid mesh vertices and edges
_MAX_SURFACE_SAMPLES = 5000
_MAX_CANDIDATES = 1500
_MAX_INTERIOR_SAMPLES = 1500
_TARGET_TRIANGLES = 6000
_TOLERANCE_GROWTH = 1.5
_MAX_ATTEMPTS = 10
_REFINE_ITERATIONS = 8
_MAX_BALL_POINTS = 256
_COMPLETE_COVERS = 3  # complete covers (at growing tolerance) compared by volume


# ----------------------------------------------------------------------------- geometry -> mesh


def geometry_to_mesh(geom: UrdfGeometry, *, sections: int = 32) -> trimesh.Trimesh:
    """Triangle mesh of one URDF collision geometry, in the LINK frame.

    Args:
        geom: The geometry (box, sphere, cylinder, capsule or mesh). Cylinders and
            capsules lie along local z; a capsule's ``size[1]`` is the length of its
            cylindrical part. A mesh is loaded from ``geom.mesh_path`` and scaled by
            ``geom.size`` per axis.
        sections: Facets around the axis of round primitives.

    Returns:
        The mesh, transformed by ``geom.origin`` [m].

    Raises:
        ValueError: an unknown geometry kind or a mesh file without triangles.
    """
    kind, size = geom.kind, geom.size
    if kind == "box":
        mesh = trimesh.creation.box(extents=size)
    elif kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=size[0])
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=size[0], height=size[1], sections=sections)
    elif kind == "capsule":
        mesh = trimesh.creation.capsule(height=size[1], radius=size[0], count=[sections, sections])
    elif kind == "mesh":
        mesh = _load_mesh(geom.mesh_path, size)
    else:
        raise ValueError(f"unsupported geometry kind {kind!r}")
    mesh.apply_transform(geom.origin)
    return mesh


def _load_mesh(path: str | None, scale: Sequence[float]) -> trimesh.Trimesh:
    if path is None:
        raise ValueError("mesh geometry without a file path")
    mesh = trimesh.load(path, force="mesh")
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: no triangles in the mesh file")
    mesh = mesh.copy()
    mesh.apply_transform(np.diag([*map(float, scale), 1.0]))
    return mesh


def _as_meshes(mesh_or_meshes) -> list[trimesh.Trimesh]:
    meshes = [mesh_or_meshes] if isinstance(mesh_or_meshes, trimesh.Trimesh) else list(mesh_or_meshes)
    if not meshes or any(len(m.faces) == 0 for m in meshes):
        raise ValueError("need at least one mesh, each with triangles")
    return meshes


# ----------------------------------------------------------------------------- grids and inside tests


def _grid_axes(lo: np.ndarray, hi: np.ndarray, pitch: float) -> list[np.ndarray]:
    """Node coordinates per axis of a regular grid over [lo, hi] (offset to avoid degeneracies)."""
    n = np.maximum(np.ceil((hi - lo) / pitch).astype(int), 1)
    return [lo[a] + (np.arange(n[a]) + _GRID_OFFSET[a]) * pitch for a in range(3)]


def _pitch_for(lo: np.ndarray, hi: np.ndarray, n_points: int) -> float:
    ext = np.maximum(hi - lo, 1e-9)
    return float(np.cbrt(np.prod(ext) / n_points))


def _column_crossings(tris: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the vertical lines through the grid columns (xs x ys) cross the triangles.

    Returns:
        (column index ``i * len(ys) + j``, z of the crossing) of every crossing.
    """
    h = xs[1] - xs[0] if len(xs) > 1 else 1.0
    k = ys[1] - ys[0] if len(ys) > 1 else 1.0
    lo, hi = tris[:, :, :2].min(1), tris[:, :, :2].max(1)
    i0 = np.clip(np.ceil((lo[:, 0] - xs[0]) / h), 0, len(xs)).astype(np.int64)
    i1 = np.clip(np.floor((hi[:, 0] - xs[0]) / h), -1, len(xs) - 1).astype(np.int64)
    j0 = np.clip(np.ceil((lo[:, 1] - ys[0]) / k), 0, len(ys)).astype(np.int64)
    j1 = np.clip(np.floor((hi[:, 1] - ys[0]) / k), -1, len(ys) - 1).astype(np.int64)
    ni, nj = np.maximum(i1 - i0 + 1, 0), np.maximum(j1 - j0 + 1, 0)
    count = ni * nj
    tri = np.repeat(np.arange(len(tris)), count)
    local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    ii, jj = i0[tri] + local // nj[tri], j0[tri] + local % nj[tri]
    a, b, c = (tris[tri, m] for m in range(3))
    px, py = xs[ii], ys[jj]
    w0 = (b[:, 0] - a[:, 0]) * (py - a[:, 1]) - (b[:, 1] - a[:, 1]) * (px - a[:, 0])
    w1 = (c[:, 0] - b[:, 0]) * (py - b[:, 1]) - (c[:, 1] - b[:, 1]) * (px - b[:, 0])
    w2 = (a[:, 0] - c[:, 0]) * (py - c[:, 1]) - (a[:, 1] - c[:, 1]) * (px - c[:, 0])
    det = w0 + w1 + w2
    hit = (((w0 >= 0) & (w1 >= 0) & (w2 >= 0)) | ((w0 <= 0) & (w1 <= 0) & (w2 <= 0))) & (np.abs(det) > 1e-30)
    z = (w1[hit] * a[hit, 2] + w2[hit] * b[hit, 2] + w0[hit] * c[hit, 2]) / det[hit]
    return ii[hit] * len(ys) + jj[hit], z


def _inside_grid_one(mesh: trimesh.Trimesh, axes: list[np.ndarray]) -> np.ndarray:
    """(nx, ny, nz) mask of grid nodes inside one closed mesh (ray parity along +z)."""
    if not mesh.is_watertight:
        mesh = mesh.convex_hull  # parity needs a closed surface; the hull is a safe superset
    xs, ys, zs = axes
    col, z = _column_crossings(mesh.triangles, xs, ys)
    span = (zs[-1] - zs[0]) + 2.0 * (abs(z).max(initial=0.0) + abs(zs).max() + 1.0)
    keys = np.sort(col * span + z)
    cols = np.arange(len(xs) * len(ys))
    start = np.searchsorted(keys, cols * span - 0.5 * span)
    below = np.searchsorted(keys, cols[:, None] * span + zs[None, :]) - start[:, None]
    return (below % 2 == 1).reshape(len(xs), len(ys), len(zs))


def _inside_grid(meshes: Sequence[trimesh.Trimesh], axes: list[np.ndarray]) -> np.ndarray:
    """(nx, ny, nz) mask of grid nodes inside any of the meshes."""
    inside = np.zeros([len(a) for a in axes], dtype=bool)
    for m in meshes:
        inside |= _inside_grid_one(m, axes)
    return inside


def _grid_nodes(axes: list[np.ndarray]) -> np.ndarray:
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _in_union(spheres: np.ndarray, points: np.ndarray, eps: float = _COVER_EPS) -> np.ndarray:
    """Mask of points inside the union of spheres; chunked over points."""
    out = np.zeros(len(points), dtype=bool)
    for s in range(0, len(points), 65536):
        p = points[s : s + 65536]
        d = np.linalg.norm(p[:, None, :] - spheres[None, :, :3], axis=-1) - spheres[None, :, 3]
        out[s : s + 65536] = (d <= eps).any(axis=1)
    return out


def _bounds(spheres: np.ndarray | None, meshes: Sequence[trimesh.Trimesh] = ()) -> tuple[np.ndarray, np.ndarray]:
    parts = [m.bounds for m in meshes]
    if spheres is not None and len(spheres):
        parts.append(np.stack([(spheres[:, :3] - spheres[:, 3:]).min(0), (spheres[:, :3] + spheres[:, 3:]).max(0)]))
    b = np.stack(parts)
    return b[:, 0].min(0), b[:, 1].max(0)


def _union_volume(spheres: np.ndarray, n_points: int = 100_000) -> float:
    """Volume of a union of spheres [m^3], estimated on a grid of about ``n_points`` nodes."""
    lo, hi = _bounds(spheres)
    pitch = _pitch_for(lo, hi, n_points)
    return float(_in_union(spheres, _grid_nodes(_grid_axes(lo, hi, pitch))).sum()) * pitch**3


# ----------------------------------------------------------------------------- analytic fits


def _axis_spheres(z: np.ndarray, radius: float) -> np.ndarray:
    return np.column_stack([np.zeros_like(z), np.zeros_like(z), z, np.full_like(z, radius)])


def _half_spacing(r: float, tolerance: float) -> float:
    """Half the centre spacing at which spheres of radius ``r + tolerance`` cover a wall of radius ``r``."""
    return math.sqrt((r + tolerance) ** 2 - r * r)


def _capsule_spheres(r: float, length: float, tolerance: float) -> np.ndarray:
    """Spheres covering a z-axis capsule (cylindrical part ``length``), centred at the origin."""
    if length <= 0:
        return _axis_spheres(np.zeros(1), r)
    n = max(2, math.ceil(length / (2.0 * _half_spacing(r, tolerance)) - 1e-9) + 1)
    d = length / (n - 1)
    return _axis_spheres(np.linspace(-0.5 * length, 0.5 * length, n), math.hypot(r, 0.5 * d))


def _cylinder_spheres(r: float, length: float, tolerance: float) -> np.ndarray:
    """Spheres covering a z-axis cylinder: one per slice, each the slice's circumsphere."""
    n = max(1, math.ceil(length / (2.0 * _half_spacing(r, tolerance)) - 1e-9))
    d = length / n
    return _axis_spheres(-0.5 * length + d * (np.arange(n) + 0.5), math.hypot(r, 0.5 * d))


def _box_spheres(size: Sequence[float], tolerance: float) -> np.ndarray:
    """Circumspheres of the cells of a centred box.

    Cells are near-cubic with an edge of about max(smallest extent, half the middle
    extent, 3 x tolerance): thin plates and small boxes get few spheres, long bars
    one sphere per cross-section.
    """
    ext = np.asarray(size, dtype=float)
    edge = max(float(ext.min()), 0.5 * float(np.sort(ext)[1]), 3.0 * tolerance)
    n = np.maximum(np.round(ext / edge), 1).astype(int)
    cell = ext / n
    axes = [(-0.5 * ext[a] + cell[a] * (np.arange(n[a]) + 0.5)) for a in range(3)]
    centres = _grid_nodes(axes)
    return np.column_stack([centres, np.full(len(centres), 0.5 * np.linalg.norm(cell))])


def _analytic_spheres(geom: UrdfGeometry, tolerance: float) -> np.ndarray | None:
    """Closed-form fit in the geometry's own frame, or ``None`` for meshes."""
    if geom.kind == "sphere":
        return np.array([[0.0, 0.0, 0.0, geom.size[0]]])
    if geom.kind == "capsule":
        return _capsule_spheres(geom.size[0], geom.size[1], tolerance)
    if geom.kind == "cylinder":
        return _cylinder_spheres(geom.size[0], geom.size[1], tolerance)
    if geom.kind == "box":
        return _box_spheres(geom.size, tolerance)
    return None


def _transform_spheres(spheres: np.ndarray, transform: np.ndarray) -> np.ndarray:
    out = spheres.copy()
    out[:, :3] = spheres[:, :3] @ transform[:3, :3].T + transform[:3, 3]
    return out


# ----------------------------------------------------------------------------- greedy set cover


class _Samples:
    """Surface triangles, coverage samples and candidate centres of one set of meshes."""

    def __init__(self, meshes: Sequence[trimesh.Trimesh], tolerance: float):
        area = sum(m.area for m in meshes)
        max_edge = max(2.0 * tolerance, math.sqrt(8.0 * area / _TARGET_TRIANGLES))
        tris = []
        for m in meshes:
            v, f = trimesh.remesh.subdivide_to_size(m.vertices, m.faces, max_edge, max_iter=12)
            tris.append(np.asarray(v, dtype=float)[np.asarray(f)])
        self.triangles = np.concatenate(tris)  # (F, 3, 3)
        verts = np.unique(self.triangles.reshape(-1, 3).round(12), axis=0)
        self.surface = _downsample(verts, _MAX_SURFACE_SAMPLES)
        self._tree = cKDTree(np.concatenate([verts, self.triangles.mean(1)]))
        interior = self._interior(meshes)
        self.interior = _downsample(interior, _MAX_INTERIOR_SAMPLES)
        if len(interior) == 0:  # thinner than the grid: centre spheres on the surface
            interior = self.surface
        depth = self._tree.query(interior)[0]  # distance to the surface (an upper bound)
        keep = _downsample_index(interior, _MAX_CANDIDATES, priority=depth)
        self.candidates, self.depth = interior[keep], depth[keep]

    @staticmethod
    def _interior(meshes: Sequence[trimesh.Trimesh]) -> np.ndarray:
        lo, hi = _bounds(None, meshes)
        pitch = min(_pitch_for(lo, hi, 40_000), max(float((hi - lo).min()) / 6.0, 1e-6))
        pitch = max(pitch, _pitch_for(lo, hi, 400_000), 1e-6)
        axes = _grid_axes(lo, hi, pitch)
        return _grid_nodes(axes)[_inside_grid(meshes, axes).reshape(-1)]

    @property
    def elements(self) -> np.ndarray:
        return np.concatenate([self.surface, self.interior])


def _downsample_index(points: np.ndarray, n_max: int, priority: np.ndarray | None = None) -> np.ndarray:
    """Indices of at most ``n_max`` points: one per voxel (the highest ``priority``, else the first).

    The voxel grid is coarsened until few enough voxels remain; deterministic.
    """
    if len(points) <= n_max:
        return np.arange(len(points))
    rank = np.argsort(-priority, kind="stable") if priority is not None else np.arange(len(points))
    lo, hi = points.min(0), points.max(0)
    cell = _pitch_for(lo, hi, n_max)
    while True:
        keys = np.floor((points[rank] - lo) / cell).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        if len(first) <= n_max:
            return np.sort(rank[first])
        cell *= 1.15


def _downsample(points: np.ndarray, n_max: int) -> np.ndarray:
    return points[_downsample_index(points, n_max)]


def _distance_matrix(centres: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(C, P) float32 distances, computed in chunks of centres."""
    out = np.empty((len(centres), len(points)), dtype=np.float32)
    for s in range(0, len(centres), 256):
        out[s : s + 256] = np.linalg.norm(centres[s : s + 256, None, :] - points[None, :, :], axis=-1)
    return out


def _greedy_cover(cover: np.ndarray, radii: np.ndarray, max_count: int) -> tuple[list[int], bool]:
    """Greedy set cover: indices of the chosen candidates and whether every element is covered."""
    uncovered = np.ones(cover.shape[1], dtype=bool)
    gain = cover.sum(axis=1).astype(np.float64)
    tie = 0.5 * radii / max(float(radii.max()), 1e-12)  # prefer the larger sphere among equal gains
    chosen: list[int] = []
    while uncovered.any() and len(chosen) < max_count:
        k = int(np.argmax(gain + tie))
        if gain[k] <= 0:
            break
        chosen.append(k)
        newly = cover[k] & uncovered
        uncovered &= ~newly
        gain -= cover[:, newly].sum(axis=1)
    return chosen, not uncovered.any()


def _assign(centres: np.ndarray, radii: np.ndarray, triangles: np.ndarray, points: np.ndarray):
    """Give each triangle / point to the sphere that needs the least growth to hold it.

    Returns:
        (owner per element, radius each sphere needs to hold all its elements).
    """
    vert = np.linalg.norm(triangles[None, :, :, :] - centres[:, None, None, :], axis=-1).max(axis=2)  # (S, F)
    pts = np.linalg.norm(points[None, :, :] - centres[:, None, :], axis=-1)  # (S, P)
    need = np.concatenate([vert, pts], axis=1)
    owner = np.argmin(need - radii[:, None], axis=0)
    final = np.zeros(len(centres))
    np.maximum.at(final, owner, need[owner, np.arange(need.shape[1])])
    return owner, final


def _ball_points(points: np.ndarray) -> np.ndarray:
    """The points that matter for the smallest enclosing ball: hull vertices, downsampled."""
    try:
        points = points[ConvexHull(points).vertices]
    except (QhullError, ValueError):  # flat or tiny sets: use all points
        pass
    return _downsample(points, _MAX_BALL_POINTS)


def _enclosing_centres(clusters: Sequence[np.ndarray], iterations: int = 100) -> np.ndarray:
    """Approximate centres of the smallest balls around each point set (Badoiu-Clarkson, all at once)."""
    sets = [_ball_points(c) for c in clusters]
    size = max(len(c) for c in sets)
    pts = np.stack([np.concatenate([c, np.repeat(c[:1], size - len(c), axis=0)]) for c in sets])  # (S, P, 3)
    centre = pts.mean(axis=1)
    rows = np.arange(len(sets))
    for t in range(1, iterations + 1):
        diff = pts - centre[:, None, :]
        far = pts[rows, np.argmax(np.einsum("spk,spk->sp", diff, diff), axis=1)]
        centre = centre + (far - centre) / (t + 1)
    return centre


def _clusters(owner: np.ndarray, samples: _Samples, spheres: np.ndarray) -> list[np.ndarray]:
    """Per sphere index in ``spheres``: the vertices and interior samples it owns."""
    n_tri = len(samples.triangles)
    return [
        np.concatenate([samples.triangles[owner[:n_tri] == i].reshape(-1, 3), samples.interior[owner[n_tri:] == i]])
        for i in spheres
    ]


def _refine(centres: np.ndarray, radii: np.ndarray, samples: _Samples, iterations: int) -> np.ndarray:
    """Lloyd-style k-centre refinement: reassign elements, move each centre to its elements' enclosing ball.

    Every intermediate set covers all triangles and interior samples; the one with the
    smallest sum of cubed radii (a proxy for the union's volume) is returned.
    """
    best, best_cost = None, math.inf
    for _ in range(iterations + 1):
        owner, final = _assign(centres, radii, samples.triangles, samples.interior)
        used = np.flatnonzero(np.bincount(owner, minlength=len(centres)))
        cost = float((final[used] ** 3).sum())
        if cost >= best_cost - 1e-15:
            break
        best, best_cost = np.column_stack([centres, final])[used], cost
        centres, radii = centres.copy(), final
        centres[used] = _enclosing_centres(_clusters(owner, samples, used))
    return best


def fit_spheres(
    mesh_or_meshes: trimesh.Trimesh | Iterable[trimesh.Trimesh],
    *,
    max_spheres: int = DEFAULT_MAX_SPHERES,
    tolerance: float = DEFAULT_TOLERANCE,
) -> np.ndarray:
    """Conservative sphere fit of one mesh or the union of several (greedy set cover).

    Candidate centres are interior grid points with the radius of their inscribed
    sphere plus ``tolerance``; the candidate covering most still-uncovered surface
    and interior samples is picked until all are covered. If that needs more than
    ``max_spheres``, the tolerance grows by 1.5x and the cover is redone. Every
    triangle of the surface (subdivided to small triangles) and interior sample is
    then given to the sphere that needs the least growth to hold it, and a few
    Lloyd-style steps move each centre to the smallest ball around its elements.
    The first three complete covers (at growing tolerance) are compared and the one
    with the smallest union volume is returned. Radii always reach the farthest
    vertex of their triangles, so the union covers the entire surface.

    Args:
        mesh_or_meshes: A mesh or meshes in one frame [m]; closed meshes give the
            tightest fit (an open mesh's interior is taken from its convex hull).
        max_spheres: Largest number of spheres returned.
        tolerance: How far a sphere may bulge beyond the surface before radii are
            grown to cover [m]; twice it is the largest triangle edge after subdivision.

    Returns:
        (n, 4) float64 array of ``[x, y, z, r]`` [m], 1 <= n <= max_spheres.

    Raises:
        ValueError: no meshes, a mesh without triangles, or non-positive arguments.
    """
    if max_spheres < 1 or tolerance <= 0:
        raise ValueError(f"need max_spheres >= 1 and tolerance > 0, got {max_spheres}, {tolerance}")
    samples = _Samples(_as_meshes(mesh_or_meshes), tolerance)
    dist = _distance_matrix(samples.candidates, samples.elements)
    fits, tol = [], tolerance
    for attempt in range(_MAX_ATTEMPTS):
        radii = samples.depth + tol
        chosen, complete = _greedy_cover(dist <= radii[:, None].astype(np.float32), radii, max_spheres)
        if complete or (attempt == _MAX_ATTEMPTS - 1 and not fits):
            chosen = chosen or [int(np.argmax(samples.depth))]  # degenerate input: no candidate holds a sample
            fits.append(_refine(samples.candidates[chosen], radii[chosen], samples, _REFINE_ITERATIONS))
        if len(fits) == _COMPLETE_COVERS:
            break
        tol *= _TOLERANCE_GROWTH
    return min(fits, key=lambda f: (round(_union_volume(f), 12), len(f)))


# ----------------------------------------------------------------------------- per geometry, per link


def _drop_contained(spheres: np.ndarray) -> np.ndarray:
    """Remove spheres lying completely inside another sphere of the set."""
    d = np.linalg.norm(spheres[:, None, :3] - spheres[None, :, :3], axis=-1)
    inside = d + spheres[:, None, 3] <= spheres[None, :, 3] + 1e-12  # [i, j]: i inside j
    np.fill_diagonal(inside, False)
    idx = np.arange(len(spheres))
    # of two identical spheres keep the first one
    redundant = (inside & ((~inside.T) | (idx[None, :] < idx[:, None]))).any(axis=1)
    return spheres[~redundant]


def fit_geometry_spheres(
    geom: UrdfGeometry, *, tolerance: float = DEFAULT_TOLERANCE, max_spheres: int = DEFAULT_MAX_SPHERES
) -> np.ndarray:
    """Spheres covering one URDF collision geometry, in the LINK frame.

    Spheres and capsules use the closed-form axis fit; cylinders and boxes the better
    (smaller union volume) of the closed-form fit and a set-cover fit with the same
    number of spheres; meshes the set cover (:func:`fit_spheres`).

    Args:
        geom: The geometry.
        tolerance: Bulge allowed beyond the surface [m] (see :func:`fit_spheres`).
        max_spheres: Sphere budget for set-cover fits.

    Returns:
        (n, 4) array ``[x, y, z, r]`` in the link frame [m].
    """
    analytic = _analytic_spheres(geom, tolerance)
    if analytic is None:
        return fit_spheres(geometry_to_mesh(geom), max_spheres=max_spheres, tolerance=tolerance)
    if geom.kind in ("box", "cylinder") and len(analytic) > 1:
        local = UrdfGeometry(geom.kind, geom.size, np.eye(4))
        greedy = fit_spheres(geometry_to_mesh(local), max_spheres=len(analytic), tolerance=tolerance)
        if _union_volume(greedy) < _union_volume(analytic):
            analytic = greedy
    return _transform_spheres(analytic, geom.origin)


def _fit_link(geoms: Sequence[UrdfGeometry], tolerance: float, max_spheres: int) -> np.ndarray:
    tol = tolerance
    for _ in range(_MAX_ATTEMPTS):
        parts = [fit_geometry_spheres(g, tolerance=tol, max_spheres=max_spheres) for g in geoms]
        spheres = _drop_contained(np.concatenate(parts))
        if len(spheres) <= max_spheres:
            return spheres
        tol *= _TOLERANCE_GROWTH
    return spheres


def fit_robot_spheres(
    urdf_robot: UrdfRobot,
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    max_spheres_per_link: int = DEFAULT_MAX_SPHERES,
    links: Iterable[str] | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
    """Fit spheres to every link that has collision geometry.

    Each geometry of a link is fitted on its own (:func:`fit_geometry_spheres`);
    spheres inside other spheres are dropped; if a link ends up with more than
    ``max_spheres_per_link`` spheres the tolerance grows by 1.5x and the link is
    refitted.

    Args:
        urdf_robot: The parsed robot.
        tolerance: Bulge allowed beyond the surface [m].
        max_spheres_per_link: Sphere budget per link.
        links: Fit only these links (default: all with collision geometry).

    Returns:
        ``(spheres, quality)``: ``spheres[link]`` is an (n, 4) array ``[x, y, z, r]``
        in the link frame [m]; ``quality[link]`` is :func:`fit_quality`'s dict plus
        ``num_spheres``.
    """
    names = [n for n, g in urdf_robot.links.items() if g] if links is None else list(links)
    spheres, quality = {}, {}
    for name in names:
        geoms = urdf_robot.links[name]
        if not geoms:
            continue
        spheres[name] = _fit_link(geoms, tolerance, max_spheres_per_link)
        q = fit_quality(spheres[name], [geometry_to_mesh(g) for g in geoms])
        quality[name] = {**q, "num_spheres": len(spheres[name])}
    return spheres, quality


# ----------------------------------------------------------------------------- quality


def fit_quality(
    spheres: np.ndarray,
    mesh: trimesh.Trimesh | Iterable[trimesh.Trimesh],
    *,
    samples: int = 20_000,
    seed: int = 0,
    grid_points: int = 200_000,
) -> dict[str, float]:
    """How well a sphere set covers a mesh (or the union of meshes).

    Args:
        spheres: (n, 4) ``[x, y, z, r]`` [m].
        mesh: The geometry, in the spheres' frame.
        samples: Number of area-weighted surface samples (fixed ``seed``).
        grid_points: Nodes of the volume grid (about; regular, fixed offset).

    Returns:
        ``coverage``: fraction of the surface samples inside the union of spheres;
        ``over_approximation``: volume(union of spheres) / volume(union of meshes),
        both counted on the same grid (>= 1 for a covering fit).
    """
    spheres = np.asarray(spheres, dtype=float).reshape(-1, 4)
    meshes = _as_meshes(mesh)
    combined = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
    points, _ = trimesh.sample.sample_surface(combined, samples, seed=seed)
    coverage = float(_in_union(spheres, np.asarray(points)).mean())
    lo, hi = _bounds(spheres, meshes)
    axes = _grid_axes(lo, hi, _pitch_for(lo, hi, grid_points))
    in_mesh = int(_inside_grid(meshes, axes).sum())
    in_spheres = int(_in_union(spheres, _grid_nodes(axes)).sum())
    over = in_spheres / in_mesh if in_mesh else math.inf
    return {"coverage": coverage, "over_approximation": float(over)}


# ----------------------------------------------------------------------------- kinematics and pairs


def _joint_motion(joint: UrdfJoint, q: float) -> np.ndarray:
    t = np.eye(4)
    if joint.type in ("revolute", "continuous"):
        t[:3, :3] = trimesh.transformations.rotation_matrix(q, joint.axis)[:3, :3]
    elif joint.type == "prismatic":
        t[:3, 3] = q * joint.axis
    return t


def _joint_value(joint: UrdfJoint, q: dict[str, float]) -> float:
    if joint.mimic is not None:
        master, mult, offset = joint.mimic
        return mult * q.get(master, 0.0) + offset
    return q.get(joint.name, 0.0)


def link_poses(urdf_robot: UrdfRobot, q: dict[str, float] | None = None) -> dict[str, np.ndarray]:
    """Forward kinematics of every link.

    Args:
        urdf_robot: The robot.
        q: Joint values by joint name [rad or m]; missing joints are 0.

    Returns:
        ``{link: (4, 4) pose in the root frame}``.
    """
    q = q or {}
    poses = {urdf_robot.root: np.eye(4)}
    children: dict[str, list[UrdfJoint]] = {}
    for j in urdf_robot.joints:
        children.setdefault(j.parent, []).append(j)
    stack = [urdf_robot.root]
    while stack:
        parent = stack.pop()
        for j in children.get(parent, []):
            poses[j.child] = poses[parent] @ j.origin @ _joint_motion(j, _joint_value(j, q))
            stack.append(j.child)
    return poses


def spheres_overlap(a: np.ndarray, pose_a: np.ndarray, b: np.ndarray, pose_b: np.ndarray, margin: float = 0.0) -> bool:
    """Whether any sphere of set ``a`` (in frame ``pose_a``) comes within ``margin`` [m] of one of ``b``."""
    ca = _transform_spheres(np.asarray(a, float), pose_a)
    cb = _transform_spheres(np.asarray(b, float), pose_b)
    d = np.linalg.norm(ca[:, None, :3] - cb[None, :, :3], axis=-1) - ca[:, None, 3] - cb[None, :, 3]
    return bool((d < margin).any())


def _rigid_groups(robot: UrdfRobot) -> dict[str, str]:
    """Link -> the topmost link of its rigid group (links joined through fixed joints only)."""
    group = {}
    for link in robot.links:
        top = link
        while (j := robot.joint_to(top)) is not None and j.type == "fixed":
            top = j.parent
        group[link] = top
    return group


def _lowest_common_ancestor(robot: UrdfRobot, a: str, b: str) -> str:
    up_b = {b} | {j.parent for j in robot.chain(b)}
    return next(x for x in [a] + [j.parent for j in robot.chain(a)[::-1]] if x in up_b)


def _joints_below(robot: UrdfRobot, top: str, link: str) -> list[UrdfJoint]:
    """Joints from ``top`` down to ``link`` (``top`` must be an ancestor of ``link``)."""
    out = []
    while link != top:
        j = robot.joint_to(link)
        out.append(j)
        link = j.parent
    return out[::-1]


def _path_joints(robot: UrdfRobot, a: str, b: str) -> tuple[str, list[UrdfJoint], list[UrdfJoint]]:
    """(lowest common ancestor, joints from it down to ``a``, joints from it down to ``b``)."""
    top = _lowest_common_ancestor(robot, a, b)
    return top, _joints_below(robot, top, a), _joints_below(robot, top, b)


def _pose_along(joints: Sequence[UrdfJoint], q: dict[str, float]) -> np.ndarray:
    t = np.eye(4)
    for j in joints:
        t = t @ j.origin @ _joint_motion(j, _joint_value(j, q))
    return t


def _joint_range(joint: UrdfJoint) -> tuple[float, float]:
    if math.isfinite(joint.lower) and math.isfinite(joint.upper):
        return joint.lower, joint.upper
    return -math.pi, math.pi


def overlap_fraction(
    urdf_robot: UrdfRobot,
    a: str,
    b: str,
    spheres_a: np.ndarray,
    spheres_b: np.ndarray,
    *,
    samples_per_joint: int = 16,
    margin: float = 0.0,
) -> float:
    """Fraction of configurations in which the spheres of links ``a`` and ``b`` overlap.

    Only the movable joints on the tree path between the links change their relative
    pose; those are sampled on a regular grid over their limits (``samples_per_joint``
    values each, continuous joints over [-pi, pi]).

    Args:
        urdf_robot: The robot.
        a, b: Link names.
        spheres_a, spheres_b: (n, 4) spheres in the links' frames [m].
        samples_per_joint: Grid values per path joint.
        margin: Spheres closer than this count as overlapping [m].

    Returns:
        The fraction in [0, 1].
    """
    _, down_a, down_b = _path_joints(urdf_robot, a, b)
    path = [j for j in down_a + down_b if j.type in MOVABLE_TYPES and j.mimic is None]
    grids = [np.linspace(*_joint_range(j), samples_per_joint) for j in path]
    values = np.stack(np.meshgrid(*grids, indexing="ij"), -1).reshape(-1, len(path)) if path else np.zeros((1, 0))
    hits = 0
    for row in values:
        q = {j.name: float(v) for j, v in zip(path, row, strict=True)}
        rel = np.linalg.inv(_pose_along(down_a, q)) @ _pose_along(down_b, q)
        hits += spheres_overlap(spheres_a, np.eye(4), spheres_b, rel, margin)
    return hits / len(values)


def _movable_joints_between(robot: UrdfRobot, a: str, b: str) -> int:
    """Number of movable joints on the tree path between links ``a`` and ``b``."""
    _, down_a, down_b = _path_joints(robot, a, b)
    return sum(j.type in MOVABLE_TYPES for j in down_a + down_b)


def _structural_pairs(robot: UrdfRobot) -> set[tuple[str, str]]:
    """Pairs adjacent by construction: rigid groups, neighbouring groups, knuckle links."""
    group = _rigid_groups(robot)
    members: dict[str, list[str]] = {}
    for link, top in group.items():
        members.setdefault(top, []).append(link)
    pairs = set()
    for links in members.values():
        pairs |= {(a, b) for a in links for b in links if a != b}
    for j in robot.joints:
        if j.type in MOVABLE_TYPES:
            pairs |= {(a, b) for a in members[group[j.parent]] for b in members[group[j.child]]}
        if j.type in MOVABLE_TYPES and np.linalg.norm(j.origin[:3, 3]) < 1e-9:
            into = robot.joint_to(j.parent)
            if into is not None and into.type in MOVABLE_TYPES:
                pairs.add((into.parent, j.child))
    return pairs


def adjacent_link_pairs(
    urdf_robot: UrdfRobot,
    spheres: dict[str, np.ndarray] | None = None,
    *,
    max_joints: int = 2,
    min_overlap: float = 0.15,
    samples_per_joint: int = 16,
    margin: float = 0.0,
) -> list[tuple[str, str]]:
    """Link pairs that self-collision checking should skip.

    A pair is skipped when

    1. the links are joined through fixed joints only (one rigid group, e.g. link 7,
       flange, hand and fingers), or their rigid groups are joined by one movable
       joint (parent and child);
    2. one link is a *knuckle*: joints A->B and B->C with the B->C joint origin at
       zero offset from B (two joint axes meeting in one point) make (A, C) neighbours;
    3. the links are at most ``max_joints`` movable joints apart and their spheres
       overlap in at least ``min_overlap`` of the configurations of the joints between
       them (:func:`overlap_fraction`): such pairs touch around a shared joint, and
       checking them would forbid most of those joints' range.

    Rule 3 looks at the whole range of the joints in between rather than at one
    reference configuration such as q = 0: a Panda at q = 0 has its hand folded onto
    the forearm, a real collision that must stay checked, while a UR5's wrist 1 and
    wrist 3 spheres touch over most of the wrist 2 range and are never separable.

    Args:
        urdf_robot: The robot.
        spheres: ``{link: (n, 4)}`` in link frames [m]; fitted with the defaults when
            ``None``.
        max_joints: Largest number of movable joints between the links for rule 3.
        min_overlap: Overlapping fraction from which rule 3 skips a pair.
        samples_per_joint: Grid values per joint for rule 3.
        margin: Spheres closer than this count as overlapping in rule 3 [m].

    Returns:
        Sorted ``(a, b)`` pairs of links that both have collision geometry, ``a``
        before ``b`` in URDF order.
    """
    if spheres is None:
        spheres = fit_robot_spheres(urdf_robot)[0]
    spheres = {k: np.asarray(v, float).reshape(-1, 4) for k, v in spheres.items() if len(v)}
    order = {n: i for i, n in enumerate(urdf_robot.links)}
    pairs = {tuple(sorted(p, key=order.get)) for p in _structural_pairs(urdf_robot)}
    names = sorted(spheres, key=order.get)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            if (a, b) in pairs or _movable_joints_between(urdf_robot, a, b) > max_joints:
                continue
            f = overlap_fraction(
                urdf_robot, a, b, spheres[a], spheres[b], samples_per_joint=samples_per_joint, margin=margin
            )
            if f >= min_overlap:
                pairs.add((a, b))
    keep = [p for p in pairs if p[0] in spheres and p[1] in spheres]
    return sorted(keep, key=lambda p: (order[p[0]], order[p[1]]))
