"""Rig descriptions: the shipped examples parse into typed adapter settings, and every
mistake is a RigConfigError that names the file, the table and the key."""
from __future__ import annotations

from pathlib import Path

import pytest

import tacdex
from tacdex.rig import RigConfigError, load_rig_description, parse_rig_description
from tacdex.rig.configs import (DynamixelHandConfig, PaxiniTactileConfig, RealSenseCameraConfig, ReplayCameraConfig,
                                SimRigConfig, UrRtdeArmConfig)

EXAMPLES = Path(tacdex.__file__).parent / "rig" / "examples"


def test_the_real_example():
    d = load_rig_description(EXAMPLES / "leap_paxini.toml")
    assert not d.is_sim and d.name == "leap_paxini" and d.hand_description == "leap_paxini"
    assert d.hand.adapter == "dynamixel"
    assert d.hand.config == DynamixelHandConfig(port="/dev/ttyUSB0")
    assert d.hand.config.baud == 4_000_000 and d.hand.config.kp == 600 and d.hand.config.current_limit == 350
    assert d.arm.config == UrRtdeArmConfig(port="192.168.1.10", control_hz=10.0)
    assert d.camera.config == RealSenseCameraConfig(port="", width=640, height=480, fps=30)
    assert d.tactile.config == PaxiniTactileConfig(ports=("/dev/ttyUSB1", "/dev/ttyUSB2"))
    assert list(d.components()) == ["hand", "arm", "camera", "tactile"]


def test_the_sim_example():
    d = load_rig_description(EXAMPLES / "sim.toml")
    assert d.is_sim and d.sim == SimRigConfig(task="", seed=0)
    assert {s.adapter for s in d.components().values()} == {"sim"}


def test_paths_are_relative_to_the_description(tmp_path):
    hand = tmp_path / "hands" / "my_hand.toml"
    hand.parent.mkdir()
    hand.write_text(tacdex.hand_description_path("leap_paxini").read_text().replace(
        'urdf = "leap_paxini.urdf"', f'urdf = "{tacdex.ASSETS / "hands/leap_paxini.urdf"}"'))
    rig = tmp_path / "rig.toml"
    rig.write_text('hand_description = "hands/my_hand.toml"\n[hand]\nadapter = "dynamixel"\nport = "/dev/ttyUSB0"\n'
                   '[camera]\nadapter = "replay"\nport = "logs/ep0.mcap"\n')
    d = load_rig_description(rig)
    assert d.hand_description == str(hand.resolve())
    assert d.camera.config == ReplayCameraConfig(port=str(tmp_path / "logs" / "ep0.mcap"))
    assert d.arm is None and d.tactile is None
    tacdex.load_hand(d.hand_description)  # a description the core accepts


HAND = '[hand]\nadapter = "dynamixel"\nport = "/dev/ttyUSB0"\n'


@pytest.mark.parametrize("text, message", [
    ("", r"no \[hand\] table"),
    ("[hand]\nport = 'x'\n", r"\[hand\] has no adapter; choose one of dynamixel, sim"),
    ("[hand]\nadapter = 'dynamixl'\n", r"\[hand\] adapter 'dynamixl' is unknown; choose one of dynamixel, sim"),
    ("[hand]\nadapter = 'dynamixel'\n", r"\[hand\] \(adapter 'dynamixel'\) needs 'port'"),
    (HAND.replace("port =", "baudrate = 1\nport ="), r"\[hand\] \(adapter 'dynamixel'\) unknown key 'baudrate'; valid keys: adapter, port, baud"),
    (HAND + "baud = '4M'\n", r"\[hand\] \(adapter 'dynamixel'\) baud must be an integer, got '4M'"),
    (HAND + "ids = [0, 1, 'two']\n", r"ids\[2\] must be an integer, got 'two'"),
    (HAND + "torque_off_on_close = 1\n", r"torque_off_on_close must be true or false"),
    (HAND + "[tactile]\nadapter = 'paxini'\nports = 3.5\n", r"\[tactile\] \(adapter 'paxini'\) ports\[0\] must be a string"),
    (HAND + "[arm]\nadapter = 'sim'\n", r"\[arm\] adapter is \"sim\" but \[hand\] adapter is 'dynamixel'"),
    (HAND + "[sim]\nseed = 1\n", r"a \[sim\] table, but no component has adapter = \"sim\""),
    ("[hand]\nadapter = 'sim'\n[sim]\nsed = 1\n", r"\[sim\] unknown key 'sed'; valid keys: task, seed, realtime, charge_compute, image"),
    ("hand_description = 'no_such_hand'\n" + HAND, r"hand_description: unknown hand 'no_such_hand'"),
    ("hand_description = 'missing.toml'\n" + HAND, r"hand_description: .*missing.toml does not exist"),
    ("camera = 3\n" + HAND, r"camera must be a table"),
    ("hands = 1\n" + HAND, r"unknown key 'hands' at the top level"),
    ("[hand\n", r"not valid TOML"),
    # the current's unit and limit (finding 7): TOML has nan and inf, and a sign slips in
    (HAND + "current_ma_per_unit = nan\n", r"\[hand\] \(adapter 'dynamixel'\) current_ma_per_unit must be finite"),
    (HAND + "current_ma_per_unit = -1.34\n", r"current_ma_per_unit must be .*0 or more .*, got -1.34"),
    (HAND + "current_limit = 0\n", r"current_limit must be .*1 to 32767.*, got 0"),
])
def test_mistakes_name_the_key(text, message):
    with pytest.raises(RigConfigError, match=message) as e:
        parse_rig_description(text, where="my_rig.toml")
    assert str(e.value).startswith("my_rig.toml: ")
    assert isinstance(e.value, ValueError)


def test_a_missing_file(tmp_path):
    with pytest.raises(RigConfigError, match=f"rig description {tmp_path / 'nope.toml'} does not exist"):
        load_rig_description(tmp_path / "nope.toml")


def test_one_port_may_be_a_string():
    d = parse_rig_description(HAND + "[tactile]\nadapter = 'paxini'\nports = '/dev/ttyUSB1'\n")
    assert d.tactile.config.ports == ("/dev/ttyUSB1",)
