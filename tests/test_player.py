"""The self-contained HTML player: the robots' URDF visuals posed per frame, a missing mesh file, and the page
rendered in headless Chromium (pixels of each robot's colour in a screenshot; skipped without Chromium)."""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from warp_etaik._src.model.transforms import pose_to_matrix
from warp_etaik._src.sim import player, recording
from warp_etaik._src.sim import simulate as sim
from warp_etaik._src.sim.visuals import decimate, part_mesh, urdf_visuals

sys.path.insert(0, os.path.dirname(__file__))
from test_sim import CLEAN_Q0, CLEAN_Q1, _with_holds, quintic  # noqa: E402


def html_data(path) -> dict:
    text = open(path, encoding="utf-8").read()
    return json.loads(re.search(r"const D = (\{.*?\});\n", text, re.S).group(1))


def geom_vertices(g: dict) -> np.ndarray:
    """(V, 3) vertices of a player geometry (dequantised)."""
    q = np.frombuffer(base64.b64decode(g["v"]), dtype="<u2").reshape(-1, 3).astype(np.float64)
    return np.asarray(g["lo"]) + np.asarray(g["sp"]) * q / 65535.0


def poses_of(data: dict) -> np.ndarray:
    return np.frombuffer(base64.b64decode(data["poses"]), dtype="<f4").reshape(len(data["t"]), len(data["bodies"]), 7)


@pytest.fixture(scope="module")
def two_views(ur5_iiwa):
    """Two moves with a hold at each view: 17 frames, "view 2 / 2" at the end; no contact checks."""
    traj = _with_holds([CLEAN_Q0, CLEAN_Q1, 0.5 * (CLEAN_Q0 + CLEAN_Q1)])
    return sim.simulate(ur5_iiwa, traj, check_contacts=False, record_every=0.1)


@pytest.fixture(scope="module")
def page(ur5_iiwa, two_views, tmp_path_factory):
    (path,) = recording.write_recording(ur5_iiwa, two_views, str(tmp_path_factory.mktemp("player") / "scan.html"))
    return path


def test_player_draws_every_links_urdf_visuals_at_the_simulated_poses(ur5_iiwa, two_views, page):
    data = html_data(page)
    assert data["notes"] == [] and data["views"] == 2
    poses = poses_of(data)
    np.testing.assert_allclose(poses, two_views.body_poses, atol=1e-6)
    display = recording.build_display_model(ur5_iiwa)
    newton_xf = display.model.shape_transform.numpy().astype(np.float64)
    for arm, robot in (("reference", ur5_iiwa.reference), ("tool", ur5_iiwa.tool)):
        visuals = urdf_visuals(robot.urdf_path)
        assert visuals, arm
        for link, parts in visuals.items():
            drawn = [p for p in data["parts"] if p["l"] == f"{arm}/{link}" and p["k"] == arm]
            assert len(drawn) == len(parts), (arm, link)  # one player part per <visual>, in the robot's colour
            for p, urdf_part in zip(drawn, parts, strict=True):
                v = geom_vertices(data["geoms"][p["g"]])
                want = part_mesh(urdf_part).vertices
                np.testing.assert_allclose(v.min(axis=0), want.min(axis=0), atol=1e-4)  # as the URDF gives it
                np.testing.assert_allclose(v.max(axis=0), want.max(axis=0), atol=1e-4)
        # at the last frame each primitive visual's centre is where Newton's display model puts that shape
        shapes = [s for s, lab in enumerate(display.shape_labels) if lab.startswith(arm + "/")]
        k = len(data["t"]) - 1
        for s in shapes:
            lab = display.shape_labels[s]
            p = next(p for p in data["parts"] if p["l"] == lab)
            b = p["b"]
            centre = 0.5 * (geom_vertices(data["geoms"][p["g"]]).min(0) + geom_vertices(data["geoms"][p["g"]]).max(0))
            world = pose_to_matrix(poses[k, b].astype(np.float64)) @ np.append(centre, 1.0)
            newton = pose_to_matrix(two_views.body_poses[k, b]) @ pose_to_matrix(newton_xf[s])
            if len([q for q in data["parts"] if q["l"] == lab]) == 1:
                np.testing.assert_allclose(world[:3], newton[:3, 3], atol=2e-3)
    legend = dict(data["legend"])
    assert "iiwa14" in legend["reference"] and "holds the object" in legend["reference"]
    assert "ur5" in legend["tool"] and "lidar" in legend["sensor"] and "object" in legend["object"]


def test_decimate_keeps_the_budget_and_the_shape():
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.1)  # 5120 faces
    small = decimate(ball, 400)
    assert 50 < len(small.faces) <= 400
    np.testing.assert_allclose(small.bounds, ball.bounds, atol=0.02)
    assert decimate(ball, 10_000) is ball


@pytest.fixture(scope="module")
def own_cell(tmp_path_factory):
    """Two Pandas from the user's own URDF files (as examples/03): the reference arm's copy has a mesh visual on
    panda_link3 (an STL with a scale) and one whose file does not exist on panda_hand (its only visual)."""
    import trimesh

    import warp_etaik as we
    from warp_etaik._src.model.robot import assets_dir

    d = tmp_path_factory.mktemp("own_urdf")
    (d / "meshes").mkdir()
    panda = os.path.join(assets_dir(), "robots", "panda")
    text = open(os.path.join(panda, "panda.urdf"), encoding="utf-8").read()
    for link, geometry in (
        ("panda_link3", '<mesh filename="meshes/part.stl" scale="1 1 2"/>'),
        ("panda_hand", '<mesh filename="package://nopkg/meshes/gone.stl"/>'),
    ):
        i = text.index(f'<link name="{link}"')
        j, k = text.index("<visual>", i), text.index("</visual>", i)
        text = (
            text[:j]
            + re.sub(r"<geometry>.*?</geometry>", f"<geometry>{geometry}</geometry>", text[j:k], flags=re.S)
            + text[k:]
        )
    (d / "arm.urdf").write_text(text, encoding="utf-8")
    trimesh.creation.icosphere(subdivisions=4, radius=0.05).export(str(d / "meshes" / "part.stl"))
    limits = json.load(open(os.path.join(panda, "panda.json"), encoding="utf-8"))
    lim = {k: limits[k] for k in ("velocity", "acceleration", "jerk")}
    system = we.DualArmSystem.from_urdf(
        str(d / "arm.urdf"),
        os.path.join(panda, "panda.urdf"),
        reference_tcp="panda_tcp",
        tool_tcp="panda_tcp",
        reference_base=[0, 0, 0, 0, 0, 0, 1],
        tool_base=[1.1, 0.1, 0, 0, 0, 1, 0],
        reference_limits=lim,
        tool_limits=lim,
        name="my_cell",
    )
    q = system.sample_configurations(2, seed=0)
    return system, sim.simulate(
        system, _with_holds(list(q), move=0.4, hold=0.1), check_contacts=False, record_every=0.1
    )


def test_player_of_own_urdfs_draws_their_meshes_and_names_a_missing_one(own_cell, tmp_path, caplog):
    system, result = own_cell
    with caplog.at_level("WARNING", logger="warp_etaik._src.sim.player"):
        paths = recording.write_recording(system, result, str(tmp_path / "scan_x"), max_faces=400)
    assert "gone.stl" in caplog.text
    data = html_data(paths[0])
    assert len(data["notes"]) == 1
    note = data["notes"][0]
    assert note.startswith("reference robot, link panda_hand") and "gone.stl not found" in note
    assert "collision shapes" in note and "missing meshes" in open(paths[0], encoding="utf-8").read()
    by_label = {}
    for p in data["parts"]:
        by_label.setdefault(p["l"], []).append(p)
    hand = {s.index for s in result.shapes if s.label == "reference/panda_hand"}  # its collision shapes
    assert hand and {p["i"] for p in by_label["reference/panda_hand"]} == hand
    assert [p["i"] for p in by_label["tool/panda_hand"]] == [-1]  # the tool arm's own visual
    mesh_part = by_label["reference/panda_link3"][0]  # the first of the link's two visuals
    g = data["geoms"][mesh_part["g"]]
    assert g["n"] <= 400  # decimated from 5120 triangles
    v = geom_vertices(g)
    origin = urdf_visuals(system.reference.urdf_path)["panda_link3"][0].origin[:3, 3]
    np.testing.assert_allclose(v.max(0) - v.min(0), [0.1, 0.1, 0.2], atol=0.01)  # the STL with scale 1 1 2
    np.testing.assert_allclose(0.5 * (v.max(0) + v.min(0)), origin, atol=0.005)  # at the visual's origin
    # the same URDF geometry is stored once: the tool arm's visuals share the reference arm's where they agree
    assert len(data["geoms"]) < len(data["parts"])
    # Newton's recording of the same display model draws what is on disk (no error for the missing file)
    rec = recording.load_recording(paths[1])
    assert rec.frame_count == len(result.record_t)
    assert "reference/panda_hand" in rec.shape_labels  # by its collision shapes
    if len(paths) > 2:  # the USD stage (usd-core installed): the same display model, read back with pxr
        from pxr import Usd

        stage = Usd.Stage.Open(paths[2])
        labels = {p.GetCustomDataByKey("warp_etaik:label") for p in stage.Traverse()}
        assert {"reference/panda_hand", "reference/panda_link3", "tool/panda_hand"} <= labels


# ---------------------------------------------------------------------- in a browser
def chromium() -> str | None:
    for name in (os.environ.get("CHROMIUM", ""), "chromium", "chromium-browser", "google-chrome", "chrome"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def headless(url: str, tmp_path, *, screenshot=None, dump_dom=False, extra=(), size=(1200, 800), budget_ms=5000) -> str:
    """Run headless Chromium on ``url`` (no network, a fresh profile): the DOM after the page's scripts ran, or a
    screenshot."""
    exe = chromium()
    profile = tmp_path / f"profile{len(list(tmp_path.glob('profile*')))}"
    cmd = [
        exe,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        f"--user-data-dir={profile}",
        f"--window-size={size[0]},{size[1]}",
        f"--virtual-time-budget={budget_ms}",
        *extra,
    ]
    cmd += [f"--screenshot={screenshot}"] if screenshot else ["--dump-dom"] if dump_dom else []
    out = subprocess.run([*cmd, url], capture_output=True, text=True, timeout=180)
    if screenshot and not os.path.isfile(screenshot):
        raise AssertionError(f"chromium wrote no screenshot: {out.stderr[-2000:]}")
    return out.stdout


def colour_pixels(png, rgb, *, min_saturation=0.3, min_cos=0.995) -> int:
    """Pixels of the screenshot whose colour is a shade of ``rgb`` (same direction in RGB, saturated)."""
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB"), dtype=np.float64)
    lit = img.max(axis=-1)
    sat = (lit - img.min(axis=-1)) / np.maximum(lit, 1.0)
    c = np.asarray(rgb, dtype=np.float64)
    cos = (img @ c) / np.maximum(np.linalg.norm(img, axis=-1) * np.linalg.norm(c), 1e-9)
    return int(np.sum((lit > 30) & (sat > min_saturation) & (cos > min_cos)))


needs_chromium = pytest.mark.skipif(
    chromium() is None,
    reason="no Chromium found (apt-get install chromium, or set "
    "CHROMIUM to its executable): the browser test of the HTML player needs it",
)


@needs_chromium
@pytest.mark.parametrize("renderer", ["webgl", "canvas2d"])
def test_player_in_headless_chromium_shows_the_robots_legend_and_view(page, tmp_path, renderer):
    pytest.importorskip("PIL")
    # software WebGL (SwiftShader) is what a headless Chromium without a GPU offers
    extra = ("--enable-unsafe-swiftshader",) if renderer == "webgl" else ("--disable-webgl", "--disable-3d-apis")
    data = html_data(page)
    last = len(data["t"]) - 1
    url = f"file://{page}#f={last}"
    dom = headless(url, tmp_path, dump_dom=True, extra=extra)
    assert 'data-ready="1"' in dom, dom[:400]
    if renderer == "webgl" and 'data-renderer="canvas2d"' in dom:
        pytest.skip("this headless Chromium offers no WebGL, not even SwiftShader's (the canvas 2D case runs)")
    assert f'data-renderer="{renderer}"' in dom
    assert re.search(r'<span id="view">view 2 / 2</span>', dom)
    assert "reference robot (iiwa14, holds the object)" in dom and "tool robot (ur5, carries the sensor)" in dom
    shot = tmp_path / f"player_{renderer}.png"
    headless(url, tmp_path, screenshot=shot, extra=extra)
    colours = data["colors"]
    counts = {k: colour_pixels(shot, colours[k]) for k in ("reference", "tool", "object")}
    # the legend's swatches are 11 x 11 pixels: the robots themselves are thousands of pixels of their colours
    assert counts["reference"] > 3000 and counts["tool"] > 1500 and counts["object"] > 250, counts
    # the same page with nothing to draw shows the swatches only
    blank = tmp_path / "blank.html"
    text = open(page, encoding="utf-8").read()
    data["parts"] = []
    blank.write_text(
        re.sub(r"const D = \{.*?\};\n", lambda _: f"const D = {json.dumps(data)};\n", text, count=1, flags=re.S),
        encoding="utf-8",
    )
    shot_blank = tmp_path / f"blank_{renderer}.png"
    headless(f"file://{blank}#f={last}", tmp_path, screenshot=shot_blank, extra=extra)
    empty = {k: colour_pixels(shot_blank, colours[k]) for k in ("reference", "tool")}
    assert max(empty.values()) < 400 and counts["reference"] > 8 * max(empty["reference"], 1), (counts, empty)
    if os.environ.get("WARP_ETAIK_SCREENSHOTS"):  # keep the screenshot to look at
        shutil.copy(shot, os.path.join(os.environ["WARP_ETAIK_SCREENSHOTS"], shot.name))


@needs_chromium
def test_player_in_headless_chromium_draws_a_penetrating_pair_red(ur5_iiwa, tmp_path):
    """The iiwa swings down through its own table: at a penetrating frame the page names the pair and draws the
    iiwa link (all of its visuals) and the table in the "hit" colour."""
    pytest.importorskip("PIL")
    q1 = CLEAN_Q0.copy()
    q1[1] = 2.0
    result = sim.simulate(ur5_iiwa, quintic(CLEAN_Q0, q1, 1.0), record_every=0.1)
    (path,) = recording.write_recording(ur5_iiwa, result, str(tmp_path / "hit.html"))
    data = html_data(path)
    tol = data["meta"]["tolerance"]
    hits = [k for k, d in enumerate(data["dnew"]) if d is not None and d < -tol and data["pair"][k][0] >= 0]
    assert hits, "the move penetrates the table"
    k = hits[len(hits) // 2]
    labels = sorted(data["shapes"][str(i)][1] for i in data["pair"][k])
    url = f"file://{path}#f={k}"
    dom = headless(url, tmp_path, dump_dom=True, extra=("--enable-unsafe-swiftshader",))
    assert re.search(r'class="hit">PENETRATION ([^<]*)<', dom), dom[-1500:]
    assert all(lab in re.search(r'class="hit">PENETRATION ([^<]*)<', dom).group(1) for lab in labels)
    shot = tmp_path / "hit.png"
    headless(url, tmp_path, screenshot=shot, extra=("--enable-unsafe-swiftshader",))
    calm = tmp_path / "calm.png"
    headless(f"file://{path}#f=0", tmp_path, screenshot=calm, extra=("--enable-unsafe-swiftshader",))
    red, red_before = colour_pixels(shot, data["colors"]["hit"]), colour_pixels(calm, data["colors"]["hit"])
    assert red > 1000 and red_before < 400, (red, red_before)  # the legend's swatch only, before the contact


def test_player_page_is_self_contained(page):
    text = open(page, encoding="utf-8").read()
    assert not re.search(r"<script[^>]+src=|<link[^>]+href=|https?://", text)  # nothing loaded from elsewhere
    assert player.DEFAULT_MAX_FACES >= 100
