"""The recordings a person opens without Newton: a self-contained HTML player and a GLB snapshot of one frame.

The **HTML player** (:func:`write_html`; ``player.html`` in this package is its template) is one file that any
browser opens from disk: no network, no scripts from elsewhere. It draws each robot's ``<visual>`` geometry as its
URDF gives it (mesh files with their origin and scale, boxes, cylinders, spheres; :mod:`warp_etaik._src.sim.visuals`),
meshes decimated to at most ``max_faces`` triangles each and their vertices quantised to 16 bits, posed at every
recorded frame by the simulated link poses; attachments (held object, sensor, gripper) and obstacles are drawn
from their collision shapes, which is the only geometry they have. A link with no visual, or whose visual mesh
file is missing, is drawn by its collision shapes, and the player lists the missing files. It renders with WebGL
(flat shading, two lights) and falls back to a canvas 2D painter where the browser offers no WebGL.

What the data block of the page holds (``const D = {...};``, base64 arrays little-endian): ``t`` the frame
times, ``poses`` float32 (frames, bodies, 7), ``geoms`` (vertices uint16 over each mesh's box ``lo`` + ``sp``,
triangles uint16 / uint32), ``parts`` (body, geometry, colour key, label, Newton shape index), ``legend``,
``notes``, ``views`` / ``view`` (the views reached by each frame), clearances and tracking errors per frame, the
closest pair of collision shapes per frame (``pair``) and each collision shape's body and label (``shapes``).
"""

from __future__ import annotations

import base64
import json
import logging
from importlib import resources

import numpy as np

from ..model.transforms import pose_to_matrix
from .scene import _COLORS, _PLAYER_COLORS, SceneShape
from .simulate import SimulationResult, _metadata
from .visuals import decimate, part_mesh, urdf_visuals

__all__ = ["DEFAULT_MAX_FACES", "write_glb", "write_html"]

DEFAULT_MAX_FACES = 1500  # triangles per visual mesh in the player
_ROBOTS = ("reference", "tool")
# the player tells the held object, the tool robot's sensor and keep-out volumes (see-through) from other attachments
COLORS = {**_PLAYER_COLORS, "sensor": (0.25, 0.8, 0.78)}
_log = logging.getLogger(__name__)


def write_html(
    system,
    result: SimulationResult,
    path: str,
    views: np.ndarray,
    *,
    package_map: dict[str, str] | None = None,
    max_faces: int = DEFAULT_MAX_FACES,
) -> str:
    """Write the self-contained HTML player of ``result`` (see the module's docstring).

    Args:
        system: The simulated system (its URDFs give the robots' visuals).
        result: What :func:`~warp_etaik.sim.simulate` returned.
        path: The ``.html`` file.
        views: (N,) times [s] the views are reached (``view_times``), for "view k / N".
        package_map: ``{package: folder}`` for ``package://`` mesh URIs of the visuals.
        max_faces: Triangle budget of each visual mesh.

    Returns:
        ``path``.
    """
    if int(max_faces) < 12:
        raise ValueError(f"max_faces: expected at least 12 triangles, got {max_faces}")
    scene = _Scene(max_faces=int(max_faces))
    fallback = _add_robot_visuals(scene, system, result, package_map)
    for s in result.shapes:
        if s.group in _ROBOTS and s.body not in fallback:
            continue
        m = _shape_trimesh(s, max_faces=int(max_faces))
        if s.body < 0:  # split big static faces so the canvas 2D painter's depth sort stays right
            m = _subdivided(m, max_edge=0.2)
        key = s.group if s.group in _ROBOTS else _player_key(system, s)
        scene.add(s.body, m, key, s.label, s.index, cache=None)
    frames_i = _frame_samples(result)
    dn = result.min_distance_newton
    reached = np.searchsorted(views, result.record_t + 1e-9, side="right")  # views reached by each frame
    data = dict(
        meta=_metadata(system, result),
        bodies=list(result.body_labels),
        t=np.round(result.record_t, 4).tolist(),
        poses=_b64(np.asarray(result.body_poses, dtype="<f4")),
        geoms=scene.geoms,
        parts=scene.parts,
        colors=COLORS,
        legend=_legend(system, scene.parts),
        notes=scene.notes,
        views=len(views),
        view=reached.tolist(),
        track=np.round(result.tracking_error[frames_i], 5).tolist(),
        dsph=np.round(result.min_distance_spheres[frames_i], 5).tolist(),
        dnew=None if dn is None else [_json_distance(x) for x in dn[frames_i]],
        pair=None if result.closest_shapes is None else result.closest_shapes[frames_i].tolist(),
        shapes={str(s.index): [s.body, s.label] for s in result.shapes},  # Newton shape -> body, label (for pair)
    )
    template = resources.files("warp_etaik._src.sim").joinpath("player.html").read_text(encoding="utf-8")
    title = f"{system.name}: simulated trajectory".replace("&", "&amp;").replace("<", "&lt;")
    text = template.replace("__TITLE__", title).replace(
        "__DATA__", json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    )
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)
    return path


class _Scene:
    """The player's geometry: unique meshes (``geoms``) and the parts that draw them on bodies (``parts``)."""

    def __init__(self, max_faces: int):
        self.max_faces = max_faces
        self.geoms: list[dict] = []
        self.parts: list[dict] = []
        self.notes: list[str] = []
        self._cache: dict = {}

    def add(self, body: int, mesh, key: str, label: str, index: int = -1, cache=None) -> None:
        if cache is not None and cache in self._cache:
            g = self._cache[cache]
        else:
            g = len(self.geoms)
            self.geoms.append(_encode_mesh(decimate(mesh, self.max_faces)))
            if cache is not None:
                self._cache[cache] = g
        self.parts.append(dict(b=int(body), g=g, k=key, l=label, i=int(index)))


def _add_robot_visuals(scene: _Scene, system, result: SimulationResult, package_map) -> set[int]:
    """Add each robot link's URDF visuals; the bodies to draw by their collision shapes instead (no visual, or only
    missing / unreadable mesh files), with a note per missing file."""
    body_of = {lab: b for b, lab in enumerate(result.body_labels)}
    fallback = set()
    for arm, robot in zip(_ROBOTS, (system.reference, system.tool), strict=True):
        visuals = urdf_visuals(robot.urdf_path, package_map)
        for lab, b in body_of.items():
            owner, _, link = lab.partition("/")
            if owner != arm:
                continue
            drawn, missing = 0, []
            for p in visuals.get(link, []):
                cache = (p.kind, p.size, p.path, p.origin.tobytes())
                mesh = None if p.missing or cache in scene._cache else part_mesh(p)
                if mesh is None and cache not in scene._cache:
                    missing.append(f"visual mesh {p.uri} {'not found' if p.missing else 'unreadable'}")
                    continue
                scene.add(b, mesh, arm, lab, cache=cache)
                drawn += 1
            if drawn == 0:
                fallback.add(b)
            for m in missing:
                note = f"{arm} robot, link {link}: {m}" + (" (drawn by its collision shapes)" if drawn == 0 else "")
                scene.notes.append(note)
                _log.warning("player: %s", note)
    return fallback


def _encode_mesh(mesh) -> dict:
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    lo = v.min(axis=0) if len(v) else np.zeros(3)
    span = np.maximum((v.max(axis=0) if len(v) else np.zeros(3)) - lo, 1e-9)
    q = np.round((v - lo) / span * 65535.0).astype("<u2")
    wide = len(v) >= 65536
    return dict(
        lo=np.round(lo, 6).tolist(),
        sp=np.round(span, 6).tolist(),
        v=_b64(q),
        f=_b64(f.astype("<u4" if wide else "<u2")),
        w=4 if wide else 2,
        n=len(f),
    )


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def _frame_samples(result: SimulationResult) -> np.ndarray:
    """Index of the trajectory sample nearest to each recorded frame."""
    i = np.clip(np.searchsorted(result.t, result.record_t), 0, len(result.t) - 1)
    j = np.clip(i - 1, 0, len(result.t) - 1)
    closer = np.abs(result.t[j] - result.record_t) < np.abs(result.t[i] - result.record_t)
    return np.where(closer, j, i)


def _shape_trimesh(shape: SceneShape, *, max_faces: int | None = None):
    """A trimesh of a collision shape in its body frame (meshes decimated to ``max_faces``)."""
    import trimesh

    s = shape.size
    if shape.kind == "box":
        m = trimesh.creation.box(extents=[2 * s[0], 2 * s[1], 2 * s[2]])
    elif shape.kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=2, radius=s[0])
    elif shape.kind == "capsule":
        m = trimesh.creation.capsule(height=2 * s[1], radius=s[0], count=[20, 10] if max_faces else [24, 12])
    elif shape.kind == "cylinder":
        m = trimesh.creation.cylinder(radius=s[0], height=2 * s[1], sections=20 if max_faces else 32)
    elif shape.kind == "mesh":
        m = trimesh.Trimesh(shape.vertices, shape.faces, process=False)
        if max_faces:
            m = decimate(m, max_faces)
    else:  # plane: a 4 m square
        m = trimesh.creation.box(extents=[4.0, 4.0, 1e-3])
    m.apply_transform(pose_to_matrix(np.asarray(shape.pose)))
    return m


def _subdivided(mesh, max_edge: float):
    """The mesh with every edge shorter than ``max_edge`` [m] (same surface, more triangles)."""
    import trimesh

    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max_edge)
    return trimesh.Trimesh(v, f, process=False)


def view_times(result: SimulationResult, given) -> np.ndarray:
    """Times [s] the views are reached: ``given`` checked, or the starts of the commanded trajectory's holds."""
    if given is not None:
        v = np.asarray(given, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(v)) or np.any(np.diff(v) < 0):
            raise ValueError(f"view_times: expected finite, non-decreasing arrival times [s], got {v.tolist()}")
        return v
    still = np.all(np.diff(result.q_target, axis=0) == 0.0, axis=1)  # sample i+1 repeats sample i
    starts = np.nonzero(still & ~np.concatenate([[False], still[:-1]]))[0]
    return result.t[starts]


def _player_key(system, shape: SceneShape) -> str:
    """The player's colour of a non-robot shape: ``"world"`` for obstacles; for attachments ``"keepout"`` where it
    ignores its own arm (a volume around it, drawn see-through), ``"object"`` at the reference TCP (the held
    object), ``"sensor"`` on the tool robot, else ``"attachment"``."""
    if shape.group != "attachment":
        return shape.group
    att = next((a for a in system.attachments if f"{a.arm}/{a.name}" == shape.label), None)
    if att is None:
        return "attachment"
    if att.ignore_arm:
        return "keepout"
    if att.arm == "reference" and att.link == "tcp":
        return "object"
    return "sensor" if att.arm == "tool" else "attachment"


def _legend(system, parts: list[dict]) -> list[list[str]]:
    """``[[colour key, text], ...]``: what each colour of the player shows, for the keys in use."""
    names: dict[str, list[str]] = {}
    for p in parts:
        names.setdefault(p["k"], [])
        if p["k"] not in _ROBOTS and (n := p["l"].split("/", 1)[-1]) not in names[p["k"]]:
            names[p["k"]].append(n)
    holds = ", holds the object" if "object" in names else ""
    carries = ", carries the sensor" if "sensor" in names else ""
    text = {
        "reference": f"reference robot ({system.reference.name}{holds})",
        "tool": f"tool robot ({system.tool.name}{carries})",
        "object": "held object: " + ", ".join(names.get("object", [])),
        "sensor": "sensor: " + ", ".join(names.get("sensor", [])),
        "attachment": "attachments: " + ", ".join(names.get("attachment", [])),
        "keepout": "keep-out volume (see-through): " + ", ".join(names.get("keepout", [])),
        "world": "obstacles: " + ", ".join(names.get("world", [])),
    }
    order = ("reference", "tool", "object", "sensor", "attachment", "keepout", "world")
    return [[k, text[k]] for k in order if k in names] + [["hit", "penetrating pair (while it penetrates)"]]


def _json_distance(x: float):
    """NaN (not checked) -> None, inf (nothing within the gap) -> 1e9, else rounded."""
    return None if np.isnan(x) else 1e9 if np.isinf(x) else round(float(x), 5)


def write_glb(result: SimulationResult, path: str, frame: int | None) -> str:
    """A static GLB snapshot (trimesh) of the collision shapes at recorded frame ``frame`` (default: the frame of
    smallest Newton clearance, else the last frame)."""
    import trimesh

    if frame is None:
        d = result.min_distance_newton
        if d is not None and np.isfinite(d).any():
            frame = int(np.argmin(np.abs(result.record_t - result.t[int(np.nanargmin(d))])))
        else:
            frame = len(result.record_t) - 1
    if not 0 <= frame < len(result.record_t):
        raise ValueError(f"frame must be in [0, {len(result.record_t)}), got {frame}")
    scene = trimesh.Scene()
    for k, s in enumerate(result.shapes):
        m = _shape_trimesh(s)
        if s.body >= 0:
            m.apply_transform(pose_to_matrix(result.body_poses[frame, s.body]))
        m.visual.face_colors = [int(255 * c) for c in _COLORS[s.group]] + [255]
        scene.add_geometry(m, node_name=f"{k}_{s.label}")
    scene.export(path, file_type="glb")
    return path
