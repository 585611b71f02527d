"""MoveIt SRDF self-collision exclusions: an SRDF's ``disable_collisions`` pairs as a robot's ignored link pairs."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import replace

from .robot import RobotModel

__all__ = ["srdf_ignore_pairs", "with_srdf"]


# ---------------------------------------------------------------------- SRDF (MoveIt's self-collision exclusions)
_ARMS = ("reference", "tool")


def _urdf_link_names(urdf_path: str) -> set[str]:
    """Names of every ``<link>`` of a URDF file (already read once by :meth:`RobotModel.from_urdf`)."""
    return {e.get("name") for e in ET.parse(urdf_path).getroot().findall("link")}


def srdf_ignore_pairs(srdf, robot: RobotModel, *, arm: str = "reference",
                      other: RobotModel | None = None) -> tuple[tuple[str, str], ...]:
    """Link pairs of ``robot`` that a MoveIt SRDF file excludes from self-collision checking.

    The SRDF is read against ``robot``'s URDF alone, as MoveIt reads an SRDF against the one URDF it comes with, and
    the pairs are those of MoveIt's allowed-collision matrix built from it: every pair with a link of a
    ``<disable_default_collisions link="..."/>``, less the ``<enable_collisions link1 link2/>`` pairs, plus every
    ``<disable_collisions link1="..." link2="..." reason="..."/>`` pair (those win, as in MoveIt). Other elements
    (groups, group states, virtual joints, end effectors...) do not concern collision checking here and are skipped;
    ``reason`` is free text. Pairs with a link of the URDF that is not below the arm's ``base_link`` concern no
    collider of the arm and are dropped, as the data file's ``ignore_pairs`` are.

    Args:
        srdf: Path of the ``.srdf`` file.
        robot: The arm it describes.
        arm: ``"reference"`` or ``"tool"``: which arm of the system ``robot`` is (for messages).
        other: The system's other arm, if any: a link of it named in the SRDF gets a message saying that an SRDF
            given for one arm cannot exclude pairs across the two arms.

    Returns:
        Sorted ``(link_a, link_b)`` name pairs (``link_a < link_b``), each a pair of bodies of ``robot``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: malformed XML; a root element other than ``<robot>`` or top-level ``<link>`` elements (not an
            SRDF: the latter is a URDF); a collision element without its link attributes; a link that ``robot``'s
            URDF does not have. Each message names the file and, for a link, the link.
    """
    if not isinstance(srdf, (str, os.PathLike)):
        raise TypeError(f"srdf must be the path of an SRDF file, got {type(srdf).__name__}")
    path = os.fspath(srdf)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"SRDF file {path!r} not found")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise ValueError(f"{path}: not an SRDF file: malformed XML ({e})") from None
    if root.tag != "robot":
        raise ValueError(f"{path}: not an SRDF file: its root element is <{root.tag}>, an SRDF's is <robot>")
    if root.find("link") is not None:  # an SRDF names links only inside its groups
        raise ValueError(f"{path}: not an SRDF file: it has top-level <link> elements, as a URDF has; pass the "
                         "robot's SRDF (MoveIt's semantic description), not its URDF")
    links = _urdf_link_names(robot.urdf_path)
    bodies = set(robot.body_names[:-1])  # the last body is the TCP frame, not a URDF link

    def link(e, attr: str) -> str:
        name = e.get(attr)
        if not name:
            raise ValueError(f"{path}: a <{e.tag}> element has no {attr}= attribute: {ET.tostring(e).decode().strip()}")
        if name in links:
            return name
        if other is not None and name in _urdf_link_names(other.urdf_path):
            other_arm = _ARMS[1 - _ARMS.index(arm)] if arm in _ARMS else "other"
            raise ValueError(
                f"{path}: <{e.tag}> names link {name!r}, which the {arm} arm ({robot.name!r}) does not have; it is a "
                f"link of the {other_arm} arm ({other.name!r}). An SRDF given for one arm is read against that "
                "arm's URDF alone, as MoveIt reads an SRDF against the URDF it comes with, so it cannot exclude "
                "pairs across the two arms: those stay checked (pairs whose distance no joint changes are left out "
                "by themselves, see DualArmSystem.fixed_pairs)")
        raise ValueError(f"{path}: <{e.tag}> names link {name!r}, which the {arm} arm ({robot.name!r}, URDF "
                         f"{robot.urdf_path}) does not have; its links are {sorted(links)}")

    default_off = [link(e, "link") for e in root.findall("disable_default_collisions")]
    enabled = {frozenset((link(e, "link1"), link(e, "link2"))) for e in root.findall("enable_collisions")}
    disabled = {frozenset((link(e, "link1"), link(e, "link2"))) for e in root.findall("disable_collisions")}
    off = {frozenset((a, b)) for a in default_off for b in bodies if b != a} - enabled
    off |= disabled
    return tuple(sorted(tuple(sorted(p)) for p in off if len(p) == 2 and p <= bodies))


def with_srdf(robot: RobotModel, srdf, *, arm: str = "reference", other: RobotModel | None = None) -> RobotModel:
    """``robot`` with the self-collision exclusions of a MoveIt SRDF joined to its ``ignore_pairs``.

    The SRDF's pairs (:func:`srdf_ignore_pairs`) add to the pairs the robot already ignores (its data file's
    ``ignore_pairs`` or, for a fitted URDF, its adjacent links); none is taken away. The system's sphere-pair tables,
    the collision cost, :meth:`DualArmSystem.min_distance` and the Newton contact check then all leave them out.

    Args:
        robot: The arm.
        srdf: Path of its ``.srdf`` file.
        arm, other: As for :func:`srdf_ignore_pairs` (messages only).

    Raises:
        FileNotFoundError, ValueError: as :func:`srdf_ignore_pairs`.
    """
    index = {n: i for i, n in enumerate(robot.body_names)}
    extra = {tuple(sorted((index[a], index[b]))) for a, b in srdf_ignore_pairs(srdf, robot, arm=arm, other=other)}
    return replace(robot, ignore_pairs=frozenset(robot.ignore_pairs) | frozenset(extra))


def _apply_srdfs(ref: RobotModel, tool: RobotModel, ref_srdf, tool_srdf) -> tuple[RobotModel, RobotModel]:
    """Both arms with their SRDFs applied (``None``: none for that arm)."""
    new_ref = ref if ref_srdf is None else with_srdf(ref, ref_srdf, arm="reference", other=tool)
    new_tool = tool if tool_srdf is None else with_srdf(tool, tool_srdf, arm="tool", other=ref)
    return new_ref, new_tool
