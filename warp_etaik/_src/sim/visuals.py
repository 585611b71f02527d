"""The ``<visual>`` geometry of a URDF as triangle meshes: what the HTML player draws of each robot.

:func:`urdf_visuals` reads every link's ``<visual>`` elements (origin, box / cylinder / sphere / capsule or a mesh
file with its scale), resolving ``package://`` and relative mesh paths as
:func:`~warp_etaik._src.model.urdf.parse_urdf` does;
a mesh file that cannot be found is kept as a *missing* part instead of raising, so that a recording of a system
whose visual meshes are not all on disk still draws the rest. :func:`part_mesh` turns one part into a
``trimesh.Trimesh`` in its link frame (``None`` for a missing or unreadable mesh file) and :func:`decimate`
shrinks a mesh to a face budget by vertex clustering (no extra dependency).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from ..model.urdf import UrdfError, _floats, _origin, resolve_package_path

__all__ = ["VisualPart", "decimate", "part_mesh", "urdf_visuals"]


@dataclass(frozen=True)
class VisualPart:
    """One ``<visual>`` of a URDF link.

    Attributes:
        link: The link's name.
        kind: ``"box"``, ``"sphere"``, ``"cylinder"``, ``"capsule"`` or ``"mesh"``.
        size: Box: full extents (3,); sphere: (radius,); cylinder / capsule: (radius, length) [m]; mesh: scale (3,).
        origin: (4, 4) the geometry in the link frame.
        uri: The mesh's ``filename`` as the URDF writes it (``None`` for primitives).
        path: The mesh file resolved on disk; ``None`` for primitives and for a mesh file that was not found.
    """

    link: str
    kind: str
    size: tuple
    origin: np.ndarray
    uri: str | None = None
    path: str | None = None

    @property
    def missing(self) -> bool:
        """A mesh part whose file is not on disk."""
        return self.kind == "mesh" and self.path is None


def urdf_visuals(urdf_path: str, package_map: dict[str, str] | None = None) -> dict[str, list[VisualPart]]:
    """``{link: [VisualPart, ...]}`` for every link of the URDF that has ``<visual>`` elements (file order).

    Raises:
        UrdfError: the file does not parse, or a ``<visual>`` has no geometry or one this reader does not know.
    """
    try:
        root = ET.parse(urdf_path).getroot()
    except (OSError, ET.ParseError) as e:
        raise UrdfError(f"{urdf_path}: cannot read the URDF ({e})") from None
    out: dict[str, list[VisualPart]] = {}
    for link in root.findall("link"):
        name = link.get("name", "")
        parts = [_part(v, name, urdf_path, package_map) for v in link.findall("visual")]
        if parts:
            out[name] = parts
    return out


def _part(vis, link: str, urdf_path: str, package_map) -> VisualPart:
    where = f"{urdf_path}: link {link!r} visual"
    geo = vis.find("geometry")
    if geo is None or len(geo) == 0:
        raise UrdfError(f"{where}: <geometry> is missing or empty")
    g, origin = geo[0], _origin(vis, where)
    try:
        if g.tag == "box":
            return VisualPart(link, "box", _floats(g.get("size"), 3, f"{where} box size"), origin)
        if g.tag == "sphere":
            return VisualPart(link, "sphere", _floats(g.get("radius"), 1, f"{where} sphere radius"), origin)
        if g.tag in ("cylinder", "capsule"):
            r = _floats(g.get("radius"), 1, f"{where} {g.tag} radius")[0]
            length = _floats(g.get("length") or g.get("height"), 1, f"{where} {g.tag} length")[0]
            return VisualPart(link, g.tag, (r, length), origin)
        if g.tag == "mesh":
            uri = g.get("filename") or ""
            scale = _floats(g.get("scale"), 3, f"{where} mesh scale", (1.0, 1.0, 1.0))
            try:
                path = resolve_package_path(uri, urdf_path, package_map) if uri else None
            except UrdfError:
                path = None
            return VisualPart(link, "mesh", scale, origin, uri=uri, path=path)
    except UrdfError as e:
        raise UrdfError(str(e) if str(e).startswith(urdf_path) else f"{where}: {e}") from None
    raise UrdfError(f"{where}: unsupported geometry <{g.tag}>")


def part_mesh(part: VisualPart, *, sections: int = 24):
    """The part as a ``trimesh.Trimesh`` in its link frame (scale and origin applied); ``None`` when its mesh file is
    missing, unreadable or holds no triangles."""
    import trimesh

    s = part.size
    if part.kind == "box":
        m = trimesh.creation.box(extents=list(s))
    elif part.kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=2, radius=s[0])
    elif part.kind == "cylinder":
        m = trimesh.creation.cylinder(radius=s[0], height=s[1], sections=sections)
    elif part.kind == "capsule":
        m = trimesh.creation.capsule(height=s[1], radius=s[0], count=[sections, sections // 2])
    else:
        if part.path is None or not os.path.isfile(part.path):
            return None
        try:
            loaded = trimesh.load(part.path, force="mesh")
        except Exception:  # noqa: BLE001 - any loader failure (format, codec, damaged file) means "no mesh"
            return None
        if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
            return None
        m = trimesh.Trimesh(
            np.asarray(loaded.vertices, dtype=np.float64) * np.asarray(s, dtype=np.float64),
            np.asarray(loaded.faces),
            process=False,
        )
    m.apply_transform(part.origin)
    return m


def decimate(mesh, max_faces: int):
    """The mesh with at most ``max_faces`` triangles, by vertex clustering on ever coarser grids (each cell's
    vertices merged into their mean, collapsed and repeated triangles dropped); meshes within the budget are
    returned as they are. The winding of the kept triangles is the input's."""
    import trimesh

    if len(mesh.faces) <= max_faces:
        return mesh
    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    lo = v.min(axis=0)
    extent = max(float(np.max(v.max(axis=0) - lo)), 1e-9)
    best = None
    for cells in (200, 160, 128, 100, 80, 64, 50, 40, 32, 25, 20, 16, 12, 9, 6, 4):
        key = np.floor((v - lo) / (extent / cells)).astype(np.int64)
        _, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        count = np.bincount(inv)
        nv = np.zeros((len(count), 3))
        np.add.at(nv, inv, v)
        nv /= count[:, None]
        nf = inv[f]
        nf = nf[(nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 0] != nf[:, 2])]
        _, first = np.unique(np.sort(nf, axis=1), axis=0, return_index=True)
        nf = nf[np.sort(first)]
        best = (nv, nf)
        if len(nf) <= max_faces:
            break
    nv, nf = best
    used = np.unique(nf)
    remap = np.full(len(nv), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return trimesh.Trimesh(nv[used], remap[nf], process=False)
