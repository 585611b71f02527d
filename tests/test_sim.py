"""Tests of warp_etaik.sim: Newton PD tracking, contact checks and recordings (CPU).

Bounds:

* Tracking: PD (ke 2000 N m/rad, kd 100 N m s/rad, armature 0.1 kg m^2) with gravity
  compensation leaves an error of about ``M(q) qdd / ke``; on TOPP-RA-timed moves (at
  the acceleration limits) we measure 0.002-0.005 rad, so 0.02 rad (FACTS' figure for
  PD without gravity compensation) leaves a 4x margin without hiding a broken drive
  (a sagging or diverging arm is off by 0.05 rad or more).
* Relative TCP pose: 0.02 rad at the iiwa/UR5 reach (about 1 m) is at most 2 cm.
"""

from __future__ import annotations

import json
import os
import re
from types import SimpleNamespace

import numpy as np
import pytest

from warp_etaik._src.model.transforms import pose_to_matrix
from warp_etaik._src.sim import recording
from warp_etaik._src.sim import simulate as sim

TRACKING_BOUND = 0.02  # rad, see the module docstring
RELATIVE_POSITION_BOUND = 0.02  # m

# ur5_iiwa: iiwa slightly bent over its table, UR5 elbow up; a clean straight move between them.
CLEAN_Q0 = np.array([0.0, 0.3, 0.0, -1.2, 0.0, 0.8, 0.0, 0.0, -1.2, 1.0, -1.4, -1.57, 0.0])
CLEAN_Q1 = np.array([0.6, 0.5, 0.3, -1.0, 0.4, 1.0, 0.5, 0.4, -1.0, 1.2, -1.6, -1.2, 0.5])


def quintic(q0, q1, duration: float, dt: float = 0.01) -> SimpleNamespace:
    """Rest-to-rest quintic q0 -> q1 sampled every ``dt`` [s]."""
    t = np.arange(0.0, duration + 1e-9, dt)
    u = t / duration
    s, ds = 10 * u**3 - 15 * u**4 + 6 * u**5, (30 * u**2 - 60 * u**3 + 30 * u**4) / duration
    return SimpleNamespace(t=t, q=q0 + (q1 - q0) * s[:, None], qd=(q1 - q0) * ds[:, None])


@pytest.fixture(scope="module")
def iiwa_scene(ur5_iiwa):
    return sim.build_newton_model(ur5_iiwa)


@pytest.fixture(scope="module")
def clean(ur5_iiwa, iiwa_scene):
    from warp_etaik._src.time.timing import execution_time

    _, trajs = execution_time(ur5_iiwa, CLEAN_Q0, CLEAN_Q1, method="toppra", return_trajectory=True)
    return trajs[0], sim.simulate(ur5_iiwa, trajs[0], scene=iiwa_scene)


@pytest.fixture(scope="module")
def into_table(ur5_iiwa, iiwa_scene):
    """The iiwa's shoulder swings the arm down through its own table."""
    q1 = CLEAN_Q0.copy()
    q1[1] = 2.0
    return sim.simulate(ur5_iiwa, quintic(CLEAN_Q0, q1, 1.0), scene=iiwa_scene)


# ---------------------------------------------------------------------- model mapping
def _check_newton_fk(system, scene, q):
    """Newton's FK of the imported model puts every link where the library's FK does."""
    import newton

    model = scene.model
    full = scene.q_hold.copy()
    full[scene.coord_index] = q
    state = model.state()
    state.joint_q.assign(full.astype(np.float32))
    newton.eval_fk(model, state.joint_q, state.joint_qd, state)
    newton_poses = pose_to_matrix(state.body_q.numpy().astype(np.float64))
    ours = pose_to_matrix(system.link_poses(q[None])[0])
    names = system.body_names
    compared = 0
    for b, label in enumerate(scene.body_labels):
        if label in names:
            np.testing.assert_allclose(newton_poses[b], ours[names.index(label)], atol=2e-4, err_msg=label)
            compared += 1
    assert compared >= system.dof  # every moving link at least


def test_joint_and_body_maps(ur5_iiwa, iiwa_scene):
    assert len(iiwa_scene.coord_index) == ur5_iiwa.dof
    assert len(set(iiwa_scene.coord_index.tolist())) == ur5_iiwa.dof
    assert iiwa_scene.model.body_count == len(iiwa_scene.body_labels)
    for q in (CLEAN_Q0, CLEAN_Q1):
        _check_newton_fk(ur5_iiwa, iiwa_scene, q)
    groups = {s.group for s in iiwa_scene.shapes}
    assert groups == {"reference", "tool", "attachment", "world"}
    assert {s.label for s in iiwa_scene.shapes if s.group == "world"} == {"world/table_tool", "world/table_reference"}
    assert iiwa_scene.filtered_pairs > 0


def _closest_newton_pair(scene, q):
    """(distance [m], sorted names of the closest pair) from Newton's collision pipeline at system joints ``q``."""
    import newton

    full = scene.q_hold.copy()
    full[scene.coord_index] = q
    state = scene.model.state()
    state.joint_q.assign(full.astype(np.float32))
    newton.eval_fk(scene.model, state.joint_q, state.joint_qd, state)
    pipe, contacts = scene.collision_pipeline()
    pipe.collide(state, contacts)
    d, _, _, s0, s1 = sim.contact_distances(scene, state.body_q.numpy().astype(np.float64))
    names = sim._contact_names(scene)
    k = int(np.argmin(d))
    return float(d[k]), tuple(sorted((names[s0[k]], names[s1[k]])))


def test_newton_clearance_leaves_the_fixed_pairs_out(ur5_iiwa, iiwa_scene):
    """The UR5 shoulder link turning above its table (a fixed pair of the sphere model) was Newton's closest pair
    at 0.045659 m in most configurations; now it is never reported and the clearance changes with the motion."""
    assert ("tool/shoulder_link", "world/table_tool") in {(p.a, p.b) for p in ur5_iiwa.fixed_pairs if p.kept == 0}
    q = ur5_iiwa.sample_configurations(6, seed=3)
    found = [_closest_newton_pair(iiwa_scene, row) for row in q]
    assert all(pair != ("tool/shoulder_link", "world/table_tool") for _, pair in found), found
    d = np.array([x for x, _ in found])
    assert np.ptp(d) > 1e-3 and not np.any(np.isclose(d, 0.045659, atol=1e-5)), d


@pytest.mark.filterwarnings("ignore:system .* sphere pairs")
def test_third_party_urdfs_with_meshes_and_fingers(third_party):
    """example-robot-data: package:// meshes, prismatic fingers frozen at 0, extra fixed links."""
    scene = sim.build_newton_model(third_party)
    assert any(s.kind == "mesh" for s in scene.shapes)
    assert scene.model.joint_coord_count == third_party.dof + 2  # the two finger joints
    frozen = np.setdiff1d(np.arange(scene.model.joint_coord_count), scene.coord_index)
    np.testing.assert_array_equal(scene.q_hold[frozen], 0.0)
    rng = np.random.default_rng(3)
    _check_newton_fk(third_party, scene, rng.uniform(third_party.lower, third_party.upper))


# ---------------------------------------------------------------------- tracking and contacts
def test_clean_trajectory_tracks_without_collision(ur5_iiwa, clean):
    traj, r = clean
    n = len(traj.t)
    assert r.q.shape == (n, ur5_iiwa.dof) and r.tracking_error.shape == (n,)
    assert r.min_distance_newton.shape == (n,) and r.min_distance_spheres.shape == (n,)
    assert r.stats["steps"] == int(np.ceil(traj.t[-1] / 1e-3 - 1e-9))
    assert 0.0 < r.max_tracking_error < TRACKING_BOUND
    np.testing.assert_allclose(r.q[0], traj.q[0], atol=1e-6)
    assert not r.collided and r.first_collision_time is None and r.collisions == []
    assert np.all(r.min_distance_newton > 0.0)  # no inherent contact slips through the filter
    assert np.all(r.min_distance_spheres > 0.0)
    commanded = ur5_iiwa.relative_pose(traj.q)
    assert np.max(np.linalg.norm(r.relative_pose[:, :3] - commanded[:, :3], axis=1)) < RELATIVE_POSITION_BOUND
    assert r.body_poses.shape == (len(r.record_t), len(r.body_labels), 7)


def test_inertial_feedforward_removes_the_lag(ur5_iiwa, iiwa_scene):
    """Computed torque (M qdd_ref + C qd + g from Newton's inverse dynamics) on the move where PD with gravity
    compensation lags most (the iiwa shoulder while the elbow accelerates): a fraction of the error. Without
    gravity compensation the same feed-forward must not add g(q): the arms sag by about g(q) / ke."""
    from warp_etaik._src.time.timing import execution_time

    q0, q1 = ur5_iiwa.sample_configurations(2, seed=0)
    _, (traj,) = execution_time(ur5_iiwa, q0, q1, method="toppra", return_trajectory=True)
    kw = dict(scene=iiwa_scene, check_contacts=False)
    pd = sim.simulate(ur5_iiwa, traj, **kw)
    ff = sim.simulate(ur5_iiwa, traj, inertial_feedforward=True, **kw)
    sag = sim.simulate(ur5_iiwa, traj, inertial_feedforward=True, gravity_compensation=False, **kw)
    assert ff.stats["inertial_feedforward"] and not pd.stats["inertial_feedforward"]
    assert pd.max_tracking_error > 0.01  # this move's lag is real ...
    assert 0.0 < ff.max_tracking_error < 0.25 * pd.max_tracking_error  # ... and mostly inertial
    assert sag.max_tracking_error > 5 * ff.max_tracking_error  # g(q) / ke of sag, no hidden gravity term


def test_arm_through_table_is_a_collision(into_table):
    r = into_table
    assert r.collided
    assert r.first_collision_time is not None and 0.0 < r.first_collision_time < r.t[-1]
    assert np.min(r.min_distance_newton) < -0.05
    assert np.min(r.min_distance_spheres) < 0.0  # the sphere model agrees
    hit = r.min_distance_newton < -r.tolerance
    assert r.first_collision_time == pytest.approx(r.t[np.argmax(hit)])
    assert not hit[0]  # starts clear
    assert any("world/table_reference" in (e.body_a, e.body_b) for e in r.collisions)
    assert all(e.min_distance < -r.tolerance and e.first_time <= e.time_of_min for e in r.collisions)


def test_arm_through_other_arm_is_a_collision(dual_franka):
    """Both Pandas stretch towards each other (bases 1.2 m apart, reach 0.85 m)."""
    folded, stretched = np.array([0, -0.5, 0, -2.0, 0, 1.6, 0.8]), np.array([0, 1.2, 0, -0.3, 0, 1.6, 0.8])
    r = sim.simulate(dual_franka, quintic(np.r_[folded, folded], np.r_[stretched, stretched], 1.0, dt=0.02),
                     record_every=0.1)
    assert r.collided
    inter = [e for e in r.collisions if e.body_a.split("/")[0] != e.body_b.split("/")[0]]
    assert inter and min(e.min_distance for e in inter) < -0.05
    assert r.max_tracking_error < TRACKING_BOUND


def test_rejects_malformed_trajectories(ur5_iiwa, iiwa_scene):
    good = quintic(CLEAN_Q0, CLEAN_Q1, 0.1)
    with pytest.raises(ValueError, match=r"need t \(N,\) and q \(N, 13\)"):
        sim.simulate(ur5_iiwa, SimpleNamespace(t=good.t, q=good.q[:, :5], qd=good.qd), scene=iiwa_scene)
    with pytest.raises(ValueError, match="increasing"):
        sim.simulate(ur5_iiwa, SimpleNamespace(t=good.t[::-1], q=good.q, qd=good.qd), scene=iiwa_scene)
    with pytest.raises(ValueError, match="dt"):
        sim.simulate(ur5_iiwa, good, scene=iiwa_scene, dt=0.0)


# ---------------------------------------------------------------------- recordings
def _html_data(path: str) -> dict:
    text = open(path, encoding="utf-8").read()
    return json.loads(re.search(r"const D = (\{.*?\});\n", text, re.S).group(1))


def test_html_recording(ur5_iiwa, into_table, tmp_path):
    import base64

    from warp_etaik._src.sim.player import DEFAULT_MAX_FACES

    (path,) = recording.write_recording(ur5_iiwa, into_table, str(tmp_path / "scan.html"))
    data = _html_data(path)
    n = len(into_table.record_t)
    poses = np.frombuffer(base64.b64decode(data["poses"]), dtype="<f4")
    assert len(data["t"]) == n and poses.size == n * 7 * len(data["bodies"])
    np.testing.assert_allclose(poses.reshape(into_table.body_poses.shape), into_table.body_poses, atol=1e-6)
    others = {s.label for s in into_table.shapes if s.group not in ("reference", "tool")}
    assert others <= {p["l"] for p in data["parts"]}  # attachments and obstacles by their collision shapes
    assert all(0 < g["n"] <= DEFAULT_MAX_FACES for g in data["geoms"])
    assert data["meta"]["collided"] is True and data["notes"] == []
    assert os.path.getsize(path) < 2_000_000


def _with_holds(q_views, move: float = 0.6, hold: float = 0.2, dt: float = 0.02) -> SimpleNamespace:
    """Quintic moves through ``q_views`` with a hold at each one after the first (as a scan dwells at its views)."""
    parts, t0 = [], 0.0
    for a, b in zip(q_views[:-1], q_views[1:], strict=True):
        m = quintic(a, b, move, dt)
        parts.append((m.t[1 if parts else 0:] + t0, m.q[1 if parts else 0:], m.qd[1 if parts else 0:]))
        t0 += move
        n = int(round(hold / dt))
        parts.append((t0 + dt * np.arange(1, n + 1), np.repeat(b[None], n, axis=0), np.zeros((n, len(b)))))
        t0 += hold
    return SimpleNamespace(**{k: np.concatenate([p[i] for p in parts]) for i, k in enumerate(("t", "q", "qd"))})


@pytest.fixture(scope="module")
def sphere_system():
    from warp_etaik import load_system

    return load_system("ur5_iiwa", enable=("viewpoint_sphere",))


def test_html_player_legend_views_and_keepout(sphere_system, into_table, tmp_path):
    """The player names its colours, shows "view k / N" (the holds of the commanded trajectory, or given arrival
    times), a drag/zoom hint, and draws the viewpoint sphere see-through (toggleable) around the object."""
    q_mid = 0.5 * (CLEAN_Q0 + CLEAN_Q1)
    traj = _with_holds([CLEAN_Q0, CLEAN_Q1, q_mid])
    r = sim.simulate(sphere_system, traj, check_contacts=False, record_every=0.05)
    (path,) = recording.write_recording(sphere_system, r, str(tmp_path / "p.html"))
    text = open(path, encoding="utf-8").read()
    for element in ('id="legend"', 'id="view"', 'id="hint"', "drag to orbit, scroll to zoom", 'id="keepout"'):
        assert element in text, element
    data = _html_data(path)
    groups = {p["l"]: p["k"] for p in data["parts"]}
    assert groups["reference/viewpoint_sphere"] == "keepout" and groups["reference/object"] == "object"
    legend = dict(data["legend"])
    assert {"reference", "tool", "object", "keepout", "world", "hit"} <= set(legend)
    assert "viewpoint_sphere" in legend["keepout"] and "object" in legend["object"]
    assert "iiwa" in legend["reference"] and "ur5" in legend["tool"].lower()
    assert all(k in data["colors"] for k in legend)
    # two holds -> two views; frames before the first arrival (0.6 s) count 0, after the second (1.4 s) 2
    assert data["views"] == 2
    view, t = np.array(data["view"]), np.array(data["t"])
    assert np.all(np.diff(view) >= 0) and view[0] == 0 and view[-1] == 2
    np.testing.assert_array_equal(view, (t >= 0.6 - 1e-6).astype(int) + (t >= 1.4 - 1e-6))
    (path,) = recording.write_recording(sphere_system, r, str(tmp_path / "given.html"), view_times=[0.1, 0.2, 0.3, 1.0])
    assert _html_data(path)["views"] == 4
    with pytest.raises(ValueError, match="view_times"):
        recording.write_recording(sphere_system, r, str(tmp_path / "bad.html"), view_times=[1.0, 0.5])
    # no holds, no keep-out volume: no marker, no checkbox entry in the legend
    data = _html_data(recording.write_recording(sphere_system, into_table, str(tmp_path / "none.html"))[0])
    assert data["views"] == 0 and "keepout" not in dict(data["legend"])


def test_glb_and_default_recordings(ur5_iiwa, clean, tmp_path):
    import trimesh

    _, r = clean
    (glb,) = recording.write_recording(ur5_iiwa, r, str(tmp_path / "snap.glb"))
    assert len(trimesh.load(glb).geometry) == len(r.shapes)
    paths = recording.write_recording(ur5_iiwa, r, str(tmp_path / "both"))  # html, Newton recording (+ usdc)
    assert paths[0].endswith(".html") and paths[1].endswith(".recording.json")
    assert all(os.path.isfile(p) for p in paths)
    with pytest.raises(ValueError, match="format"):
        recording.write_recording(ur5_iiwa, r, str(tmp_path / "x.mp4"))
