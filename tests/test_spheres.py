"""Sphere fitting: coverage, over-approximation, determinism, bundled robot data, URDF meshes, the CLI."""

import json
import os
import sys

import numpy as np
import pytest
import trimesh

from warp_etaik._src.model import link_pairs as lp
from warp_etaik._src.model import meshes as msh
from warp_etaik._src.model import spheres as sph
from warp_etaik._src.model.urdf import MOVABLE_TYPES, UrdfGeometry, parse_urdf

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROBOTS = os.path.join(ROOT, "assets", "robots")
BUNDLED = ("panda", "ur5", "iiwa14")


def _covered(spheres, points):
    d = np.linalg.norm(points[:, None, :] - spheres[None, :, :3], axis=-1) - spheres[None, :, 3]
    return (d <= 1e-9).any(axis=1)


def _dense_surface(mesh, n=30_000, seed=7):
    """Vertices plus samples drawn with another seed than fit_quality's."""
    samples, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.concatenate([mesh.vertices, samples])


def _bundled(name):
    with open(os.path.join(ROBOTS, name, f"{name}.json")) as f:
        data = json.load(f)
    return data, parse_urdf(os.path.join(ROBOTS, name, data["urdf"]))


MESHES = {
    "box": lambda: trimesh.creation.box(extents=(0.06, 0.2, 0.075)),
    "capsule": lambda: trimesh.creation.capsule(height=0.2, radius=0.06, count=[24, 24]),
    "torus": lambda: trimesh.creation.torus(0.1, 0.03, major_sections=48, minor_sections=16),
}
# Upper bounds of the over-approximation that the current method reaches with margin.
OVER_BOUND = {"box": 3.0, "capsule": 1.4, "torus": 3.0}


@pytest.mark.parametrize("kind", sorted(MESHES))
def test_fit_covers_every_surface_point(kind):
    mesh = MESHES[kind]()
    spheres = sph.fit_spheres(mesh, max_spheres=12, tolerance=0.01)
    assert spheres.shape[1] == 4 and 1 <= len(spheres) <= 12
    assert np.all(spheres[:, 3] > 0)
    assert _covered(spheres, _dense_surface(mesh)).all()
    q = sph.fit_quality(spheres, mesh)
    assert q["coverage"] == 1.0
    assert np.isfinite(q["over_approximation"])
    assert 1.0 <= q["over_approximation"] < OVER_BOUND[kind]


def test_fit_is_deterministic():
    mesh = MESHES["torus"]()
    a = sph.fit_spheres(mesh, max_spheres=10)
    b = sph.fit_spheres(mesh.copy(), max_spheres=10)
    assert np.array_equal(a, b)
    assert sph.fit_quality(a, mesh) == sph.fit_quality(b, mesh)


def test_fit_of_a_union_of_meshes_covers_both():
    a = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    b = trimesh.creation.capsule(height=0.2, radius=0.03)
    b.apply_translation((0.15, 0.0, 0.0))
    spheres = sph.fit_spheres([a, b], max_spheres=12)
    assert _covered(spheres, _dense_surface(a)).all()
    assert _covered(spheres, _dense_surface(b)).all()


def test_quality_reports_a_fit_that_does_not_cover():
    mesh = MESHES["capsule"]()
    spheres = sph.fit_spheres(mesh)
    shrunk = spheres.copy()
    shrunk[:, 3] *= 0.8
    q = sph.fit_quality(shrunk, mesh)
    assert q["coverage"] < 0.9
    assert q["over_approximation"] < sph.fit_quality(spheres, mesh)["over_approximation"]


@pytest.mark.parametrize(
    "geom",
    [
        UrdfGeometry("capsule", (0.06, 0.3), np.eye(4)),
        UrdfGeometry("cylinder", (0.05, 0.2), np.eye(4)),
        UrdfGeometry("box", (0.05, 0.3, 0.1), np.eye(4)),
        UrdfGeometry("sphere", (0.07,), np.eye(4)),
    ],
    ids=lambda g: g.kind,
)
def test_primitive_fits_cover_the_exact_shape(geom):
    origin = trimesh.transformations.euler_matrix(0.3, -0.2, 1.1)
    origin[:3, 3] = (0.1, -0.2, 0.3)
    placed = UrdfGeometry(geom.kind, geom.size, origin)
    spheres = sph.fit_geometry_spheres(placed, tolerance=0.01)
    mesh = msh.geometry_to_mesh(placed, sections=64)
    assert _covered(spheres, _dense_surface(mesh)).all()


def test_capsule_fit_bulges_at_most_the_tolerance():
    r, length, tol = 0.06, 0.3, 0.01
    spheres = sph.fit_geometry_spheres(UrdfGeometry("capsule", (r, length), np.eye(4)), tolerance=tol)
    assert np.all(spheres[:, 3] <= r + tol + 1e-12)
    assert np.allclose(spheres[:, :2], 0.0)
    assert len(spheres) == 6  # spacing 0.3 / 5 = 0.06 <= 2 * sqrt(0.07^2 - 0.06^2) = 0.072


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_data_matches_its_urdf(name):
    data, robot = _bundled(name)
    assert data["name"] == name
    assert data["base_link"] == robot.root and data["tcp_link"] in robot.links
    chain = [j.name for j in robot.chain(data["tcp_link"]) if j.type in MOVABLE_TYPES]
    assert data["joint_names"] == chain
    for key in ("velocity", "acceleration", "jerk"):
        assert len(data[key]) == len(chain) and min(data[key]) > 0
    with_geometry = {ln for ln, g in robot.links.items() if g}
    assert set(data["spheres"]) == with_geometry
    for rows in data["spheres"].values():
        arr = np.asarray(rows)
        assert arr.ndim == 2 and arr.shape[1] == 4 and np.all(arr[:, 3] > 0)
    for a, b in data["ignore_pairs"]:
        assert a in with_geometry and b in with_geometry and a != b
    assert set(data["fit"]["per_link"]) == with_geometry


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_spheres_cover_the_collision_geometry(name):
    data, robot = _bundled(name)
    for link, rows in data["spheres"].items():
        meshes = [msh.geometry_to_mesh(g, sections=48) for g in robot.links[link]]
        points = np.concatenate([_dense_surface(m, 5000) for m in meshes])
        assert _covered(np.asarray(rows), points).all(), link


def test_bundled_sphere_counts_and_limits():
    counts = {n: sum(len(v) for v in _bundled(n)[0]["spheres"].values()) for n in BUNDLED}
    assert 40 <= counts["panda"] <= 70 and 25 <= counts["ur5"] <= 40 and 25 <= counts["iiwa14"] <= 40
    panda = _bundled("panda")[0]
    assert panda["acceleration"] == [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
    assert panda["jerk"] == [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]
    assert _bundled("ur5")[0]["velocity"] == [3.15, 3.15, 3.15, 3.2, 3.2, 3.2]
    assert _bundled("iiwa14")[0]["velocity"] == [10.0] * 7


@pytest.mark.parametrize(
    "name, tip, xyz",
    [
        ("panda", "panda_tcp", (0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107 - 0.1034)),
        ("ur5", "tool0", (0.425 + 0.39225, 0.13585 - 0.1197 + 0.093 + 0.0823, 0.089159 - 0.09465)),
        ("iiwa14", "iiwa_link_ee", (0.0, 0.0, 0.1575 + 0.2025 + 0.2045 + 0.2155 + 0.1845 + 0.2155 + 0.081 + 0.045)),
    ],
)
def test_bundled_urdf_kinematics_at_zero(name, tip, xyz):
    _, robot = _bundled(name)
    assert np.allclose(lp.link_poses(robot)[tip][:3, 3], xyz, atol=1e-9)


def test_adjacent_pairs_of_the_panda():
    data, robot = _bundled("panda")
    pairs = {tuple(p) for p in lp.adjacent_link_pairs(robot, {k: np.asarray(v) for k, v in data["spheres"].items()})}
    assert pairs == {tuple(p) for p in data["ignore_pairs"]}
    assert ("panda_link6", "panda_link7") in pairs  # parent and child
    assert ("panda_link7", "panda_hand") in pairs and ("panda_hand", "panda_leftfinger") in pairs  # rigid group
    assert ("panda_link6", "panda_hand") in pairs  # hand is rigid with link 7, the child of link 6
    assert ("panda_link4", "panda_link6") in pairs  # knuckle: joint 6 has zero offset
    assert ("panda_link5", "panda_link7") in pairs  # overlap over much of the joint 6 / joint 7 range
    assert ("panda_link3", "panda_link6") not in pairs and ("panda_link0", "panda_hand") not in pairs
    for a, b in pairs:
        assert lp._movable_joints_between(robot, a, b) <= 2


def test_overlap_fraction_is_one_for_a_parent_and_child_and_zero_far_apart():
    data, robot = _bundled("ur5")
    s = {k: np.asarray(v) for k, v in data["spheres"].items()}
    assert lp.overlap_fraction(robot, "wrist_1_link", "wrist_2_link", s["wrist_1_link"], s["wrist_2_link"]) == 1.0
    assert (
        lp.overlap_fraction(robot, "base_link", "wrist_3_link", s["base_link"], s["wrist_3_link"], samples_per_joint=3)
        < 0.5
    )


URDF_WITH_MESH = """<?xml version="1.0"?>
<robot name="meshbot">
  <link name="base"><collision><geometry><box size="0.1 0.1 0.05"/></geometry></collision></link>
  <link name="arm">
    <collision>
      <origin xyz="0.2 0 0" rpy="0 1.5707963 0"/>
      <geometry><mesh filename="package://meshbot/meshes/part.stl" scale="1 1 2"/></geometry>
    </collision>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="arm"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>
"""


@pytest.fixture
def mesh_urdf(tmp_path):
    pkg = tmp_path / "meshbot"
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "urdf").mkdir()
    trimesh.creation.torus(0.05, 0.015).export(pkg / "meshes" / "part.stl")
    path = pkg / "urdf" / "meshbot.urdf"
    path.write_text(URDF_WITH_MESH)
    return str(path)


def test_fit_of_a_package_mesh_in_a_urdf(mesh_urdf):
    robot = parse_urdf(mesh_urdf)
    geom = robot.links["arm"][0]
    assert geom.kind == "mesh" and os.path.isfile(geom.mesh_path)
    mesh = msh.geometry_to_mesh(geom)
    assert np.allclose(mesh.extents, (0.03 * 2, 0.13, 0.13), atol=2e-3)  # z scaled by 2, then turned onto x
    assert np.allclose(mesh.bounds.mean(axis=0), (0.2, 0.0, 0.0), atol=1e-3)
    spheres, quality = sph.fit_robot_spheres(robot)
    assert set(spheres) == {"base", "arm"}
    assert quality["arm"]["coverage"] == 1.0 and quality["arm"]["num_spheres"] == len(spheres["arm"])
    assert _covered(spheres["arm"], _dense_surface(mesh)).all()
    assert lp.adjacent_link_pairs(robot, spheres) == [("base", "arm")]


def test_urdf_without_spheres_is_fitted_into_an_empty_cache(mesh_urdf, tmp_path):
    """``RobotModel.from_urdf`` of a URDF with no sphere file and an empty cache fits its links' spheres, skips the
    adjacent link pairs the fit finds, and writes both to the cache, which the next load reads."""
    from warp_etaik._src.model.robot import RobotModel

    cache = tmp_path / "cache"
    kw = dict(tcp_link="arm", acceleration=[4.0], jerk=[40.0], sphere_cache=str(cache))
    robot = RobotModel.from_urdf(mesh_urdf, **kw)
    files = list(cache.glob("*.json"))
    assert len(files) == 1
    data = json.loads(files[0].read_text())
    assert set(data["spheres"]) == {"base", "arm"} and data["ignore_pairs"] == [["base", "arm"]]
    again = RobotModel.from_urdf(mesh_urdf, **kw)
    np.testing.assert_array_equal(again.spheres, robot.spheres)
    assert len(robot.spheres) == len(data["spheres"]["base"]) + len(data["spheres"]["arm"])
    assert len(robot.ignore_pairs) == 1


def test_cli_writes_and_updates_a_robot_file(mesh_urdf, tmp_path):
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    try:
        import fit_spheres as cli
    finally:
        sys.path.pop(0)
    out = tmp_path / "meshbot.json"
    argv = [mesh_urdf, "--out", str(out), "--tcp-link", "arm", "--acceleration", "4", "--jerk", "40"]
    assert cli.main(argv) == 0
    data = json.loads(out.read_text())
    assert data["joint_names"] == ["j1"] and data["velocity"] == [1.0] and data["acceleration"] == [4.0]
    assert data["jerk"] == [40.0] and data["tcp_link"] == "arm" and data["urdf"].endswith("meshbot.urdf")
    assert set(data["spheres"]) == {"base", "arm"} and data["ignore_pairs"] == [["base", "arm"]]
    assert cli.main([mesh_urdf, "--out", str(out), "--velocity", "2"]) == 0  # an update keeps the rest
    again = json.loads(out.read_text())
    assert again["velocity"] == [2.0] and again["acceleration"] == [4.0] and again["tcp_link"] == "arm"
    with pytest.raises(SystemExit, match="no acceleration limits: pass --acceleration"):
        cli.main([mesh_urdf, "--out", str(tmp_path / "new.json")])  # no acceleration limits anywhere
