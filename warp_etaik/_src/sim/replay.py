"""Reading a recording back and replaying it: Newton's ``ViewerFile`` reader, ``warp-etaik view``.

:func:`load_recording` reads a Newton recording written by :func:`warp_etaik._src.sim.recording.write_newton_recording`
back with Newton's ``ViewerFile`` and checks it; :func:`find_recordings` lists a scan folder's recordings, and
:func:`view` (``warp-etaik view OUT_DIR``) replays one in Newton's browser viewer (viser) or its OpenGL window,
or with ``check`` only reads every one back. See ``docs/simulation.md``.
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
from dataclasses import dataclass

import numpy as np

__all__ = ["RECORDING_SUFFIX", "Recording", "find_recordings", "load_recording", "view"]

RECORDING_SUFFIX = ".recording.json"  # what write_recording(path without extension) names the Newton recording
_KEY = "warp_etaik"  # the recording's own top-level entry (frame times, labels, metadata)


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
