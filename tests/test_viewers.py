"""Recordings through Newton's viewers: the USD from ViewerUSD read back with pxr, the ViewerFile recording
replayed by Newton's reader, ``warp-etaik view --check`` (CPU, headless), and ``warp-etaik view --viewer viser``
serving the replay to headless Chromium (skipped without viser or Chromium); ``view`` without a viewer must fail
with one clear line.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest

from warp_etaik._src.model.transforms import pose_to_matrix
from warp_etaik._src.sim import recording, replay
from warp_etaik._src.sim import simulate as sim
from warp_etaik.apps.cli import main

sys.path.insert(0, os.path.dirname(__file__))
from test_sim import CLEAN_Q0, CLEAN_Q1, quintic  # noqa: E402

RECORD_EVERY = 0.1  # s: 11 frames over the 1 s move


@pytest.fixture(scope="module")
def move(ur5_iiwa):
    """A 1 s move, no contact checks, 11 recorded frames: the smallest simulation worth recording."""
    return sim.simulate(ur5_iiwa, quintic(CLEAN_Q0, CLEAN_Q1, 1.0, dt=0.02), check_contacts=False,
                        record_every=RECORD_EVERY)


@pytest.fixture(scope="module")
def display(ur5_iiwa):
    return recording.build_display_model(ur5_iiwa)


@pytest.fixture(scope="module")
def scan_dir(ur5_iiwa, move, tmp_path_factory):
    """A folder laid out as a scan writes its recordings (scan_<method> without extension)."""
    out = tmp_path_factory.mktemp("scan_out")
    paths = recording.write_recording(ur5_iiwa, move, str(out / "scan_closed-form"))
    (out / "report.json").write_text(json.dumps({"config": {"method": "closed-form"}}))
    return out, paths


def test_display_model_has_the_simulated_bodies_and_the_urdf_visuals(ur5_iiwa, move, display):
    assert display.body_labels == move.body_labels
    assert len(display.shape_labels) == display.model.shape_count == len(display.shape_groups)
    from newton import ShapeFlags

    flags = display.model.shape_flags.numpy()
    visible = {lab for lab, f in zip(display.shape_labels, flags, strict=True) if f & ShapeFlags.VISIBLE}
    for arm in (ur5_iiwa.reference, ur5_iiwa.tool):  # every link with a URDF visual is drawn
        prefix = "reference" if arm is ur5_iiwa.reference else "tool"
        assert any(lab.startswith(prefix + "/") and lab.split("/", 1)[1] in arm.body_names for lab in visible)
    assert {"world/table_tool", "world/table_reference"} <= visible


def test_usd_from_viewer_usd_reads_back(ur5_iiwa, move, display, tmp_path):
    pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom

    path = recording.write_usd(ur5_iiwa, move, str(tmp_path / "scan.usdc"), display=display)
    stage = Usd.Stage.Open(path)
    n = len(move.record_t)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    tps = stage.GetTimeCodesPerSecond()
    assert tps == pytest.approx(1.0 / RECORD_EVERY)
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, n - 1)
    duration = move.t[-1] - move.t[0]
    assert (stage.GetEndTimeCode() - stage.GetStartTimeCode()) / tps == pytest.approx(duration, abs=RECORD_EVERY)
    prims = {}
    for p in stage.Traverse():
        label = p.GetCustomDataByKey("warp_etaik:label")
        if label and UsdGeom.Imageable(p).ComputeVisibility(Usd.TimeCode(0)) != UsdGeom.Tokens.invisible:
            prims.setdefault(label, []).append(p)
    for arm in ("reference", "tool"):  # both robots are there, link by link
        links = {lab for lab in prims if lab.startswith(arm + "/")}
        assert len(links) >= 7, (arm, links)
    # a moving link: one time sample per frame, at the simulated body poses
    b = move.body_labels.index("reference/iiwa_link_7")
    prim = prims["reference/iiwa_link_7"][0]
    translate = prim.GetAttribute("xformOp:translate")
    samples = translate.GetTimeSamples()
    assert len(samples) == n and samples[0] == 0 and samples[-1] == n - 1
    shape = display.shape_labels.index("reference/iiwa_link_7")
    local = pose_to_matrix(display.model.shape_transform.numpy()[shape].astype(np.float64))
    for f in (0, n // 2, n - 1):
        world = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode(f))).T  # row vectors
        expected = pose_to_matrix(move.body_poses[f, b]) @ local
        np.testing.assert_allclose(world[:3, 3], expected[:3, 3], atol=1e-4)
    meta = json.loads(stage.GetRootLayer().customLayerData["warp_etaik"])
    assert meta["system"] == "ur5_iiwa" and len(meta["frame_times"]) == n


def test_newton_recording_replays(ur5_iiwa, move, display, tmp_path):
    import newton
    import newton.viewer

    path = recording.write_newton_recording(ur5_iiwa, move, str(tmp_path / "scan.recording.json"),
                                            display=display)
    n = len(move.record_t)
    reader = newton.viewer.ViewerFile(path)  # Newton's own reader, as its replay example uses it
    reader.load_recording()
    assert reader.get_frame_count() == n and reader.has_model()
    model = newton.Model()
    reader.load_model(model)
    assert model.body_count == len(move.body_labels) and model.shape_count == display.model.shape_count
    state = model.state()
    for f in (0, n - 1):
        reader.load_state(state, f)
        np.testing.assert_allclose(state.body_q.numpy(), move.body_poses[f], atol=1e-5)
    rec = recording.load_recording(path)
    assert rec.frame_count == n
    np.testing.assert_allclose(rec.t, move.record_t, atol=1e-6)
    assert rec.t[-1] - rec.t[0] == pytest.approx(move.t[-1] - move.t[0])
    assert rec.body_labels == move.body_labels and rec.meta["system"] == "ur5_iiwa"


def test_view_check_on_a_scan_folder(scan_dir, capsys):
    out, paths = scan_dir
    assert [os.path.basename(p) for p in paths[:2]] == ["scan_closed-form.html", "scan_closed-form.recording.json"]
    assert main(["view", "--check", str(out), "--quiet"]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("ok scan_closed-form.recording.json: 11 frames over 0.000-1.000 s"), line


def test_view_check_fails_clearly_without_a_recording(tmp_path, capsys):
    (tmp_path / "report.json").write_text("{}")
    assert main(["view", "--check", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("warp-etaik view: error: no recording") and "\n" not in err
    assert main(["view", "--check", str(tmp_path / "missing"), "--quiet"]) == 2
    assert "no folder" in capsys.readouterr().err
    bad = tmp_path / "scan_x.recording.json"
    bad.write_text(json.dumps({"model": {}, "states": []}))
    assert main(["view", "--check", str(tmp_path), "--quiet"]) == 2
    assert "scan_x.recording.json" in capsys.readouterr().err


def test_view_without_viser_or_display_is_one_clear_line(scan_dir, monkeypatch, capsys):
    out, _ = scan_dir
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(replay, "_importable", lambda name: name == "pxr")
    monkeypatch.setattr(replay.sys, "platform", "linux")
    assert main(["view", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("warp-etaik view: error: no viewer available: viser is not installed") and "\n" not in err
    assert main(["view", str(out), "--viewer", "viser", "--quiet"]) == 2
    assert "needs viser" in capsys.readouterr().err
    assert main(["view", str(out), "--method", "eta-ik", "--quiet"]) == 2
    assert "no recording of method 'eta-ik'" in capsys.readouterr().err


def _hue_pixels(png, rgb, box=(0.25, 0.3, 0.75, 0.9)) -> int:
    """Pixels of the screenshot's central box (fractions x0, y0, x1, y1) with the hue of ``rgb`` (a lit, shaded
    surface of that colour), away from viser's panels and toasts at the edges."""
    from matplotlib.colors import rgb_to_hsv
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB"), dtype=np.float64) / 255.0
    h, w, _ = img.shape
    hsv = rgb_to_hsv(img[int(box[1] * h) : int(box[3] * h), int(box[0] * w) : int(box[2] * w)])
    hue = rgb_to_hsv(np.asarray(rgb, dtype=np.float64))[0]
    near = np.abs((hsv[..., 0] - hue + 0.5) % 1.0 - 0.5) < 0.05
    return int(np.sum(near & (hsv[..., 1] > 0.15) & (hsv[..., 2] > 0.3)))


def test_view_in_viser_serves_the_replay_to_a_browser(scan_dir, tmp_path):
    """``warp-etaik view OUT_DIR --viewer viser`` serves Newton's viser viewer; headless Chromium (software WebGL)
    draws both robots in their display-model colours."""
    pytest.importorskip("viser")
    pytest.importorskip("PIL")
    from test_player import chromium, headless

    from warp_etaik._src.sim.scene import _COLORS

    if chromium() is None:
        pytest.skip("no Chromium found (apt-get install chromium, or set CHROMIUM to its executable)")
    out, _ = scan_dir
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    cmd = [sys.executable, "-m", "warp_etaik.apps.cli", "view", str(out), "--viewer", "viser", "--port", str(port)]
    server = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        url = f"http://127.0.0.1:{port}/"
        deadline = time.monotonic() + 180
        while True:
            if server.poll() is not None:
                raise AssertionError(f"warp-etaik view exited with {server.returncode}: {server.stderr.read()[-2000:]}")
            try:
                with urllib.request.urlopen(url, timeout=5) as r:
                    if r.status == 200:
                        break
            except OSError:
                if time.monotonic() > deadline:
                    raise AssertionError("the viser server did not answer within 180 s") from None
                time.sleep(1.0)
        shot = tmp_path / "viser.png"
        headless(url, tmp_path, screenshot=shot, extra=("--enable-unsafe-swiftshader",), budget_ms=15000)
    finally:
        server.terminate()
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
    counts = {arm: _hue_pixels(shot, _COLORS[arm]) for arm in ("reference", "tool")}
    assert counts["reference"] > 500 and counts["tool"] > 300, counts
    if os.environ.get("WARP_ETAIK_SCREENSHOTS"):  # keep the screenshot to look at
        import shutil

        shutil.copy(shot, os.path.join(os.environ["WARP_ETAIK_SCREENSHOTS"], shot.name))
