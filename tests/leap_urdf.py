"""A LEAP-derived URDF for tests, written from LEAP's official joint names and limits
(LEAP_Hand_Sim's assets/leap_hand/robot.urdf: each joint named by its servo, "0" the index's
MCP side, mcp_joint -> pip, on the palm_lower -> mcp_joint flexion joint "1"). The table is
stated here, apart from `tacdex.rig.leap_joints.LEAP_URDF`, so the tests check one against
the other. Geometry is a stand-in: only names, links and limits matter."""
from __future__ import annotations

import json

import tacdex

LEAP_FINGER = (("{side}", "mcp_joint{s}", "pip{s}", -1.047, 1.047), ("{fwd}", "palm_lower", "mcp_joint{s}", -0.314, 2.23),
               ("{pip}", "pip{s}", "dip{s}", -0.506, 1.885), ("{dip}", "dip{s}", "fingertip{s}", -0.366, 2.042))
LEAP_THUMB = (("12", "palm_lower", "pip_4", -0.349, 2.094), ("13", "pip_4", "thumb_pip", -0.47, 2.443),
              ("14", "thumb_pip", "thumb_dip", -1.2, 1.9), ("15", "thumb_dip", "thumb_fingertip", -1.34, 1.88))
SHIPPED_ORDER = 'joint_order = ["1", "0", "2", "3", "5", "4", "6", "7", "9", "8", "10", "11", "12", "13", "14", "15"]'


def leap_style_urdf(rename: dict[str, str] | None = None) -> str:
    """LEAP's URDF, each joint written under `rename.get(name, name)` (swap two by renaming
    each to the other)."""
    rename = rename or {}
    joints = []
    for finger, s in enumerate(("", "_2", "_3")):
        names = dict(side=4 * finger, fwd=4 * finger + 1, pip=4 * finger + 2, dip=4 * finger + 3)
        joints += [(n.format(**names), parent.format(s=s), child.format(s=s), lo, hi) for n, parent, child, lo, hi in LEAP_FINGER]
    joints += list(LEAP_THUMB)
    links = ["palm_lower"] + [child for _, _, child, _, _ in joints]
    return ("<robot name='leap_official_style'>\n" + "".join(f"<link name='{l}'/>\n" for l in links) + "".join(
        f"<joint name='{rename.get(n, n)}' type='revolute'><parent link='{parent}'/><child link='{child}'/>"
        f"<origin xyz='0 0.02 0' rpy='0 0 0'/><axis xyz='0 0 -1'/><limit lower='{lo}' upper='{hi}' effort='0.95' "
        f"velocity='8.48'/></joint>\n" for n, parent, child, lo, hi in joints) + "</robot>\n")


def leap_style_hand(tmp_path, joint_order: list[str], urdf: str | None = None, name: str = "leap"):
    """The shipped description's pads and wiring on `urdf` (default: LEAP's, as above), with
    `joint_order`, as tmp_path/NAME.toml beside tmp_path/NAME.urdf."""
    (tmp_path / f"{name}.urdf").write_text(leap_style_urdf() if urdf is None else urdf)
    text = tacdex.hand_description_path("leap_paxini").read_text()
    text = text.replace('urdf = "leap_paxini.urdf"', f'urdf = "{name}.urdf"')
    assert SHIPPED_ORDER in text
    (tmp_path / f"{name}.toml").write_text(text.replace(SHIPPED_ORDER, f"joint_order = {json.dumps(joint_order)}"))
    return tacdex.load_hand(tmp_path / f"{name}.toml")
