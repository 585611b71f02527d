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
* ``link_pairs.adjacent_link_pairs`` lists the link pairs self-collision checking skips.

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

from .meshes import _as_meshes, _grid_axes, _grid_nodes, _inside_grid, _pitch_for, geometry_to_mesh
from .urdf import UrdfGeometry, UrdfRobot

__all__ = [
    "DEFAULT_MAX_SPHERES",
    "DEFAULT_TOLERANCE",
    "FIT_METHOD",
    "FIT_VERSION",
    "fit_geometry_spheres",
    "fit_quality",
    "fit_robot_spheres",
    "fit_spheres",
]

DEFAULT_TOLERANCE = 0.01  # m: how far the union may bulge beyond a surface
DEFAULT_MAX_SPHERES = 12  # per fitted mesh and per link
FIT_VERSION = "1"  # bump when a fit or the pair rules change: part of any sphere-cache key
FIT_METHOD = "analytic primitives + greedy set cover (inscribed radius + tolerance); radii grown to hold every triangle"

_COVER_EPS = 1e-9  # m: numerical slack of the coverage test
_MAX_SURFACE_SAMPLES = 5000
_MAX_CANDIDATES = 1500
_MAX_INTERIOR_SAMPLES = 1500
_TARGET_TRIANGLES = 6000
_TOLERANCE_GROWTH = 1.5
_MAX_ATTEMPTS = 10
_REFINE_ITERATIONS = 8
_MAX_BALL_POINTS = 256
_COMPLETE_COVERS = 3  # complete covers (at growing tolerance) compared by volume


# ----------------------------------------------------------------------------- grids and inside tests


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
