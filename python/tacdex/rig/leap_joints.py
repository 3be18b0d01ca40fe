"""The LEAP hand's joint roles, checked against the URDF a hand description names.

LEAP's servo i is driver joint i (LEAP_Hand_API's numbering): for the index (0-3), middle
(4-7) and ring (8-11) fingers MCP side (abduction), MCP forward (flexion), PIP, DIP; for the
thumb (12-15) its four joints from the palm out. The kinematics put each finger's flexion
joint on the palm (palm_lower -> mcp_joint) and its side joint after it (mcp_joint -> pip).

LEAP's official URDF names each joint by its servo ("0" is mcp_joint -> pip), so it takes
`joint_order = ["0", ..., "15"]` (`LEAP_JOINT_ORDER`); the shipped leap_paxini.urdf names
the first two joints of each finger the other way round ("0" is palm_lower -> mcp_joint)
and its joint_order swaps them back. A description that pairs one URDF with the other's
joint_order would swap abduction and flexion, and their limits, without a word: the URDF's
own tree says which joint is which, so `check_leap_joint_order` refuses that, naming the
joint_order to write, and warns where the tree cannot tell.

`LEAP_URDF` is the table behind all this: each servo's joint as LEAP's official URDF
(LEAP_Hand_Sim, assets/leap_hand/robot.urdf) names it, links it and limits it, with the
shipped URDF's name beside it. `map_leap_urdf` holds a LEAP-derived URDF to that table;
`driver_leap_names` and `joint_order_mismatch` compare two hand descriptions joint by joint
(deploy uses them to refuse a policy trained on another joint order than the rig's hand)."""
from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from .errors import LeapUrdfMismatch, RigConfigError

LEAP_JOINTS = 16
LEAP_JOINT_ORDER = tuple(str(i) for i in range(LEAP_JOINTS))  # for a URDF with LEAP's own joint names
FINGERS = ("index", "middle", "ring", "thumb")
SIDE, FORWARD = 0, 1  # a finger's first two driver joints
# a finger's driver joints as positions along its chain from the palm: side is the second
FINGER_CHAIN_POSITIONS = (1, 0, 2, 3)
THUMB_CHAIN_POSITIONS = (0, 1, 2, 3)
#: rad: LEAP's URDF gives its limits to 3 decimals (the thumb's to 2)
LIMIT_TOLERANCE = 1e-3


@dataclass(frozen=True)
class LeapJoint:
    """Servo `index`'s joint: LEAP's official name, the shipped URDF's, the links it turns
    (parent -> child, the same in both URDFs) and LEAP's limits, rad."""
    index: int
    official: str
    project: str
    parent: str
    child: str
    lower: float
    upper: float


def _leap_urdf() -> tuple[LeapJoint, ...]:
    table = []
    for finger, s in enumerate(("", "_2", "_3")):
        i = 4 * finger
        # the shipped URDF swaps the names of each finger's first two joints (its joint_order swaps them back)
        table += [LeapJoint(i, str(i), str(i + 1), f"mcp_joint{s}", f"pip{s}", -1.047, 1.047),
                  LeapJoint(i + 1, str(i + 1), str(i), "palm_lower", f"mcp_joint{s}", -0.314, 2.23),
                  LeapJoint(i + 2, str(i + 2), str(i + 2), f"pip{s}", f"dip{s}", -0.506, 1.885),
                  LeapJoint(i + 3, str(i + 3), str(i + 3), f"dip{s}", f"fingertip{s}", -0.366, 2.042)]
    thumb = (("palm_lower", "pip_4", -0.349, 2.094), ("pip_4", "thumb_pip", -0.47, 2.443),
             ("thumb_pip", "thumb_dip", -1.2, 1.9), ("thumb_dip", "thumb_fingertip", -1.34, 1.88))
    table += [LeapJoint(12 + k, str(12 + k), str(12 + k), *t) for k, t in enumerate(thumb)]
    return tuple(table)


#: LEAP's 16 joints in servo (driver) order
LEAP_URDF = _leap_urdf()
_BY_LINKS = {(j.parent, j.child): j for j in LEAP_URDF}


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    parent: str  # link
    child: str  # link
    lower: float  # rad
    upper: float


def urdf_joints(path: str | Path) -> dict[str, UrdfJoint]:
    """The revolute joints of a URDF by name (a URDF that cannot be read is a RigConfigError)."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise RigConfigError(f"{path}: cannot read the URDF: {e}") from None
    joints = {}
    for j in root.iter("joint"):
        parent, child, limit = j.find("parent"), j.find("child"), j.find("limit")
        if j.get("type") not in ("revolute", "continuous") or parent is None or child is None:
            continue
        lower, upper = (float(limit.get(k, 0.0)) for k in ("lower", "upper")) if limit is not None else (0.0, 0.0)
        joints[j.get("name")] = UrdfJoint(j.get("name"), parent.get("link"), child.get("link"), lower, upper)
    return joints


def chain_from_base(joints: list[UrdfJoint], base: str) -> Optional[list[UrdfJoint]]:
    """`joints` ordered from `base` out, or None when they are not one chain that starts on it."""
    by_parent = {j.parent: j for j in joints}
    if len(by_parent) != len(joints) or base not in by_parent:
        return None
    chain = [by_parent[base]]
    while chain[-1].child in by_parent:
        chain.append(by_parent[chain[-1].child])
    return chain if len(chain) == len(joints) else None


def leap_driver_order(joint_order: list[str], joints: dict[str, UrdfJoint], base: str) -> tuple[list[str], list[str]]:
    """The joint_order LEAP's servos need, each finger's joints placed by where they sit in
    its chain (the given names kept where the tree cannot tell), and a line for each finger
    it cannot tell."""
    wanted, unclear = list(joint_order), []
    for finger, name in enumerate(FINGERS):
        span = slice(4 * finger, 4 * finger + 4)
        names = joint_order[span]
        chain = chain_from_base([joints[n] for n in names if n in joints], base) if all(n in joints for n in names) else None
        if chain is None:
            unclear.append(f"driver joints {span.start}..{span.stop - 1} ({', '.join(names)}) are not one chain from "
                           f"{base!r}, so its tree cannot say which joint each of the {name}'s servos moves")
            continue
        positions = THUMB_CHAIN_POSITIONS if name == "thumb" else FINGER_CHAIN_POSITIONS
        wanted[span] = [chain[p].name for p in positions]
    return wanted, unclear


def check_leap_joint_order(hand) -> None:
    """Refuse a 16-joint hand whose joint_order puts a finger's flexion joint where the LEAP
    servos have its side joint (or the other way round); warn where the URDF cannot say."""
    order = list(hand.joint_names)
    if len(order) != LEAP_JOINTS:
        return  # not the LEAP's servo layout: nothing to check against
    where = hand.description_path
    joints = urdf_joints(hand.urdf_path)
    wanted, unclear = leap_driver_order(order, joints, hand.base_link)
    for line in unclear:
        warnings.warn(f"hand description {where}: {line}: check its joint_order (driver joints 0, 4, 8 are LEAP's MCP "
                      "side servos, 1, 5, 9 its MCP forward ones)", stacklevel=2)
    wrong = [i for i in range(LEAP_JOINTS) if wanted[i] != order[i]]
    if wrong:
        raise RigConfigError(f"hand description {where}: {_misplaced(wrong[0], order, wanted, joints)}; for its URDF "
                             f"{Path(hand.urdf_path).name} write joint_order = {wanted} (a URDF with LEAP's own joint "
                             f"names takes {list(LEAP_JOINT_ORDER)})")
    _warn_on_limits(order, joints, where)


def role(driver_joint: int) -> str:
    """What LEAP's servo `driver_joint` moves."""
    finger, k = divmod(driver_joint, 4)
    if FINGERS[finger] == "thumb":
        return f"thumb joint {k + 1} from the palm"
    return f"{FINGERS[finger]} {('MCP side (abduction)', 'MCP forward (flexion)', 'PIP', 'DIP')[k]}"


def _misplaced(i: int, order: list[str], wanted: list[str], joints: dict[str, UrdfJoint]) -> str:
    j = joints[order[i]]
    return (f"joint_order puts URDF joint {j.name!r} ({j.parent} -> {j.child}), the {role(wanted.index(j.name))} in "
            f"its tree, at driver joint {i}, the LEAP's {role(i)} servo: the servos would move the wrong joints, to "
            "the wrong joints' limits")


def _warn_on_limits(order: list[str], joints: dict[str, UrdfJoint], where) -> None:
    """The side joint swings both ways about 0 (LEAP: -1.047..1.047), the forward one mostly
    one way (-0.314..2.23): limits the other way round are a URDF edited by hand."""
    for i in range(0, 12, 4):
        if order[i + SIDE] not in joints or order[i + FORWARD] not in joints:
            continue  # warned about already: not one chain
        side, forward = joints[order[i + SIDE]], joints[order[i + FORWARD]]
        if _one_sided(side) and not _one_sided(forward):
            warnings.warn(f"hand description {where}: URDF joint {side.name!r} (the {FINGERS[i // 4]}'s MCP side) has "
                          f"limits {side.lower:g}..{side.upper:g} and {forward.name!r} (MCP forward) "
                          f"{forward.lower:g}..{forward.upper:g}: they look like each other's (LEAP: side -1.047..1.047, "
                          "forward -0.314..2.23)", stacklevel=3)


def _one_sided(joint: UrdfJoint) -> bool:
    return joint.upper > 2 * max(-joint.lower, 0.0) + 0.5


@dataclass(frozen=True)
class MappedJoint:
    leap: LeapJoint
    urdf: UrdfJoint  # the URDF's joint of LEAP's name, with the URDF's own limits


def map_leap_urdf(path: str | Path, tolerance: float = LIMIT_TOLERANCE) -> tuple[MappedJoint, ...]:
    """Each of LEAP's 16 joints (servo order) with the joint of its official name in the URDF
    at `path`, or a LeapUrdfMismatch naming the first joint that is missing, sits between
    other links than LEAP's (joints swapped), or has limits more than `tolerance` rad off
    LEAP's. Joints that are not LEAP's (an arm's) are left alone."""
    joints = urdf_joints(path)
    by_links = {(j.parent, j.child): j for j in joints.values()}
    mapped = []
    for leap in LEAP_URDF:
        links, what = f"{leap.parent} -> {leap.child}", role(leap.index)
        there = by_links.get((leap.parent, leap.child))
        j = joints.get(leap.official)
        if j is None:
            named = f"; its {links} joint is named {there.name!r}" if there else ""
            raise LeapUrdfMismatch(f"{path}: no joint {leap.official!r} (LEAP's {what}, {links}){named}")
        if (j.parent, j.child) != (leap.parent, leap.child):
            other = f" (its joint {there.name!r} turns that: the two are swapped)" if there else ""
            raise LeapUrdfMismatch(f"{path}: joint {j.name!r} turns {j.parent} -> {j.child}; LEAP's {j.name!r}, "
                                   f"the {what}, turns {links}{other}")
        if max(abs(j.lower - leap.lower), abs(j.upper - leap.upper)) > tolerance:
            raise LeapUrdfMismatch(f"{path}: joint {j.name!r} ({role(leap.index)}) has limits {j.lower:g}..{j.upper:g} "
                                   f"rad where LEAP's are {leap.lower:g}..{leap.upper:g} (tolerance {tolerance:g})")
        mapped.append(MappedJoint(leap, j))
    return tuple(mapped)


def driver_leap_names(hand) -> Optional[list[str]]:
    """LEAP's official name of each of `hand`'s driver joints, found by the links each turns
    in its URDF (so a URDF's own names do not matter), or None when one is not LEAP's."""
    joints = urdf_joints(hand.urdf_path)
    found = [_BY_LINKS.get((joints[n].parent, joints[n].child)) if n in joints else None for n in hand.joint_names]
    return None if None in found or len(found) != LEAP_JOINTS else [j.official for j in found]


def joint_order_mismatch(trained, rig) -> Optional[str]:
    """Where `rig`'s hand (a hand description) drives another joint than `trained`'s at the
    same driver position: one line naming the first such joint, or None when none does.
    Two LEAP hands are compared by the joint each position turns, whatever their URDFs call
    it; other hands by their joint names."""
    names = [list(trained.joint_names), list(rig.joint_names)]
    if len(names[0]) != len(names[1]):
        return (f"the policy's hand has {len(names[0])} joints ({', '.join(names[0])}) and the rig's "
                f"{len(names[1])} ({', '.join(names[1])})")
    leap = [driver_leap_names(trained), driver_leap_names(rig)]
    same = leap if None not in leap else names
    for i, (a, b) in enumerate(zip(*same)):
        if a != b:
            return (f"driver joint {i} is {_named(names[0][i], a, same is leap)} in the hand the policy was trained "
                    f"on ({_where(trained)}) but {_named(names[1][i], b, same is leap)} in the rig's ({_where(rig)})")
    return None


def _named(name: str, official: str, by_leap: bool) -> str:
    return f"{name!r} (LEAP's {official!r}, the {role(int(official))})" if by_leap else repr(name)


def _where(hand) -> str:
    return str(hand.description_path or hand.name)
