"""Issue 33, finding 8's second half: the LEAP joint table (`tacdex.rig.leap_joints`) against
a LEAP-derived URDF written from LEAP's official names and limits (tests/leap_urdf.py) and
against the shipped description, a derived URDF with two joints swapped or one renamed
refused naming the joint, and `tacdex deploy` refusing, in one line with exit code 6, a
policy trained on another joint order than the rig's hand."""
from __future__ import annotations

import types
from pathlib import Path

import pytest

import tacdex
from leap_urdf import leap_style_hand, leap_style_urdf
from tacdex.rig.errors import LeapUrdfMismatch
from tacdex.rig.leap_joints import (LEAP_JOINT_ORDER, LEAP_URDF, LIMIT_TOLERANCE, driver_leap_names,
                                    joint_order_mismatch, map_leap_urdf, urdf_joints)
from test_rig_dayone import deploy_cli
from test_rig_deploy import HoldPolicy

HAND = tacdex.load_hand()
REFERENCE_URDF = Path(__file__).parents[2] / "shared" / "reference" / "jaka_leap_paxini.urdf"  # 3DTacDex's


def write(tmp_path, text: str) -> Path:
    (tmp_path / "leap.urdf").write_text(text)
    return tmp_path / "leap.urdf"


def test_the_table_is_the_shipped_description():
    """Each servo's project name is the shipped joint_order's, between the same links, with
    the shipped limits."""
    shipped = urdf_joints(HAND.urdf_path)
    assert [j.index for j in LEAP_URDF] == list(range(16))
    assert [j.project for j in LEAP_URDF] == list(HAND.joint_names)
    assert [j.official for j in LEAP_URDF] == list(LEAP_JOINT_ORDER)
    for j in LEAP_URDF:
        assert (shipped[j.project].parent, shipped[j.project].child) == (j.parent, j.child)
        assert HAND.joint_limits[j.index] == pytest.approx((j.lower, j.upper), abs=LIMIT_TOLERANCE)


def test_a_leap_derived_urdf_maps_all_16_joints_to_the_shipped_limits(tmp_path):
    mapped = map_leap_urdf(write(tmp_path, leap_style_urdf()))
    assert len(mapped) == 16 and [m.urdf.name for m in mapped] == list(LEAP_JOINT_ORDER)
    for m in mapped:  # the URDF's own limits, driver joint by driver joint, against the project's description
        assert HAND.joint_limits[m.leap.index] == pytest.approx((m.urdf.lower, m.urdf.upper), abs=LIMIT_TOLERANCE)
    assert (mapped[0].leap.project, mapped[1].leap.project) == ("1", "0")  # the index's side and flexion: swapped names


@pytest.mark.parametrize("rename, message", [
    ({"0": "1", "1": "0"}, r"joint '0' turns palm_lower -> mcp_joint; LEAP's '0', the index MCP side \(abduction\), "
                           r"turns mcp_joint -> pip \(its joint '1' turns that: the two are swapped\)"),
    ({"13": "14", "14": "13"}, r"joint '13' turns thumb_pip -> thumb_dip; LEAP's '13', the thumb joint 2 from the "
                               r"palm, turns pip_4 -> thumb_pip \(its joint '14' turns that"),
    ({"5": "middle_mcp"}, r"no joint '5' \(LEAP's middle MCP forward \(flexion\), palm_lower -> mcp_joint_2\); "
                          r"its palm_lower -> mcp_joint_2 joint is named 'middle_mcp'"),
])
def test_a_urdf_with_two_joints_swapped_or_one_renamed_is_refused(tmp_path, rename, message):
    path = write(tmp_path, leap_style_urdf(rename))
    with pytest.raises(LeapUrdfMismatch, match=message) as e:
        map_leap_urdf(path)
    assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)


def test_limits_off_leaps_are_refused_beyond_the_tolerance(tmp_path):
    text = leap_style_urdf()
    pip = "lower='-0.506' upper='1.885'"
    assert text.count(pip) == 3
    path = write(tmp_path, text.replace(pip, "lower='-0.506' upper='1.8855'", 1))
    assert len(map_leap_urdf(path)) == 16  # 0.5 mrad: within 1 mrad
    path = write(tmp_path, text.replace(pip, "lower='-0.506' upper='1.3'", 1))  # the old PIP limit
    with pytest.raises(LeapUrdfMismatch, match=r"joint '2' \(index PIP\) has limits -0.506..1.3 rad where LEAP's are "
                       r"-0.506..1.885 \(tolerance 0.001\)"):
        map_leap_urdf(path)


def test_the_reference_urdf_is_leaps_hand_under_the_shipped_names():
    """3DTacDex's URDF (arm and hand) keeps the shipped names: as a LEAP-derived URDF it is
    refused; by its links each driver joint of the shipped joint_order is LEAP's servo i."""
    if not REFERENCE_URDF.exists():
        pytest.skip(f"no 3DTacDex reference URDF at {REFERENCE_URDF} (../shared/reference/ is not in this checkout)")
    with pytest.raises(LeapUrdfMismatch, match="the two are swapped"):
        map_leap_urdf(REFERENCE_URDF)
    hand = types.SimpleNamespace(urdf_path=str(REFERENCE_URDF), joint_names=HAND.joint_names)
    assert driver_leap_names(hand) == list(LEAP_JOINT_ORDER)


# ---- two hand descriptions, driver joint by driver joint ----------------------------------
def swapped_order_hand(tmp_path):
    """The shipped URDF with joint_order's PIP and DIP of the index the other way round."""
    order = list(HAND.joint_names)
    order[2], order[3] = order[3], order[2]
    return leap_style_hand(tmp_path, order, Path(HAND.urdf_path).read_text(), name="swapped")


def test_two_leap_hands_compare_by_the_joint_each_servo_turns(tmp_path):
    leap_named = leap_style_hand(tmp_path, list(LEAP_JOINT_ORDER))
    assert joint_order_mismatch(HAND, leap_named) is None  # other names, the same joints
    line = joint_order_mismatch(HAND, swapped_order_hand(tmp_path))
    assert line.startswith("driver joint 2 is '2' (LEAP's '2', the index PIP) in the hand the policy was trained on")
    assert "but '3' (LEAP's '3', the index DIP) in the rig's" in line and "swapped.toml" in line


def test_other_hands_compare_by_joint_name(tmp_path):
    text = "<robot name='r'><link name='a'/><link name='b'/>" + "".join(
        f"<joint name='{n}' type='revolute'><parent link='a'/><child link='b'/><limit lower='-1' upper='1'/></joint>"
        for n in ("j0", "j1", "k1")) + "</robot>"
    urdf = write(tmp_path, text)
    hand = lambda *names: types.SimpleNamespace(urdf_path=str(urdf), joint_names=names, description_path=None, name="r")
    assert joint_order_mismatch(hand("j0", "j1"), hand("j0", "j1")) is None
    assert joint_order_mismatch(hand("j0", "j1"), hand("j0", "k1")).startswith("driver joint 1 is 'j1' in the hand")
    assert "has 2 joints (j0, j1) and the rig's 1 (j0)" in joint_order_mismatch(hand("j0", "j1"), hand("j0"))


# ---- tacdex deploy ------------------------------------------------------------------------
def test_deploy_refuses_a_policy_trained_on_another_joint_order(tmp_path, monkeypatch, capsys):
    from tacdex.policy import Policy

    policy = HoldPolicy()
    policy.cfg = types.SimpleNamespace(control_hz=10.0, use_proprio=True, hand=None)  # as Policy.load gives it
    monkeypatch.setattr(Policy, "load", staticmethod(lambda *a, **k: policy))
    policy.cfg.hand = str(swapped_order_hand(tmp_path).description_path)
    assert deploy_cli(tmp_path) == 6  # docs/rig.md's JOINT_MISMATCH, before anything moved
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert ("the policy's joints are not the rig's hand's: driver joint 2 is '3' (LEAP's '3', the index DIP) in the hand "
            "the policy was trained on" in err[0] and "but '2' (LEAP's '2', the index PIP) in the rig's" in err[0])
    assert not (tmp_path / "r.mcap").exists()
    policy.cfg.hand = str(leap_style_hand(tmp_path, list(LEAP_JOINT_ORDER)).description_path)
    assert deploy_cli(tmp_path) == 0  # LEAP's own names on the same joints: accepted
    policy.cfg.hand = "leap_paxini"
    assert deploy_cli(tmp_path) == 0
