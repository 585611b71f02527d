"""MoveIt SRDF self-collision exclusions: ``srdf=`` in system files and ``DualArmSystem.from_urdf``."""

import json
import os
import xml.etree.ElementTree as ET
from collections import Counter

import numpy as np
import pytest

from warp_etaik import DualArmSystem, load_system
from warp_etaik._src.model.robot import RobotModel, assets_dir
from warp_etaik._src.model.srdf import srdf_ignore_pairs, with_srdf

PANDA = os.path.join(assets_dir(), "robots", "panda")
PANDA_URDF = os.path.join(PANDA, "panda.urdf")
PANDA_SRDF = os.path.join(PANDA, "panda.srdf")
DUAL_FRANKA = os.path.join(assets_dir(), "systems", "dual_franka.toml")

# The pairs MoveIt's panda_moveit_config disables that the bundled Panda's data file does not already ignore.
NEW_PAIRS = {("panda_hand", "panda_link3"), ("panda_hand", "panda_link4"), ("panda_leftfinger", "panda_link3"),
             ("panda_leftfinger", "panda_link4"), ("panda_link0", "panda_link3"), ("panda_link0", "panda_link4"),
             ("panda_link1", "panda_link3"), ("panda_link1", "panda_link4"), ("panda_link2", "panda_link4"),
             ("panda_link2", "panda_link6"), ("panda_link3", "panda_link5"), ("panda_link3", "panda_link6"),
             ("panda_link3", "panda_link7"), ("panda_link3", "panda_rightfinger"), ("panda_link4", "panda_link7"),
             ("panda_link4", "panda_rightfinger")}


def _write(path, text: str) -> str:
    path.write_text(text)
    return str(path)


def _srdf(*elements: str) -> str:
    return '<?xml version="1.0"?>\n<robot name="panda">\n' + "\n".join(elements) + "\n</robot>\n"


def _link_pairs(system) -> Counter:
    """Checked self sphere pairs per (body, body) name pair, names sorted."""
    names, body = system.body_names, system._sphere_body
    return Counter(tuple(sorted((names[body[i]], names[body[j]]))) for i, j in system._pairs)


def _ignored(robot) -> set:
    names = robot.body_names
    return {tuple(sorted((names[a], names[b]))) for a, b in robot.ignore_pairs}


def _toml_with_srdf(tmp_path, ref_srdf: str | None, tool_srdf: str | None) -> str:
    """dual_franka.toml with ``srdf = ...`` added to the robot tables given one."""
    lines = []
    for line in open(DUAL_FRANKA).read().splitlines():
        lines.append(line)
        if line.strip() == "[reference]" and ref_srdf is not None:
            lines.append(f"srdf = {json.dumps(ref_srdf)}")
        if line.strip() == "[tool]" and tool_srdf is not None:
            lines.append(f"srdf = {json.dumps(tool_srdf)}")
    return _write(tmp_path / "dual_franka_srdf.toml", "\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def franka_srdf(tmp_path_factory):
    """dual_franka loaded from a system file that gives both Pandas the bundled SRDF."""
    tmp = tmp_path_factory.mktemp("srdf")
    return load_system(_toml_with_srdf(tmp, PANDA_SRDF, PANDA_SRDF))


# ---------------------------------------------------------------------- the bundled Panda SRDF
def test_bundled_panda_srdf_names_only_urdf_links_and_holds_the_adjacent_pairs():
    root = ET.parse(PANDA_SRDF).getroot()
    assert root.tag == "robot"
    urdf_links = {e.get("name") for e in ET.parse(PANDA_URDF).getroot().findall("link")}
    pairs = [(e.get("link1"), e.get("link2")) for e in root.findall("disable_collisions")]
    assert len(pairs) == 34 and len({frozenset(p) for p in pairs}) == 34
    assert {n for p in pairs for n in p} <= urdf_links
    adjacent = {frozenset((e.get("link1"), e.get("link2"))) for e in root.findall("disable_collisions")
                if e.get("reason") == "Adjacent"}
    chain = ["panda_link0", "panda_link1", "panda_link2", "panda_link3", "panda_link4", "panda_link5", "panda_link6",
             "panda_link7", "panda_hand"]  # link8 (no geometry) joins link 7 and the hand by fixed joints
    expected = {frozenset(p) for p in zip(chain, chain[1:], strict=False)}
    expected |= {frozenset(("panda_hand", f)) for f in ("panda_leftfinger", "panda_rightfinger")}
    assert adjacent == expected


def test_srdf_ignore_pairs_of_the_bundled_panda():
    robot = RobotModel.from_bundled("panda")
    pairs = srdf_ignore_pairs(PANDA_SRDF, robot)
    assert len(pairs) == 34 and list(pairs) == sorted(pairs) and all(a < b for a, b in pairs)
    assert NEW_PAIRS == set(pairs) - _ignored(robot)


# ---------------------------------------------------------------------- the pairs land in the ignore list
def test_system_file_srdf_joins_both_ignore_lists(dual_franka, franka_srdf):
    for before, after in ((dual_franka.reference, franka_srdf.reference), (dual_franka.tool, franka_srdf.tool)):
        srdf = set(srdf_ignore_pairs(PANDA_SRDF, before))
        assert _ignored(after) == _ignored(before) | srdf  # joined: nothing the data file ignores is checked again
        assert srdf <= _ignored(after)


def test_system_file_srdf_removes_checked_pairs(dual_franka, franka_srdf):
    before, after = _link_pairs(dual_franka), _link_pairs(franka_srdf)
    for arm in ("reference", "tool"):
        pair = (f"{arm}/panda_link0", f"{arm}/panda_link3")  # an explicit "Never" pair of the SRDF
        assert before[pair] > 0 and pair not in after
    removed = {(f"{arm}/{a}", f"{arm}/{b}") for arm in ("reference", "tool") for a, b in NEW_PAIRS}
    assert any(before[p] for p in removed)
    assert not removed & set(after)
    # Every other pair is still checked, with all of its sphere pairs.
    assert after == Counter({k: v for k, v in before.items() if k not in removed})


def test_sphere_pair_tables_shrink(dual_franka, franka_srdf):
    p0, g0, *_ = dual_franka._pair_groups()
    p1, g1, *_ = franka_srdf._pair_groups()
    names = dual_franka.body_names
    dropped = sum(n for k, n in _link_pairs(dual_franka).items()
                  if k[0].split("/")[0] == k[1].split("/")[0] and tuple(x.split("/")[1] for x in k) in NEW_PAIRS)
    assert dropped > 0 and len(p1) == len(p0) - dropped == len(franka_srdf._pairs)
    assert len(g1) < len(g0)
    groups1 = {(names[a], names[b]) for a, b, _, _ in g1.tolist()}
    assert ("reference/panda_link0", "reference/panda_link3") not in groups1
    assert ("tool/panda_link1", "tool/panda_link4") not in groups1
    # The cross-arm pairs are untouched by a per-arm SRDF.
    cross = lambda c: {k: v for k, v in c.items() if k[0].split("/")[0] != k[1].split("/")[0]}  # noqa: E731
    assert cross(_link_pairs(franka_srdf)) == cross(_link_pairs(dual_franka))


def test_min_distance_ignores_the_srdf_pairs(dual_franka, franka_srdf):
    q = dual_franka.sample_configurations(64, seed=3, collision_free=False)
    d0, d1 = dual_franka.min_distance(q), franka_srdf.min_distance(q)
    assert np.all(d1 >= d0 - 1e-6)  # fewer pairs: the smallest distance never gets smaller


def test_one_arm_srdf_and_relative_path(tmp_path, dual_franka):
    (tmp_path / "cell").mkdir()
    _write(tmp_path / "cell" / "panda.srdf", open(PANDA_SRDF).read())
    lines = open(DUAL_FRANKA).read().replace("[tool]", '[tool]\nsrdf = "cell/panda.srdf"')
    system = load_system(_write(tmp_path / "one.toml", lines))
    assert _ignored(system.reference) == _ignored(dual_franka.reference)
    assert NEW_PAIRS <= _ignored(system.tool)


def test_from_urdf_keywords():
    limits = {k: json.load(open(os.path.join(PANDA, "panda.json")))[k] for k in ("velocity", "acceleration", "jerk")}
    kw = dict(reference_tcp="panda_tcp", tool_tcp="panda_tcp", tool_base=[1.2, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
              reference_limits=limits, tool_limits=limits)
    plain = DualArmSystem.from_urdf(PANDA_URDF, PANDA_URDF, **kw)
    srdf = DualArmSystem.from_urdf(PANDA_URDF, PANDA_URDF, reference_srdf=PANDA_SRDF, **kw)
    pairs = set(srdf_ignore_pairs(PANDA_SRDF, plain.reference))
    assert pairs <= _ignored(srdf.reference) and _ignored(srdf.reference) == _ignored(plain.reference) | pairs
    assert _ignored(srdf.tool) == _ignored(plain.tool)
    before, after = _link_pairs(plain), _link_pairs(srdf)
    newly = [p for p in pairs - _ignored(plain.reference) if before[tuple(f"reference/{x}" for x in p)] > 0]
    assert newly
    for a, b in newly:
        assert (f"reference/{a}", f"reference/{b}") not in after
        assert before[(f"tool/{a}", f"tool/{b}")] == after[(f"tool/{a}", f"tool/{b}")]
    assert len(srdf._pairs) < len(plain._pairs)


# ---------------------------------------------------------------------- MoveIt's other collision elements
def test_default_disabled_link_and_enabled_pairs(tmp_path):
    robot = RobotModel.from_bundled("panda")
    path = _write(tmp_path / "d.srdf", _srdf(
        '<disable_default_collisions link="panda_hand"/>',
        '<enable_collisions link1="panda_hand" link2="panda_link2"/>',
        '<enable_collisions link1="panda_link3" link2="panda_hand"/>',
        '<disable_collisions link1="panda_hand" link2="panda_link3" reason="Never"/>'))
    pairs = set(srdf_ignore_pairs(path, robot))
    assert ("panda_hand", "panda_link2") not in pairs  # re-enabled after the default
    assert ("panda_hand", "panda_link3") in pairs  # disable_collisions wins, as in MoveIt
    others = {n for n in robot.body_names[:-1] if n not in ("panda_hand", "panda_link2")}
    assert pairs == {tuple(sorted(("panda_hand", n))) for n in others}
    # enable_collisions never re-enables what the data file already ignores: the SRDF only adds.
    assert _ignored(with_srdf(robot, path)) >= _ignored(robot)


def test_links_of_the_urdf_outside_the_arm_are_dropped():
    data = json.load(open(os.path.join(PANDA, "panda.json")))
    robot = RobotModel.from_urdf(PANDA_URDF, tcp_link="panda_tcp", base_link="panda_link1",
                                 acceleration=data["acceleration"][1:],
                                 spheres={k: v for k, v in data["spheres"].items() if k != "panda_link0"})
    pairs = srdf_ignore_pairs(PANDA_SRDF, robot)
    assert len(pairs) == 34 - 4 and not any("panda_link0" in p for p in pairs)
    with_srdf(robot, PANDA_SRDF)


# ---------------------------------------------------------------------- refused files
@pytest.mark.parametrize("text, match", [
    (_srdf('<disable_collisions link1="panda_link1" link2="panda_link9" reason="Never"/>'),
     r"names link 'panda_link9', which the reference arm \('panda'.*does not have; its links are"),
    (_srdf('<disable_default_collisions link="gripper"/>'), r"names link 'gripper'"),
    (_srdf('<enable_collisions link1="panda_link1" link2="world"/>'), r"names link 'world'"),
    (_srdf('<disable_collisions link1="panda_link1" reason="Never"/>'),
     r"a <disable_collisions> element has no link2= attribute"),
    ('<?xml version="1.0"?>\n<sdf version="1.7"><model name="panda"/></sdf>\n',
     r"not an SRDF file: its root element is <sdf>, an SRDF's is <robot>"),
    ('<robot name="panda"><disable_collisions link1="a"', r"not an SRDF file: malformed XML"),
])
def test_bad_srdf_is_refused(tmp_path, text, match):
    path = _write(tmp_path / "bad.srdf", text)
    robot = RobotModel.from_bundled("panda")
    with pytest.raises(ValueError, match=match) as e:
        srdf_ignore_pairs(path, robot)
    assert str(e.value).startswith(path)


def test_urdf_given_as_srdf_is_refused():
    with pytest.raises(ValueError, match=r"panda\.urdf: not an SRDF file: it has top-level <link> elements"):
        with_srdf(RobotModel.from_bundled("panda"), PANDA_URDF)


def test_link_of_the_other_arm_is_refused(tmp_path):
    panda, ur5 = RobotModel.from_bundled("panda"), RobotModel.from_bundled("ur5")
    path = _write(tmp_path / "cross.srdf", _srdf(
        '<disable_collisions link1="panda_link0" link2="base_link" reason="Never"/>'))
    with pytest.raises(ValueError, match=r"cross\.srdf: <disable_collisions> names link 'base_link', which the "
                                         r"reference arm \('panda'\) does not have; it is a link of the tool arm "
                                         r"\('ur5'\).*cannot exclude pairs across the two arms"):
        with_srdf(panda, path, arm="reference", other=ur5)
    with pytest.raises(ValueError, match=r"names link 'panda_link0', which the tool arm \('ur5'\) does not have; "
                                         r"it is a link of the reference arm \('panda'\)"):
        with_srdf(ur5, _write(tmp_path / "cross2.srdf", _srdf(
            '<disable_collisions link1="panda_link0" link2="base_link" reason="Never"/>')), arm="tool", other=panda)


def test_bad_srdf_in_a_system_file_is_refused(tmp_path):
    bad = _write(tmp_path / "bad.srdf", _srdf('<disable_collisions link1="panda_link1" link2="nope"/>'))
    with pytest.raises(ValueError, match=r"bad\.srdf: <disable_collisions> names link 'nope', which the tool arm"):
        load_system(_toml_with_srdf(tmp_path, PANDA_SRDF, bad))
    with pytest.raises(FileNotFoundError, match=r"\[reference\]: srdf file .*missing\.srdf' not found"):
        load_system(_toml_with_srdf(tmp_path, "missing.srdf", None))
    text = open(DUAL_FRANKA).read().replace("[reference]", "[reference]\nsrdf = 3")
    with pytest.raises(ValueError, match=r"\[reference\]: srdf must be the path of an SRDF file"):
        load_system(_write(tmp_path / "num.toml", text))
    with pytest.raises(FileNotFoundError, match="SRDF file"):
        srdf_ignore_pairs(str(tmp_path / "none.srdf"), RobotModel.from_bundled("panda"))
    with pytest.raises(TypeError, match="srdf must be the path"):
        srdf_ignore_pairs(None, RobotModel.from_bundled("panda"))
