"""Recordings of simulated trajectories: Newton's USD and file viewers, an HTML player, a GLB snapshot.

What :func:`~warp_etaik.sim.simulate` returns is written as

* a **USD stage** through Newton's ``newton.viewer.ViewerUSD`` (Z up, metres; one prim per
  shape of the robots' URDF visuals, the obstacles and the attachments, time-sampled at one
  time code per recorded frame; ``.usd`` / ``.usdc`` / ``.usda``),
* a **Newton recording** through ``newton.viewer.ViewerFile`` (``.json``: the display model
  and one state per recorded frame, plus the frame times; ``.bin`` where ``cbor2`` is
  installed), which :func:`~warp_etaik._src.sim.replay.load_recording` reads back and
  :func:`~warp_etaik._src.sim.replay.view` (``warp-etaik view OUT_DIR``) replays in Newton's browser
  viewer (viser) or its OpenGL window (:mod:`warp_etaik._src.sim.replay`; both re-exported here),
* a **self-contained HTML player** (``.html``, :mod:`warp_etaik._src.sim.player`): no Newton viewer writes a file a
  browser opens from disk,
* a **GLB snapshot** of one frame (``.glb``, trimesh; :mod:`warp_etaik._src.sim.player`).

The recordings draw a *display model*: the system rebuilt as in
:func:`~warp_etaik.sim.build_newton_model`, but with each URDF's ``<visual>`` geometry (its
collision geometry where a link has no visual), coloured by arm. Its bodies are those of the
simulated model (every URDF link is one body), so the simulated body poses drive it
unchanged. See ``docs/simulation.md``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .replay import (  # reading back and replaying; re-exported here, where the recordings are written
    _KEY,
    RECORDING_SUFFIX,
    Recording,
    _importable,
    _quiet_viewer_logs,
    find_recordings,
    load_recording,
    view,
)
from .scene import (
    _ARM_NAMES,
    _PLAYER_COLORS,
    _WORLD,
    _add_arm,
    _add_attachments,
    _add_obstacles,
    _ImportMaps,
)
from .simulate import SimulationResult, _metadata

__all__ = [
    "DisplayModel",
    "Recording",
    "RECORDING_SUFFIX",
    "build_display_model",
    "find_recordings",
    "load_recording",
    "view",
    "write_newton_recording",
    "write_recording",
    "write_usd",
]

_KEEPOUT_OPACITY = 0.25


# ---------------------------------------------------------------------- display model
@dataclass(eq=False)
class DisplayModel:
    """A system rebuilt for drawing (URDF visuals, obstacles, attachments), with its shape labels.

    Attributes:
        model: The finalized ``newton.Model`` (same bodies, in the same order, as the simulated model).
        shape_labels: (shape_count,) ``"reference/<link>"``, ``"tool/<link>"``, ``"<arm>/<attachment>"`` or
            ``"world/<obstacle>"`` per Newton shape.
        shape_groups: (shape_count,) ``"reference"``, ``"tool"``, ``"attachment"``, ``"keepout"`` or ``"world"``.
        body_labels: (body_count,) ``"reference/<link>"`` / ``"tool/<link>"`` per body.
    """

    model: object
    shape_labels: list[str]
    shape_groups: list[str]
    body_labels: list[str]
    _state: object = field(default=None, repr=False)

    def state_at(self, body_q: np.ndarray):
        """A ``newton.State`` holding only ``body_q`` (bodies, 7) [x y z qx qy qz qw] (reused between calls)."""
        import newton
        import warp as wp

        if self._state is None:
            self._state = newton.State()
            self._state.body_q = wp.zeros(self.model.body_count, dtype=wp.transform, device=self.model.device)
        self._state.body_q.assign(np.asarray(body_q, dtype=np.float32))
        return self._state


def build_display_model(system, *, device="cpu", package_map: dict[str, str] | None = None) -> DisplayModel:
    """The system as a Newton model for drawing: each URDF with its ``<visual>`` shapes (meshes as the URDF gives
    them; Newton shows a link's collision shapes only where it has no visual), the obstacles and the attachments,
    coloured reference blue, tool orange, attachments green, obstacles grey, keep-out volumes see-through.

    Args:
        system: A :class:`~warp_etaik.DualArmSystem`.
        device: Warp device of the model.
        package_map: ``{package: folder}`` for ``package://`` mesh URIs.

    Returns:
        The :class:`DisplayModel`.
    """
    import newton

    main = newton.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    maps = _ImportMaps()
    for arm_id, robot in enumerate((system.reference, system.tool)):
        _add_arm(main, maps, arm_id, robot, (0.0, 0.0, 0.0), 0.0, package_map, visuals=True)
    _add_obstacles(main, system.obstacles, maps.owners)
    _add_attachments(main, system, maps.link_body, maps.owners, 0.0)
    model = main.finalize(device=device)
    labels, groups = [], []
    bodies = model.shape_body.numpy()
    for s, (arm, idx, att) in enumerate(maps.owners):
        if arm == _WORLD:
            labels.append(f"world/{system.obstacles[idx].name}")
            groups.append("world")
        elif att >= 0:
            a = system.attachments[att]
            labels.append(f"{a.arm}/{a.name}")
            groups.append("keepout" if a.ignore_arm else "attachment")
        else:
            labels.append(maps.body_labels[int(bodies[s])])
            groups.append(_ARM_NAMES[arm])
    colors = np.array([_PLAYER_COLORS[g] for g in groups], dtype=np.float32)
    if model.shape_color is not None:
        model.shape_color.assign(colors)
    if getattr(model, "shape_opacity", None) is not None:
        opacity = model.shape_opacity.numpy()
        opacity[[g == "keepout" for g in groups]] = _KEEPOUT_OPACITY
        model.shape_opacity.assign(opacity)
    return DisplayModel(model=model, shape_labels=labels, shape_groups=groups, body_labels=list(maps.body_labels))


def _display_for(system, result: SimulationResult, display: DisplayModel | None) -> DisplayModel:
    display = display if display is not None else build_display_model(system)
    if display.body_labels != list(result.body_labels):
        raise ValueError(f"recording: the display model's {len(display.body_labels)} bodies are not the simulated "
                         f"model's {len(result.body_labels)} (was the result simulated on this system?)")
    return display


def _frame_rate(result: SimulationResult) -> float:
    """Recorded frames per second: ``1 / record_every`` (30 for a single frame)."""
    if len(result.record_t) < 2:
        return 30.0
    return round(1.0 / float(np.median(np.diff(result.record_t))), 6)


def _log_frames(display: DisplayModel, result: SimulationResult, viewers, fps: float) -> None:
    """Log every recorded frame to each viewer (frame ``k`` at time ``k / fps``: time code ``k`` of a USD stage)."""
    for v in viewers:
        v.set_model(display.model)
    for k in range(len(result.record_t)):
        state = display.state_at(result.body_poses[k])
        for v in viewers:
            v.begin_frame(k / fps)
            v.log_state(state)
            v.end_frame()


# ---------------------------------------------------------------------- USD (ViewerUSD)
def write_usd(system, result: SimulationResult, path: str, *, display: DisplayModel | None = None) -> str:
    """A time-sampled USD stage of the recorded frames, written by Newton's ``ViewerUSD``.

    Z up, metres, ``1 / record_every`` time codes per second, frame ``k`` at time code ``k`` (so the
    samples span the trajectory's duration, the last frame clipped to its end). Newton names the shape
    prims ``/root/model/shapes/<batch>/instance_<i>``; each carries ``customData``
    ``warp_etaik:label`` (``"reference/<link>"``, ``"world/<obstacle>"``...) and ``warp_etaik:group``.
    The root layer's ``customLayerData["warp_etaik"]`` holds the run's metadata (JSON) and the
    frame times [s]. Needs ``usd-core``.

    Args:
        system: The simulated system.
        result: What :func:`~warp_etaik.sim.simulate` returned.
        path: ``.usd``, ``.usdc`` or ``.usda`` file.
        display: A :func:`build_display_model` of ``system`` to reuse (built otherwise).

    Returns:
        ``path``.

    Raises:
        ImportError: ``pxr`` (usd-core) is not installed.
    """
    import newton.viewer

    display = _display_for(system, result, display)
    fps = _frame_rate(result)
    path = os.path.abspath(str(path))
    with _quiet_viewer_logs():
        viewer = newton.viewer.ViewerUSD(path, fps=fps, up_axis="Z", num_frames=None)
        _log_frames(display, result, [viewer], fps)
        _label_usd_prims(viewer, display)
        meta = dict(_metadata(system, result), frame_times=np.round(result.record_t, 6).tolist())
        viewer.stage.GetRootLayer().customLayerData = {_KEY: json.dumps(meta)}
        viewer.close()
    return path


def _label_usd_prims(viewer, display: DisplayModel) -> None:
    """customData ``warp_etaik:label`` / ``warp_etaik:group`` on each shape prim (Newton names them by batch)."""
    batches = getattr(viewer, "_shape_instances", {}) or {}
    for batch in batches.values():
        base = viewer._get_path(batch.name)
        for i, s in enumerate(batch.model_shapes):
            prim = viewer.stage.GetPrimAtPath(f"{base}/instance_{i}")
            if prim:
                prim.SetCustomDataByKey("warp_etaik:label", display.shape_labels[int(s)])
                prim.SetCustomDataByKey("warp_etaik:group", display.shape_groups[int(s)])


# ---------------------------------------------------------------------- Newton recording (ViewerFile)
def write_newton_recording(system, result: SimulationResult, path: str, *,
                           display: DisplayModel | None = None) -> str:
    """A replayable Newton recording of the recorded frames, written by ``newton.viewer.ViewerFile``.

    The file holds the display model and one state (``body_q``, (bodies, 7)) per recorded frame, as
    Newton writes them, plus a top-level ``"warp_etaik"`` entry Newton's reader ignores: ``t``
    (frames,) frame times [s], ``body_labels``, ``shape_labels``, ``shape_groups`` and the run's
    metadata. Read it back with :func:`load_recording` (or Newton's ``ViewerFile.load_recording``).

    Args:
        system: The simulated system.
        result: What :func:`~warp_etaik.sim.simulate` returned.
        path: ``.json`` file (``.bin``, CBOR, where ``cbor2`` is installed).
        display: A :func:`build_display_model` of ``system`` to reuse (built otherwise).

    Returns:
        ``path``.
    """
    import newton.viewer

    ext = os.path.splitext(str(path))[1].lower()
    if ext not in (".json", ".bin"):
        raise ValueError(f"write_newton_recording: {path!r}: use a .json (or .bin) file")
    display = _display_for(system, result, display)
    if os.path.exists(str(path)):
        os.remove(str(path))
    with _quiet_viewer_logs():
        viewer = newton.viewer.ViewerFile(str(path), auto_save=False)
        _log_frames(display, result, [viewer], _frame_rate(result))
        viewer.close()  # saves the model and the logged states
    if not os.path.isfile(str(path)):  # ViewerFile logs a failed save instead of raising
        raise OSError(f"write_newton_recording: Newton's ViewerFile did not write {path!r}")
    extra = dict(t=np.round(result.record_t, 6).tolist(), body_labels=list(result.body_labels),
                 shape_labels=display.shape_labels, shape_groups=display.shape_groups,
                 meta=_metadata(system, result))
    _add_entry(str(path), extra)
    return str(path)


def _add_entry(path: str, extra: dict) -> None:
    """Add the ``"warp_etaik"`` entry to a recording Newton wrote."""
    if path.lower().endswith(".bin"):
        import cbor2

        with open(path, "rb") as f:
            data = cbor2.loads(f.read())
        data[_KEY] = extra
        with open(path, "wb") as f:
            f.write(cbor2.dumps(data))
        return
    with open(path, encoding="utf-8") as f:
        data = json.load(f)
    data[_KEY] = extra
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, separators=(",", ":"), allow_nan=False)


# ---------------------------------------------------------------------- all formats
def write_recording(system, result: SimulationResult, path: str, *, frame: int | None = None,
                    view_times=None, package_map: dict[str, str] | None = None,
                    max_faces: int | None = None) -> list[str]:
    """Write a recording a person can open without this library (and one Newton replays).

    Formats by extension:

    * ``.html``: self-contained animated player (:func:`warp_etaik._src.sim.player.write_html`; WebGL, a canvas 2D
      fallback, no network): the robots' URDF ``<visual>`` geometry (mesh files decimated to ``max_faces``
      triangles each), the attachments and obstacles; drag to orbit, wheel to zoom, play/pause, time slider;
      shows time, "view k / N", clearance and tracking error, a legend of the colours (reference and tool
      robot, held object, sensor, other attachments, obstacles, keep-out volumes), colours the closest pair
      red while penetrating; keep-out volumes are see-through and a checkbox hides them; mesh files that are
      missing are listed (their links drawn by their collision shapes). Open in any web browser.
    * ``.usd`` / ``.usdc`` / ``.usda``: USD stage written by Newton's ``ViewerUSD``
      (:func:`write_usd`; the URDF visuals, time-sampled); needs ``usd-core``. Open with
      usdview, Omniverse, Blender or Houdini.
    * ``.json`` / ``.bin``: Newton recording written by Newton's ``ViewerFile``
      (:func:`write_newton_recording`); replay with ``warp-etaik view``.
    * ``.glb``: static snapshot of one frame (default: the frame of smallest Newton
      clearance, else the last frame) via trimesh; any glTF viewer.
    * no extension: ``<path>.html``, ``<path>.recording.json`` and, when ``pxr`` is importable,
      ``<path>.usdc``.

    Args:
        system: The simulated system (its name and joint names go into the metadata).
        result: What :func:`~warp_etaik.sim.simulate` returned.
        path: Output file.
        frame: Recorded frame index for ``.glb`` snapshots.
        view_times: (N,) times [s] at which the trajectory reaches its views, in visiting order (a scan's
            ``arrive`` times), for the player's "view k / N" (k: the views reached so far). Default: the
            starts of the holds of the commanded trajectory (two or more identical samples in a row, as a
            scan's dwell at each view); no marker when it has none.
        package_map: ``{package: folder}`` for ``package://`` mesh URIs of the URDF visuals.
        max_faces: Triangle budget of each visual mesh in the HTML player (default
            :data:`warp_etaik._src.sim.player.DEFAULT_MAX_FACES`).

    Returns:
        The written file paths.

    Raises:
        ValueError: unknown extension, ``view_times`` not finite and non-decreasing. ImportError: USD requested
        without ``pxr``.
    """
    root, ext = os.path.splitext(str(path))
    ext = ext.lower()
    if ext == "":
        display = build_display_model(system, package_map=package_map)
        out = [write_recording(system, result, root + ".html", view_times=view_times, package_map=package_map,
                               max_faces=max_faces)[0],
               write_newton_recording(system, result, root + RECORDING_SUFFIX, display=display)]
        if _importable("pxr"):
            out.append(write_usd(system, result, root + ".usdc", display=display))
        return out
    folder = os.path.dirname(os.path.abspath(str(path)))
    os.makedirs(folder, exist_ok=True)
    if ext in (".html", ".htm"):
        from . import player

        player.write_html(system, result, str(path), player.view_times(result, view_times), package_map=package_map,
                          max_faces=player.DEFAULT_MAX_FACES if max_faces is None else max_faces)
    elif ext in (".usd", ".usdc", ".usda"):
        write_usd(system, result, str(path), display=build_display_model(system, package_map=package_map))
    elif ext in (".json", ".bin"):
        write_newton_recording(system, result, str(path), display=build_display_model(system, package_map=package_map))
    elif ext == ".glb":
        from .player import write_glb

        write_glb(result, str(path), frame)
    else:
        raise ValueError(f"write_recording: unknown format {ext!r} (use .html, .usd, .usdc, .usda, .json, .bin "
                         "or .glb)")
    return [str(path)]
