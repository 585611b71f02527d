"""Recordings of simulated trajectories: Newton's USD and file viewers, an HTML player, a GLB snapshot, replay.

What :func:`~warp_etaik.sim.simulate` returns is written as

* a **USD stage** through Newton's ``newton.viewer.ViewerUSD`` (Z up, metres; one prim per
  shape of the robots' URDF visuals, the obstacles and the attachments, time-sampled at one
  time code per recorded frame; ``.usd`` / ``.usdc`` / ``.usda``),
* a **Newton recording** through ``newton.viewer.ViewerFile`` (``.json``: the display model
  and one state per recorded frame, plus the frame times; ``.bin`` where ``cbor2`` is
  installed), which :func:`load_recording` reads back and :func:`view`
  (``warp-etaik view OUT_DIR``) replays in Newton's browser viewer (viser) or its OpenGL
  window,
* a **self-contained HTML player** (``.html``; ``player.html`` in this package is its
  template): no Newton viewer writes a file a browser opens from disk,
* a **GLB snapshot** of one frame (``.glb``, trimesh).

The recordings draw a *display model*: the system rebuilt as in
:func:`~warp_etaik.sim.build_newton_model`, but with each URDF's ``<visual>`` geometry (its
collision geometry where a link has no visual), coloured by arm. Its bodies are those of the
simulated model (every URDF link is one body), so the simulated body poses drive it
unchanged. See ``docs/simulation.md``.
"""

from __future__ import annotations

import contextlib
import glob
import json
import logging
import math
import os
import sys
import time
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from ..model.transforms import pose_to_matrix
from .scene import (
    _ARM_NAMES,
    _COLORS,
    _PLAYER_COLORS,
    _WORLD,
    SceneShape,
    _add_arm,
    _add_attachments,
    _add_obstacles,
    _ImportMaps,
)
from .simulate import SimulationResult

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

RECORDING_SUFFIX = ".recording.json"  # what write_recording(path without extension) names the Newton recording
_KEY = "warp_etaik"  # the recording's own top-level entry (frame times, labels, metadata)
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
        system: A :class:`~warp_etaik.system.DualArmSystem`.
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


@contextlib.contextmanager
def _quiet_viewer_logs():
    """Newton's viewers log every save at INFO; a scan's progress lines say what was written."""
    names = [f"newton._src.viewer.{m}" for m in ("viewer_file", "viewer_usd")]
    levels = [logging.getLogger(n).level for n in names]
    for n in names:
        logging.getLogger(n).setLevel(logging.WARNING)
    try:
        yield
    finally:
        for n, lev in zip(names, levels, strict=True):
            logging.getLogger(n).setLevel(lev)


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


@dataclass(eq=False)
class Recording:
    """A Newton recording read back.

    Attributes:
        path: The file.
        reader: The ``newton.viewer.ViewerFile`` that loaded it (``load_state(state, k)`` restores frame ``k``).
        model: The recorded ``newton.Model``.
        t: (frames,) frame times [s].
        body_labels: (body_count,) body labels.
        shape_labels: (shape_count,) shape labels.
        meta: The run's metadata (system, duration, tracking error, collisions...).
    """

    path: str
    reader: object
    model: object
    t: np.ndarray
    body_labels: list[str]
    shape_labels: list[str]
    meta: dict

    @property
    def frame_count(self) -> int:
        """Number of recorded frames."""
        return int(self.reader.get_frame_count())

    def body_q(self, k: int) -> np.ndarray:
        """(bodies, 7) body poses of frame ``k``."""
        state = self.model.state()
        self.reader.load_state(state, int(k))
        return state.body_q.numpy().astype(np.float64)

    def summary(self) -> str:
        """One line: file, frames, time span, bodies, shapes, system."""
        return (f"{os.path.basename(self.path)}: {self.frame_count} frames over {self.t[0]:.3f}-{self.t[-1]:.3f} s, "
                f"{self.model.body_count} bodies, {self.model.shape_count} shapes, system "
                f"{self.meta.get('system', '?')}")


def load_recording(path: str) -> Recording:
    """Read a Newton recording (``write_newton_recording``) back with Newton's ``ViewerFile`` and check it.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a recording of this library, no model, no frames, frame times not increasing or not
            one per frame, or frames whose ``body_q`` does not have one pose per model body.
    """
    import newton
    import newton.viewer

    if not os.path.isfile(path):
        raise FileNotFoundError(f"no recording {path!r}")
    with open(path, "rb") as f:
        head = f.read(1)
    if path.lower().endswith(".json") and head != b"{":
        raise ValueError(f"{path}: not a JSON recording")
    reader = newton.viewer.ViewerFile(path, auto_save=False)
    try:
        with _quiet_viewer_logs():
            reader.load_recording(path)
        data = _read_entry(path)
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a readable Newton recording ({e})") from None
    if data is None:
        raise ValueError(f"{path}: a Newton recording without the {_KEY!r} entry (frame times) of this library")
    if not reader.has_model() or reader.get_frame_count() == 0:
        raise ValueError(f"{path}: the recording holds no model or no frames")
    model = newton.Model()
    reader.load_model(model)
    t = np.asarray(data.get("t", []), dtype=np.float64)
    n = reader.get_frame_count()
    if t.shape != (n,) or np.any(np.diff(t) < 0) or not np.all(np.isfinite(t)):
        raise ValueError(f"{path}: {n} frames but {t.size} frame times (or times not increasing)")
    rec = Recording(path=path, reader=reader, model=model, t=t, body_labels=list(data.get("body_labels", [])),
                    shape_labels=list(data.get("shape_labels", [])), meta=dict(data.get("meta", {})))
    for k in (0, n - 1):
        q = rec.body_q(k)
        if q.shape != (model.body_count, 7) or not np.all(np.isfinite(q)):
            raise ValueError(f"{path}: frame {k} has body_q {q.shape}, expected ({model.body_count}, 7) finite")
    return rec


def _read_entry(path: str) -> dict | None:
    if path.lower().endswith(".bin"):
        import cbor2

        with open(path, "rb") as f:
            return cbor2.loads(f.read()).get(_KEY)
    with open(path, encoding="utf-8") as f:
        return json.load(f).get(_KEY)


def find_recordings(out_dir: str) -> list[str]:
    """The Newton recordings of a scan's output folder (``scan_<method>.recording.json``), sorted.

    Raises:
        FileNotFoundError: ``out_dir`` is not a folder, or it holds no recording.
    """
    if not os.path.isdir(out_dir):
        raise FileNotFoundError(f"no folder {out_dir!r}")
    found = sorted(glob.glob(os.path.join(out_dir, "*" + RECORDING_SUFFIX)))
    found += sorted(glob.glob(os.path.join(out_dir, "*.recording.bin")))
    if not found:
        raise FileNotFoundError(f"no recording (*{RECORDING_SUFFIX}) in {out_dir!r}: run `warp-etaik scan --out "
                                f"{out_dir}` without --no-simulate")
    return found


# ---------------------------------------------------------------------- replay
def view(out_dir: str, *, method: str | None = None, check: bool = False, viewer: str = "auto",
         port: int = 8080, speed: float = 1.0, loop: bool = True, log=print) -> list[Recording]:
    """Replay a finished scan's Newton recording in a browser (viser) or a window (OpenGL).

    Args:
        out_dir: A scan's ``--out`` folder.
        method: Which method's recording (``scan_<method>``); default: the first one found (the scan's
            main method where ``report.json`` names it).
        check: Only read every recording back and check it (frames, times, model); open no viewer.
        viewer: ``"auto"`` (viser where importable, else OpenGL where a display exists), ``"viser"`` or ``"gl"``.
        port: Port of the viser server.
        speed: Playback speed (1: real time).
        loop: Start over after the last frame (until the viewer closes).
        log: Where the one-line messages go.

    Returns:
        The recordings read (all with ``check``, else the replayed one).

    Raises:
        FileNotFoundError: no folder or no recording in it, no recording for ``method``.
        ValueError: a recording that does not read back; no viewer available (viser not installed and no
            display).
    """
    paths = find_recordings(out_dir)
    if check:
        recs = [load_recording(p) for p in paths]
        for r in recs:
            log(f"ok {r.summary()}")
        return recs
    path = _pick(out_dir, paths, method)
    kind = _viewer_kind(viewer)
    rec = load_recording(path)
    _replay(rec, kind, port=port, speed=speed, loop=loop, log=log)
    return [rec]


def _pick(out_dir: str, paths: list[str], method: str | None) -> str:
    by_method = {os.path.basename(p).removeprefix("scan_").split(".recording.")[0]: p for p in paths}
    if method is None:
        try:
            with open(os.path.join(out_dir, "report.json"), encoding="utf-8") as f:
                method = json.load(f).get("config", {}).get("method")
        except (OSError, ValueError):
            method = None
        return by_method.get(method, paths[0])
    if method not in by_method:
        raise FileNotFoundError(f"no recording of method {method!r} in {out_dir!r} (found: {', '.join(by_method)})")
    return by_method[method]


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform in ("win32", "darwin")


def _importable(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(name) is not None


def _viewer_kind(viewer: str) -> str:
    """``"viser"`` or ``"gl"``, or a one-line error saying what is missing."""
    if viewer not in ("auto", "viser", "gl"):
        raise ValueError(f"viewer must be auto, viser or gl, got {viewer!r}")
    viser = _importable("viser")
    gl = _has_display() and _importable("pyglet")
    if viewer == "viser" and not viser:
        raise ValueError("the browser viewer needs viser: pip install 'warp-etaik[viewer]' (or pip install viser)")
    if viewer == "gl" and not gl:
        raise ValueError("the OpenGL viewer needs a display and pyglet (pip install pyglet imgui-bundle); "
                         + ("no display found" if not _has_display() else "pyglet is not installed"))
    if viewer == "auto":
        if viser:
            return "viser"
        if gl:
            return "gl"
        raise ValueError("no viewer available: viser is not installed (pip install 'warp-etaik[viewer]') and "
                         + ("there is no display for the OpenGL window" if not _has_display()
                            else "pyglet is not installed for the OpenGL window")
                         + "; `warp-etaik view --check` validates the recording, and the scan's .html/.usdc open "
                           "without Newton")
    return viewer


def _replay(rec: Recording, kind: str, *, port: int, speed: float, loop: bool, log) -> None:
    """Play the recording in real time (times ``speed``) until the viewer closes."""
    import newton.viewer

    if kind == "viser":
        v = newton.viewer.ViewerViser(port=port, label=rec.meta.get("system"), verbose=False)
        log(f"replaying {os.path.basename(rec.path)} at {v.url} (Ctrl+C to stop)")
    else:
        v = newton.viewer.ViewerGL()
        log(f"replaying {os.path.basename(rec.path)} in a window (close it to stop)")
    v.set_model(rec.model)
    state = rec.model.state()
    t0, span = rec.t[0], max(float(rec.t[-1] - rec.t[0]), 1e-9)
    start = time.perf_counter()
    try:
        while v.is_running():
            elapsed = speed * (time.perf_counter() - start)
            if elapsed > span and not loop:
                elapsed = span
            tt = t0 + math.fmod(elapsed, span + _frame_gap(rec.t)) if loop else t0 + elapsed
            k = int(np.clip(np.searchsorted(rec.t, tt, side="right") - 1, 0, len(rec.t) - 1))
            rec.reader.load_state(state, k)
            v.begin_frame(float(rec.t[k]))
            v.log_state(state)
            v.end_frame()
            time.sleep(1.0 / 120.0)
    finally:
        v.close()


def _frame_gap(t: np.ndarray) -> float:
    return float(np.median(np.diff(t))) if len(t) > 1 else 0.0


# ---------------------------------------------------------------------- all formats
def write_recording(system, result: SimulationResult, path: str, *, frame: int | None = None,
                    view_times=None) -> list[str]:
    """Write a recording a person can open without this library (and one Newton replays).

    Formats by extension:

    * ``.html``: self-contained animated player (inline JavaScript + canvas, no
      network): drag to orbit, wheel to zoom (a one-line hint says so), play/pause,
      time slider; shows time, "view k / N", clearance and tracking error, a legend
      of the colours (reference and tool robot, held object, other attachments,
      obstacles, keep-out volumes), colours the closest pair red while penetrating.
      Keep-out volumes (attachments with ``ignore_arm``, such as the viewpoint
      sphere) are drawn see-through, so the object and gripper inside stay visible,
      and a "keep-out volumes" checkbox hides them. It draws the collision shapes of
      ``result.shapes`` (meshes as convex hulls of at most 160 faces). Everything it shows comes
      from ``system`` and ``result`` (no other file is read). Open in any web browser.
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

    Returns:
        The written file paths.

    Raises:
        ValueError: unknown extension, ``view_times`` not finite and non-decreasing. ImportError: USD requested
        without ``pxr``.
    """
    root, ext = os.path.splitext(str(path))
    ext = ext.lower()
    if ext == "":
        display = build_display_model(system)
        out = [write_recording(system, result, root + ".html", view_times=view_times)[0],
               write_newton_recording(system, result, root + RECORDING_SUFFIX, display=display)]
        if _importable("pxr"):
            out.append(write_usd(system, result, root + ".usdc", display=display))
        return out
    folder = os.path.dirname(os.path.abspath(str(path)))
    os.makedirs(folder, exist_ok=True)
    if ext in (".html", ".htm"):
        _write_html(system, result, str(path), _view_times(result, view_times))
    elif ext in (".usd", ".usdc", ".usda"):
        write_usd(system, result, str(path))
    elif ext in (".json", ".bin"):
        write_newton_recording(system, result, str(path))
    elif ext == ".glb":
        _write_glb(result, str(path), frame)
    else:
        raise ValueError(f"write_recording: unknown format {ext!r} (use .html, .usd, .usdc, .usda, .json, .bin "
                         "or .glb)")
    return [str(path)]


# ---------------------------------------------------------------------- HTML player and GLB snapshot
def _metadata(system, result: SimulationResult) -> dict:
    d = result.min_distance_newton
    return dict(system=system.name, joints=list(system.joint_names), duration=float(result.t[-1] - result.t[0]),
                max_tracking_error=result.max_tracking_error, collided=result.collided,
                first_collision_time=result.first_collision_time, tolerance=result.tolerance,
                min_distance_newton=None if d is None else float(np.nanmin(d)),
                min_distance_spheres=float(np.min(result.min_distance_spheres)),
                collisions=[e.__dict__ for e in result.collisions],
                stats={k: v for k, v in result.stats.items() if isinstance(v, (int, float, str, bool, list))})


def _frame_samples(result: SimulationResult) -> np.ndarray:
    """Index of the trajectory sample nearest to each recorded frame."""
    i = np.clip(np.searchsorted(result.t, result.record_t), 0, len(result.t) - 1)
    j = np.clip(i - 1, 0, len(result.t) - 1)
    closer = np.abs(result.t[j] - result.record_t) < np.abs(result.t[i] - result.record_t)
    return np.where(closer, j, i)


def _shape_trimesh(shape: SceneShape, *, max_faces: int | None = None):
    """A trimesh of the shape in its body frame (meshes simplified to a convex hull when ``max_faces``)."""
    import trimesh

    s = shape.size
    if shape.kind == "box":
        m = trimesh.creation.box(extents=[2 * s[0], 2 * s[1], 2 * s[2]])
    elif shape.kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=1 if max_faces else 2, radius=s[0])
    elif shape.kind == "capsule":
        m = trimesh.creation.capsule(height=2 * s[1], radius=s[0], count=[10, 6] if max_faces else [24, 12])
    elif shape.kind == "cylinder":
        m = trimesh.creation.cylinder(radius=s[0], height=2 * s[1], sections=14 if max_faces else 32)
    elif shape.kind == "mesh":
        m = trimesh.Trimesh(shape.vertices, shape.faces, process=False)
        if max_faces and len(m.faces) > max_faces:
            m = _small_hull(m, max_faces)
    else:  # plane: a 4 m square
        m = trimesh.creation.box(extents=[4.0, 4.0, 1e-3])
    m.apply_transform(pose_to_matrix(np.asarray(shape.pose)))
    return m


def _subdivided(mesh, max_edge: float):
    """The mesh with every edge shorter than ``max_edge`` [m] (same surface, more triangles)."""
    import trimesh

    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max_edge)
    return trimesh.Trimesh(v, f, process=False)


def _small_hull(mesh, max_faces: int):
    rng = np.random.default_rng(0)
    v = mesh.vertices
    n = len(v)
    while True:
        pts = v if n >= len(v) else v[rng.choice(len(v), n, replace=False)]
        hull = mesh.__class__(pts).convex_hull
        if len(hull.faces) <= max_faces or n < 16:
            return hull
        n = min(n, len(v)) // 2


def _view_times(result: SimulationResult, view_times) -> np.ndarray:
    """Times [s] the views are reached: ``view_times`` checked, or the starts of the commanded trajectory's holds."""
    if view_times is not None:
        v = np.asarray(view_times, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(v)) or np.any(np.diff(v) < 0):
            raise ValueError(f"view_times: expected finite, non-decreasing arrival times [s], got {v.tolist()}")
        return v
    still = np.all(np.diff(result.q_target, axis=0) == 0.0, axis=1)  # sample i+1 repeats sample i
    starts = np.nonzero(still & ~np.concatenate([[False], still[:-1]]))[0]
    return result.t[starts]


def _player_key(system, shape: SceneShape) -> str:
    """The player's colour of a shape: its group, ``"object"`` for attachments at the reference TCP (the held
    object), ``"keepout"`` for attachments that ignore their own arm (volumes around it, drawn see-through)."""
    if shape.group != "attachment":
        return shape.group
    att = next((a for a in system.attachments if f"{a.arm}/{a.name}" == shape.label), None)
    if att is not None and att.ignore_arm:
        return "keepout"
    if att is not None and att.arm == "reference" and att.link == "tcp":
        return "object"
    return "attachment"


def _legend(system, keys: list[str], labels: list[str]) -> list[list[str]]:
    """``[[colour key, text], ...]``: what each colour of the player shows, for the keys in use."""
    names = {k: sorted({lab.split("/", 1)[-1] for kk, lab in zip(keys, labels, strict=True) if kk == k})
             for k in set(keys)}
    holds = ", holds the object" if "object" in names else ""
    text = {"reference": f"reference robot ({system.reference.name}{holds})",
            "tool": f"tool robot ({system.tool.name})",
            "object": "held object: " + ", ".join(names.get("object", [])),
            "attachment": "attachments: " + ", ".join(names.get("attachment", [])),
            "keepout": "keep-out volume (see-through): " + ", ".join(names.get("keepout", [])),
            "world": "obstacles: " + ", ".join(names.get("world", []))}
    order = ("reference", "tool", "object", "attachment", "keepout", "world")
    return [[k, text[k]] for k in order if k in names] + [["hit", "penetrating pair (while it penetrates)"]]


def _write_html(system, result: SimulationResult, path: str, views: np.ndarray) -> None:
    frames_i = _frame_samples(result)
    shapes, keys = [], []
    for s in result.shapes:
        m = _shape_trimesh(s, max_faces=160)
        if s.body < 0:  # split big static faces so the painter's depth sort stays right
            m = _subdivided(m, max_edge=0.2)
        keys.append(_player_key(system, s))
        shapes.append(dict(b=s.body, i=s.index, g=keys[-1], l=s.label, v=np.round(m.vertices, 4).reshape(-1).tolist(),
                           f=np.asarray(m.faces).reshape(-1).tolist()))
    dn = result.min_distance_newton
    reached = np.searchsorted(views, result.record_t + 1e-9, side="right")  # views reached by each frame
    data = dict(
        meta=_metadata(system, result), bodies=result.body_labels, t=np.round(result.record_t, 4).tolist(),
        poses=np.round(result.body_poses, 4).reshape(len(result.record_t), -1).tolist(), shapes=shapes,
        colors=_PLAYER_COLORS, legend=_legend(system, keys, [s.label for s in result.shapes]),
        views=len(views), view=reached.tolist(), track=np.round(result.tracking_error[frames_i], 5).tolist(),
        dsph=np.round(result.min_distance_spheres[frames_i], 5).tolist(),
        dnew=None if dn is None else [_json_distance(x) for x in dn[frames_i]],
        pair=None if result.closest_shapes is None else result.closest_shapes[frames_i].tolist())
    template = resources.files("warp_etaik._src.sim").joinpath("player.html").read_text(encoding="utf-8")
    text = template.replace("__TITLE__", f"{system.name}: simulated trajectory").replace(
        "__DATA__", json.dumps(data, separators=(",", ":"), allow_nan=False))
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)


def _json_distance(x: float):
    """NaN (not checked) -> None, inf (nothing within the gap) -> 1e9, else rounded."""
    return None if np.isnan(x) else 1e9 if np.isinf(x) else round(float(x), 5)


def _write_glb(result: SimulationResult, path: str, frame: int | None) -> None:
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


