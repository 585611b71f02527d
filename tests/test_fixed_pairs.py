"""Collider pairs whose distance no joint changes (``DualArmSystem.fixed_pairs``): found from the kinematic tree and
the obstacles, listed, and left out of the clearance, the collision cost and the solver's device tables.

The checks are independent of the library's own detection (random samples, then joint sweeps in float64 host FK):
a hand-built turntable arm whose constant distances follow from its geometry, and on the bundled systems a
different sweep design through the Warp (float32) FK kernel.
"""

import numpy as np
import pytest

from warp_etaik import DualArmSystem, ObstacleBox, RobotModel
from warp_etaik._src.model.transforms import pose_to_matrix

# A turntable: j1 turns l1 about the vertical axis, j2 tilts l2 about y. The base sphere and l1's first sphere
# sit on the j1 axis; l1's second sphere is 0.1 m off it, at the same height.
_TURNTABLE = """<robot name="turntable"><link name="base"/><link name="l1"/><link name="l2"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="2" effort="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" velocity="2" effort="1"/></joint>
</robot>"""
_SPHERES = {"base": [[0.0, 0.0, 0.02, 0.04]], "l1": [[0.0, 0.0, 0.0, 0.03], [0.1, 0.0, 0.0, 0.03]],
            "l2": [[0.0, 0.0, 0.15, 0.03]]}


@pytest.fixture(scope="module")
def turntables(tmp_path_factory):
    """The reference turntable on a table (top at z = 0.45 m, base at z = 0.5 m); the tool one 3 m away on the
    floor, out of reach of the table and of the other arm."""
    path = tmp_path_factory.mktemp("turntable") / "turntable.urdf"
    path.write_text(_TURNTABLE)
    kw = dict(tcp_link="l2", acceleration=[5.0, 5.0], spheres=_SPHERES, ignore_pairs=[])
    a = RobotModel.from_urdf(str(path), base_pose=[0, 0, 0.5, 0, 0, 0, 1], **kw)
    b = RobotModel.from_urdf(str(path), base_pose=[3.0, 0, 0, 0, 0, 0, 1], **kw)
    table = ObstacleBox(name="table", pose=(0, 0, 0.225, 0, 0, 0, 1), size=(2.0, 2.0, 0.45))
    return DualArmSystem("turntables", a, b, obstacles=[table])


def test_fixed_pairs_follow_from_the_geometry(turntables):
    """Every pair whose distance the geometry keeps constant, and only those: the base sphere on the table
    (nothing moves it); l1's spheres on the table (they turn about the vertical axis at one height, over the
    table top); l1's spheres against the base sphere (which lies on the axis they turn about). Every pair with
    l2 (tilted by j2) stays checked."""
    got = {(p.a, p.b): p for p in turntables.fixed_pairs}
    expected = {  # (a, b): (sphere pairs, distance [m], joints)
        ("reference/base", "reference/l1"): (2, 0.08 - 0.07, ("reference/j1",)),  # axis sphere 0.08 m above
        ("reference/base", "world/table"): (1, 0.52 - 0.45 - 0.04, ()),
        ("reference/l1", "world/table"): (2, 0.60 - 0.45 - 0.03, ("reference/j1",)),
        ("tool/base", "tool/l1"): (2, 0.08 - 0.07, ("tool/j1",)),
    }
    assert set(got) == set(expected)
    for key, (n, d, joints) in expected.items():
        assert got[key].sphere_pairs == n and got[key].kept == 0 and got[key].joints == joints, got[key]
        assert got[key].distance == pytest.approx(d, abs=1e-12), key
    # min distance at q = 0: l1's axis sphere (z 0.6) against l2's (z 0.85), 0.25 - 0.06 m; with the fixed
    # pairs it would be the base / l1 gap of 0.01 m in every configuration
    q = np.zeros((1, turntables.dof))
    assert turntables.min_distance(q)[0] == pytest.approx(0.19, abs=1e-5)
    q = np.random.default_rng(0).uniform(turntables.lower, turntables.upper, size=(64, turntables.dof))
    assert np.ptp(turntables.min_distance(q)) > 0.05


def _sweep(system, steps: int = 64, bases: int = 3, seed: int = 7) -> np.ndarray:
    """Each joint alone through its range from a few random configurations."""
    rows = []
    for base in np.random.default_rng(seed).uniform(system.lower, system.upper, size=(bases, system.dof)):
        for k in range(system.dof):
            q = np.tile(base, (steps, 1))
            q[:, k] = np.linspace(system.lower[k], system.upper[k], steps)
            rows.append(q)
    return np.concatenate(rows)


def _distances_device_fk(system, q, pairs, world):
    """Signed distances (B, N + M) of sphere pairs and sphere/obstacle pairs from the Warp FK kernel's poses."""
    x = pose_to_matrix(system.link_poses(q))[:, system._sphere_body]
    c = np.einsum("bsij,sj->bsi", x[..., :3, :3], system._sphere_center) + x[..., :3, 3]
    r = system._sphere_radius
    d = [np.linalg.norm(c[:, pairs[:, 0]] - c[:, pairs[:, 1]], axis=2) - r[pairs[:, 0]] - r[pairs[:, 1]]]
    d += [(system.obstacles[o].signed_distance(c[:, s]) - r[s])[:, None] for s, o in world]
    return np.concatenate(d, axis=1)


@pytest.mark.parametrize("name", ["ur5_iiwa", "dual_franka"])
def test_excluded_pairs_are_exactly_the_constant_ones(name, request):
    """Over joint sweeps (float32 FK kernel, another design than the library's test), every left-out sphere pair
    keeps its distance (to float32 rounding, < 1e-5 m) and every checked pair changes (by 9 mm or more here)."""
    system = request.getfixturevalue(name)
    q = _sweep(system)
    fixed = _distances_device_fk(system, q, system._fixed_self, system._fixed_world)
    kept = _distances_device_fk(system, q, system._pairs, system._world_pairs)
    assert fixed.size == 0 or np.ptp(fixed, axis=0).max() < 1e-5
    assert np.ptp(kept, axis=0).min() > 1e-5
    listed = sum(p.sphere_pairs for p in system.fixed_pairs)
    assert listed == len(system._fixed_self) + len(system._fixed_world)


def test_ur5_iiwa_fixed_pairs_and_clearance(ur5_iiwa):
    """The UR5's shoulder link 1.06 cm above its table whatever the pan angle is out, and with it the ceiling it
    put on every clearance figure: min_distance now changes with the configuration and exceeds 0.0107 m."""
    got = {(p.a, p.b): p for p in ur5_iiwa.fixed_pairs}
    shoulder = got[("tool/shoulder_link", "world/table_tool")]
    assert shoulder.distance == pytest.approx(0.01063, abs=1e-5)
    assert shoulder.kept == 0 and shoulder.joints == ("tool/shoulder_pan_joint",)
    assert got[("tool/base_link", "world/table_tool")].joints == ()
    assert got[("reference/iiwa_link_0", "world/table_reference")].joints == ()
    assert got[("reference/iiwa_link_1", "world/table_reference")].joints == ("reference/iiwa_joint_1",)
    q = ur5_iiwa.sample_configurations(200, seed=5)
    d = ur5_iiwa.min_distance(q)
    assert d.max() > 0.0107 and np.ptp(d) > 0.01
    q = ur5_iiwa.sample_configurations(2, seed=5, clearance=0.012)
    assert np.all(ur5_iiwa.min_distance(q) >= 0.012)


def test_device_tables_leave_the_fixed_pairs_out(ur5_iiwa):
    """The pair lists the solver's collision cost reads hold no fixed pair, so the kernel's cost at a wide margin
    is the float64 hinge over the checked pairs only (the fixed ones would add to it)."""
    import reference as ref

    _, sph, _, _ = ur5_iiwa.device_tables("cpu")
    pairs, world = sph.pairs.numpy().tolist(), sph.world.numpy().tolist()
    assert len(pairs) == len(ur5_iiwa._pairs) and len(world) == len(ur5_iiwa._world_pairs)
    fixed_self = {tuple(sorted(p)) for p in ur5_iiwa._fixed_self.tolist()}
    assert not fixed_self & {tuple(sorted(p)) for p in pairs}
    assert not {tuple(p) for p in ur5_iiwa._fixed_world.tolist()} & {tuple(p) for p in world}
    q = ur5_iiwa.sample_configurations(4, seed=9)
    cost, _, _ = ur5_iiwa.collision_cost(q, margin=0.3, beta=0.01)
    np.testing.assert_allclose(cost, ref.collision_cost(ur5_iiwa, q, 0.3, 0.01), rtol=1e-4)
    d_fixed = _distances_device_fk(ur5_iiwa, q, ur5_iiwa._fixed_self, ur5_iiwa._fixed_world)
    assert np.all(ref.hinge(0.3 - d_fixed, 0.01).sum(axis=1) > 0.1)  # what the fixed pairs would have added


def test_clearance_that_cannot_be_met_is_a_value_error(ur5_iiwa):
    with pytest.raises(ValueError, match=r"clearance >= 0.5 m .* largest clearance seen was 0\.0\d+ m \(between "):
        ur5_iiwa.sample_configurations(3, clearance=0.5, max_tries=4)
    with pytest.raises(ValueError, match="clearance must be a finite number"):
        ur5_iiwa.sample_configurations(3, clearance=float("nan"))
