"""Collision geometry as triangle meshes, and the grids and inside tests that sphere fitting samples them with
(metres).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import trimesh

from .urdf import UrdfGeometry

__all__ = ["geometry_to_mesh"]


_GRID_OFFSET = np.array([0.5127, 0.4861, 0.5309])  # grid nodes avoid mesh vertices and edges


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
